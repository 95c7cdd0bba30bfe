"""The ``base`` role: the operator's station.

With ``--scenario FILE`` it runs unattended: waits until the roles it needs
are up, delivers the scenario's timed commands to the controller (each
COMMAND sample carries in ``t`` the simulation time from which it holds; the
plan is re-sent until the controller's config reports having all of it, then
the base's own config says ``plan = "delivered"``, which is the simulator's
start signal), follows the state, judges the pass criteria and, at the end
of the scenario, writes its result (``--result FILE.json``) and exits 0 when
every criterion passed, 1 when one failed, 2 when the controller_proxy refused
one of its commands (the error names the command and the reason), 3 when the
simulator went silent or restarted during the run, 4 when a role never came up.

Without a scenario it is interactive (once the roles of ``--wait-roles`` are up, its
config says ``plan = "delivered"``, an empty plan, which starts a simulator held by
``--wait-operator``): type commands on stdin, e.g.
``auto depth=5 heading=90 speed=1``, ``manual rudder=5 elevator=-2 rps=12``,
``idle``, ``quit`` (degrees where a person types them), and faults on demand:
``fault gps dropout duration=10``, ``fault imu bias field=gz value=0.01``,
``fault rudder jam angle=5``, ``clear all`` (on ``base/fault``; services/base/faultcmd.py; the
simulator's word on each, applied or refused with the reason, is printed).  Each value is checked
with the rules and bounds of a scenario's timed commands (scenario.Envelope of
the config's vehicle: for Pirajuba rudder within +-30 deg, depth 0..99 m); a command with a bad value is
refused whole, naming every bad key, its value and the allowed range, and
nothing is sent.  A command the controller_proxy refuses (say, one its wire
profile cannot carry) is reported with the proxy's reason.

On a TTY (or with ``--status``) a live status line shows time, depth, heading,
speed and which roles are alive.
"""
from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import threading
import time
from pathlib import Path

from protocols import topics
from services.base.common import (OPERATOR_EXAMPLES, PresenceLog, Stopper, add_common_args, load_config,
                                  setup_logging, zenoh_options)
from services.base.deploy import HIL_ROLES
from services.base.scenario import (MODE_KEYS, CriteriaEvaluator, Envelope, ScenarioError, check_mode,
                                    check_tables, load_scenario, scenario_digest, setpoint)
from services.base import faultcmd
from services.base.faultcmd import parse_fault_words
from services.controller_proxy.operator import refusal_of
from services.simulator.faults import FaultError
from services.controller_proxy.reference import MODES, Setpoints

ROLE = "base"
ACK_WAIT = 2.0          # s: how long a typed command is watched for the controller's refusal
RESTART_STEPS = 3       # samples of rising k from k = 0 that make a simulator restart
MATCH_WAIT = 2.0        # s: how long a typed line waits for its publisher to reach a subscriber
FAULT_WAIT = 3.0        # s: how long a typed fault is watched for the simulator's word on it
EXIT_FAILED, EXIT_REFUSED, EXIT_SILENT, EXIT_NOT_UP = 1, 2, 3, 4
SHORT = {"simulator": "sim", "controller_proxy": "ctl", "platform": "plat", "interface": "intf",
         "base": "base", "recorder": "rec"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil run base", description=__doc__.split("\n\n")[0])
    add_common_args(p)
    p.add_argument("--scenario", metavar="FILE", default=None, help="run this scenario unattended")
    p.add_argument("--duration", type=float, default=None, help="override the scenario's duration, s")
    p.add_argument("--result", metavar="FILE.json", default=None, help="write the scenario result here")
    p.add_argument("--wait-roles", default=None,
                   help="comma-separated roles to wait for before starting (default: simulator,controller_proxy "
                        "with a scenario; none when interactive, where typed commands wait for these)")
    p.add_argument("--alive-timeout", type=float, default=None, help="s to wait for them (default: config)")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default=None,
                   help="the run's clock (default: the config's); in lockstep the states come in batches")
    p.add_argument("--stall-timeout", type=float, default=5.0,
                   help="s without a new state before the simulator counts as silent")
    p.add_argument("--status", action="store_true", default=None, help="live status line even when not on a TTY")
    p.add_argument("--no-status", dest="status", action="store_false")
    return p


# --- interactive commands ----------------------------------------------------
# typed key -> the scenario's [[commands]] key: checked by the same code and bounds
# (scenario.setpoint, the vehicle's Envelope), degrees where a person types them
_KEYS = {"heading": "heading_deg", "depth": "depth", "speed": "speed",
         "rudder": "delta_r_deg", "elevator": "delta_e_deg", "rps": "prop_rps"}


def parse_operator_line(line: str, current: Setpoints, seabed: float | None = None,
                        envelope=None, given: set[str] | None = None) -> Setpoints:
    """``MODE key=value ...`` -> new set-points (degrees for angles), each value checked
    as in a scenario's timed commands (``seabed``: the scenario's seabed depth, m, if
    known; ``envelope``: the vehicle's, None: Pirajuba's).  Raises ValueError naming every bad word, its value and the allowed range:
    a command is taken whole or not at all.  ``given``: the set-points (scenario keys,
    MODE_KEYS) typed so far in this session; as in a scenario, a command whose mode uses
    one never given is refused (a first ``auto depth=3`` would run at speed 0); the caller
    adds the line's (operator_keys) once the command is sent."""
    words = line.split()
    if not words:
        raise ValueError("empty command")
    mode, rest = current.mode, words
    if words[0] in MODES:
        mode, rest = words[0], words[1:]
    kw = dict(current.__dict__)
    kw["mode"] = check_mode(mode, "mode")
    bad = faultcmd.repeated_keys(rest)
    for w in rest:
        if "=" not in w:
            bad.append(f"{w!r}: expected key=value with key one of {sorted(_KEYS)}, or a mode {MODES}")
            continue
        k, v = w.split("=", 1)
        if k not in _KEYS:
            bad.append(f"{k!r}: unknown key; expected one of {sorted(_KEYS)}")
            continue
        try:
            x = float(v)
        except ValueError:
            bad.append(f"{k}={v!r}: expected a number")
            continue
        try:
            field, kw_value = setpoint(_KEYS[k], x, k, seabed, envelope)
        except ScenarioError as e:
            bad.append(str(e))
            continue
        kw[field] = kw_value
        if _KEYS[k] not in MODE_KEYS[kw["mode"]]:
            uses = ", ".join(t for t, s in _KEYS.items() if s in MODE_KEYS[kw["mode"]])
            other = "auto" if _KEYS[k] in MODE_KEYS["auto"] else "manual"
            # the hint is a command this base takes: with the other set-points of that mode
            # it still needs (given: the session's), as their first command in it must give them
            rest = [t for t, s in _KEYS.items() if s in MODE_KEYS[other] and t != k
                    and given is not None and s not in given]
            bad.append(f"{k}={v}: no effect in mode {kw['mode']!r}, which uses {uses or 'no set-point'} "
                       f"(type '{other} {k}={v}" + "".join(f" {t}=..." for t in rest) + "')")
    typed = operator_keys(line)
    if given is not None and not bad:
        missing = [k for k in MODE_KEYS[kw["mode"]] if k not in given | typed]
        if missing:
            words = {s: t for t, s in _KEYS.items()}
            uses = ", ".join(words[k] for k in MODE_KEYS[kw["mode"]])
            bad.append(f"mode {kw['mode']!r} uses {uses}; {', '.join(words[k] for k in missing)} not typed yet "
                       f"(nothing set {'it' if len(missing) == 1 else 'them'}; a left-out one would be 0): "
                       f"type e.g. '{kw['mode']} " + " ".join(f"{words[k]}=..." for k in MODE_KEYS[kw["mode"]]) + "'")
    if bad:
        raise ValueError("; ".join(bad))
    return Setpoints(**kw)


def prompt() -> str:
    """The interactive base's first line: what to type (OPERATOR_EXAMPLES, each taken as it
    stands by a fresh base: a first command in a mode gives all its set-points)."""
    return "operator: type e.g. " + ", ".join(f"'{x}'" for x in OPERATOR_EXAMPLES)


def operator_keys(line: str) -> set[str]:
    """The set-points a typed line gives (scenario keys: heading_deg, depth, ...)."""
    return {_KEYS[k] for k, _, _ in (w.partition("=") for w in line.split() if "=" in w) if k in _KEYS}


def status_line(s: dict | None, alive: set[str], sim_health: dict | None = None) -> str:
    """The live status line: the state, who is up, the failsafe; and, in a realtime run, the
    simulator's missed deadlines so far (its health, every second)."""
    roles = " ".join(SHORT[r] if r in alive else "-" * len(SHORT[r]) for r in HIL_ROLES)
    if s is None:
        return f"waiting for the simulator ... roles: {roles}"
    fs = " FAILSAFE" if s.get("failsafe") else ""
    over = ""
    if sim_health is not None and sim_health.get("pace") == "wall" and isinstance(sim_health.get("overruns"), int):
        over = f"  overruns {sim_health['overruns']}"
    return (f"t {s['t']:7.1f} s  depth {s['z']:6.2f} m  heading {round(math.degrees(s['psi']), 1) % 360:6.1f} deg  "
            f"speed {s['speed']:5.2f} m/s  roles: {roles}{fs}{over}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = setup_logging(ROLE, args.log_level)
    d = load_config(args, ROLE, log)
    if d is None:
        return 2
    if args.clock:
        d.clock = args.clock
    scenario = None
    if args.scenario:
        try:
            scenario = load_scenario(args.scenario, vehicle_file=d.vehicle_file)
            # every error of the file on its own first ([environment], [sensors.*], [[faults]] as
            # the simulator builds them), then --duration against it: a typo is not hidden behind it
            check_tables(scenario, d.vehicle_file, d.seed)
        except ScenarioError as e:
            log.error(str(e))
            return 2
        if args.duration is not None:
            if not (args.duration > 0 and math.isfinite(args.duration)):
                log.error(f"--duration {args.duration!r}: expected a positive number of seconds")
                return 2
            try:     # its commands and criteria must fit the shorter run (as hil up checks it)
                scenario.with_duration(args.duration, f"{args.scenario} with --duration {args.duration:g}",
                                       d.vehicle_file)     # (too short: it names the one needed)
            except ScenarioError as e:
                log.error(str(e))
                return 2
            scenario.duration = args.duration
    wait_arg = args.wait_roles if args.wait_roles is not None else (
        "simulator,controller_proxy" if args.scenario else "")
    wait_roles = [r for r in wait_arg.split(",") if r]
    for r in wait_roles:
        if r not in topics.ROLES:
            log.error(f"--wait-roles: unknown role {r!r}; expected any of {', '.join(topics.ROLES)}")
            return 2
    # the live status line: on a terminal with a scenario; typing would be overwritten by its
    # redraws, so an interactive base shows it on request (typed `status`, or --status)
    show = (sys.stdout.isatty() if scenario is not None else False) if args.status is None else args.status
    alive_timeout = args.alive_timeout or d.alive_timeout

    from services.runtime.node import Node
    stopper = Stopper()
    cfg = {"scenario": scenario.name if scenario else None, "plan": "none",
           "commands": len(scenario.commands) if scenario else 0}
    try:
        node = Node(role=ROLE, vehicle=d.vehicle, zenoh=zenoh_options(args, d, ROLE), config=cfg, announce="later")
    except Exception as e:
        log.error(f"cannot open the Zenoh session: {e}")
        return 2
    with node:
        presence = PresenceLog(node, log)
        states = node.subscribe(topics.STATE, maxlen=200000, batched=d.clock == "lockstep")   # (the simulator's batches)
        pub = node.publisher(topics.COMMAND, block=True)
        node.announce()      # alive once subscribed
        if scenario is not None:
            return _run_scenario(node, d, scenario, states, pub, wait_roles, alive_timeout,
                                 args, show, stopper, presence, log)
        if wait_roles and not set(wait_roles) <= node.alive():
            # typed commands wait for the controller: sent before it is up, they would be lost
            log.info(f"waiting for {', '.join(sorted(set(wait_roles) - node.alive()))} before taking commands "
                     "(lines typed meanwhile are held, then taken in order)")
            if node.wait_for(wait_roles, alive_timeout):
                log.info("ready: commands are taken")
            else:
                log.warning(f"{', '.join(sorted(set(wait_roles) - node.alive()))} not up after {alive_timeout:g} s: "
                            "commands typed now may reach no one")
        # the operator is ready: a simulator held at step 0 (--wait-operator, as hil up starts it) starts
        # now, with the controller up, not free before it (a failsafe at the start of every run); the
        # plan is empty, the operator's commands come as typed
        sim_run = None
        if "simulator" in wait_roles and "simulator" in node.alive():
            sim_run = (node.query_config("simulator", timeout=2.0) or {}).get("run_id")
        node.set_config({**node.config, "plan": "delivered", "plan_for": sim_run})
        return _interactive(node, d, states, pub, show, stopper, presence, log)


def _deliver_plan(node, scenario, pub, stopper, timeout: float, log) -> bool | str:
    """Send every timed command until the controller reports having them all (True);
    False on a timeout; the controller's reason when it refused one of them."""
    want = len({(c.t, *c.setpoints.as_command().values()) for c in scenario.commands})
    t0 = time.monotonic()
    while not stopper.stop and time.monotonic() - t0 < timeout:
        for c in scenario.commands:
            pub.put(c.setpoints.as_command(), c.t)
        sent = pub.seq - 1                  # the proxy has read this round once it reports this seq
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline and not stopper.stop:
            cc = node.query_config("controller_proxy", timeout=0.3) or {}
            if not isinstance(cc.get("operator_seq"), int) or cc["operator_seq"] < sent:
                time.sleep(0.02)            # (its counts may still be a previous session's)
                continue
            if cc.get("operator_refused"):
                for c in scenario.commands:
                    why = refusal_of(cc, c.t, c.setpoints.as_command())
                    if why is not None:
                        return f"its command at t={c.t:g} s ({c.setpoints.mode}): {why}"
            if cc.get("operator_commands", 0) >= want:
                return True
            time.sleep(0.02)
    return False


def _run_scenario(node, d, scenario, states, pub, wait_roles, alive_timeout, args, show,
                  stopper, presence, log) -> int:
    from services.runtime.clock import TakePacer

    t_wall0 = time.monotonic()
    log.info(f"scenario {scenario.name!r}: {len(scenario.commands)} commands, "
             f"{len(scenario.criteria)} criteria, {scenario.duration:g} s")
    t_up = time.monotonic()
    t_said = t_up
    while not node.wait_for(wait_roles, 0.1):
        if stopper.stop:
            return 130
        now = time.monotonic()
        if now - t_up < alive_timeout:
            if now - t_said >= 5.0:         # a wait a person sees: whom for, every 5 s
                t_said = now
                log.info(f"waiting for {', '.join(sorted(set(wait_roles) - node.alive()))} "
                         f"({now - t_up:.0f} of {alive_timeout:g} s)")
            continue
        missing = sorted(set(wait_roles) - node.alive())
        log.error(f"roles not up within {alive_timeout:g} s: {', '.join(missing)}")
        return EXIT_NOT_UP
    sim_run = None                    # the simulator run the plan is for (its config's run_id)
    if "simulator" in wait_roles:
        sim_cfg = node.query_config("simulator", timeout=2.0) or {}
        sim_run = sim_cfg.get("run_id")
        theirs, ours = sim_cfg.get("scenario_sha256"), scenario_digest(scenario.path)
        if theirs and ours and theirs != ours:
            log.error(f"the simulator runs another scenario file ({sim_cfg.get('scenario')}) than this base's "
                      f"({scenario.path}): its initial state, environment and end would not be this one's; "
                      "give both the same file")
            return EXIT_REFUSED
        if sim_cfg.get("run") in ("running", "ended"):
            log.error(f"the simulator is already {'running' if sim_cfg['run'] == 'running' else 'past its run'}, "
                      "so this scenario would not start at t = 0: start "
                      f"it as `hil run simulator --scenario {scenario.path or 'FILE'} --wait-operator`, "
                      "then the base (hil up does both)")
            return EXIT_REFUSED
    if scenario.commands and "controller_proxy" in wait_roles:
        got = _deliver_plan(node, scenario, pub, stopper, alive_timeout, log)
        if isinstance(got, str):
            log.error(f"the controller_proxy refused the scenario {scenario.name!r}, {got}")
            return EXIT_REFUSED
        if not got:
            if stopper.stop:
                return 0
            log.error("the controller_proxy did not acknowledge the scenario's commands "
                      f"within {alive_timeout:g} s (its config queryable reports operator_commands)")
            return EXIT_NOT_UP
    # for that simulator run only: one restarted under this base waits for a base of its own
    node.set_config({**node.config, "plan": "delivered", "plan_for": sim_run})
    log.info("plan delivered: the run starts")
    ev = CriteriaEvaluator(scenario)
    t_end = scenario.duration - 1e-6
    k_end = None                      # the simulator's last step, when it says (its config)
    sc_cfg = node.query_config("simulator", timeout=1.0) if "simulator" in wait_roles else None
    if sc_cfg and isinstance(sc_cfg.get("k_end"), int) and isinstance(sc_cfg.get("dt"), (int, float)):
        k_end = sc_cfg["k_end"]
        if abs(k_end * sc_cfg["dt"] - scenario.duration) > sc_cfg["dt"]:
            log.warning(f"the simulator stops at t={k_end * sc_cfg['dt']:g} s, the scenario at "
                        f"{scenario.duration:g} s: ending at the simulator's end")
    last = None
    last_new = time.monotonic()
    last_show = 0.0
    resend_until = last_resend = 0.0  # the plan re-sent to a controller_proxy that came back
    restarted = None                  # (last t, new t) when the simulator started over
    new_run: list[int] = []           # the steps k = 0, 1, ... of what may be a new run
    new_run_t = (0.0, 0.0)
    proxy_lost = False                # the controller_proxy went away during the run
    failsafe_s = 0.0                  # sim time with the simulator's failsafe engaged
    recheck_run, last_recheck = False, 0.0   # the simulator came (back) up: ask its run_id
    rc = None
    h = node.health
    pacer = TakePacer.for_clock(d.clock)  # lockstep: the states of many steps per wake-up
    while not stopper.stop:
        pacer.wait(stopper.event)
        h.begin()                         # TET: taking (decoding) the states too, not the wait
        got = states.drain()
        if not got:
            s = states.get(timeout=0.05)
            got = [s] if s is not None else []
            h.begin()
        now = time.monotonic()
        for role, alive, _ in presence.poll(last["t"] if last else None):
            if role == "simulator" and alive and sim_run is not None:
                recheck_run = True            # a simulator (again): which run is it?
            if role != "controller_proxy":
                continue
            if not alive:
                proxy_lost = True
            elif proxy_lost and scenario.commands:
                proxy_lost = False
                resend_until = now + 2.0      # a restarted proxy holds none of the plan
                log.warning("the controller_proxy is back: the command in force and the ones to come "
                            "are sent to it again")
        if recheck_run and restarted is None and now - last_recheck >= 0.2:
            # asked until it answers (a process just up may not serve its config yet)
            last_recheck = now
            again = (node.query_config("simulator", timeout=0.2) or {}).get("run_id")
            if again is not None:
                recheck_run = False
                if again != sim_run:          # a new simulator process, not the run being judged
                    restarted = (last["t"] if last else 0.0, 0.0)
        if now < resend_until and now - last_resend >= 0.5:
            last_resend = now
            t_now = last["t"] if last else 0.0
            held = [c for c in scenario.commands if c.t <= t_now][-1:]
            for c in held + [c for c in scenario.commands if c.t > t_now]:
                pub.put(c.setpoints.as_command(), c.t)
        for s in got:
            if last is not None and s["k"] <= last["k"]:
                # a new simulator process counts from k = 0 again: a run of its own, once its
                # steps follow (RESTART_STEPS samples of rising k; one missed is fine), not a lone
                # stray or forged sample
                if new_run and s["k"] > new_run[-1]:
                    new_run.append(s["k"])
                elif s["k"] == 0 and last["k"] > 1:
                    new_run, new_run_t = [0], (last["t"], s["t"])
                if len(new_run) >= RESTART_STEPS and restarted is None:
                    restarted = new_run_t
                continue          # re-sent or stale
            if new_run:
                log.warning(f"a state at k = 0 (t = {new_run_t[1]:g} s) in the middle of the run, and then the "
                            f"run went on: ignored (a stray or forged sample, not a restarted simulator)")
                new_run = []
            ev.feed(s)
            if s.get("failsafe") and last is not None:
                failsafe_s += s["t"] - last["t"]   # the controller's commands were not arriving
            last = s
            last_new = now
        h.end()
        if restarted is not None:
            log.error(f"the simulator restarted during the run (its time went back from {restarted[0]:.2f} to "
                      f"{restarted[1]:.2f} s): this run cannot be judged; start the scenario again")
            rc = EXIT_SILENT
            break
        h.publish_if_due(last["t"] if last else 0.0, d.health_interval)
        if show and now - last_show > 0.2:
            last_show = now
            sys.stdout.write("\r" + status_line(last, node.alive(), presence.sim_health) + "\x1b[K")
            sys.stdout.flush()
        if last is not None and (last["t"] >= t_end or (k_end is not None and last["k"] >= k_end)):
            break
        if now - last_new > args.stall_timeout:
            where = "" if last is None else f" after t={last['t']:.2f} s"
            alive = "alive" if "simulator" in node.alive() else "not alive"
            hint = ("; in lockstep the states come in the simulator's batches: is it in lockstep too "
                    "([clock] mode, hil up --clock)?" if states.batched and last is None and alive == "alive" else "")
            log.error(f"the simulator is silent: no new state for {args.stall_timeout:g} s{where} "
                      f"(simulator {alive}){hint}")
            rc = EXIT_SILENT
            break
    if show:
        sys.stdout.write("\n")
    h.publish_if_due(last["t"] if last else 0.0, 0.0)     # a last health sample, for the report
    if stopper.stop and rc is None and (last is None or last["t"] < t_end):
        log.warning("stopped before the end of the scenario")
        rc = 130
    results = ev.finish()
    if failsafe_s > 0 and last is not None:
        share = 100.0 * failsafe_s / max(last["t"], 1e-9)
        log.warning(f"the failsafe was engaged for {failsafe_s:.2f} s of the run ({share:.0f} %): the "
                    "controller's commands were not reaching the simulator then (fins neutral, propeller "
                    "stopped); the criteria judge that run")
    passed = all(r["passed"] for r in results)
    if rc is None:
        rc = 0 if passed else EXIT_FAILED
    for r in results:
        v = r["value"]
        vs = "no samples" if v is None else f"{v:.3f}"
        log.info(f"criterion {'PASS' if r['passed'] else 'FAIL'}: {r['criterion']} (value {vs})")
    out = {
        "scenario": {"name": scenario.name, "path": scenario.path, "duration": scenario.duration,
                     "criteria": results, "passed": passed and rc == 0},
        "final_state": last,
        "wall_time": time.monotonic() - t_wall0,
        "alive_at_end": sorted(node.alive()),
        "lost": dict(presence.lost),
        "outages": list(presence.outages),     # roles lost during the run, and when they came back
        "failsafe_s": failsafe_s,              # sim time the failsafe held (the controller silent)
        "exit": rc,
    }
    if args.result:
        try:
            Path(args.result).write_text(json.dumps(out, indent=2))
        except OSError as e:
            log.error(f"cannot write the result to {args.result}: {e}")
    log.info(f"scenario {'passed' if out['scenario']['passed'] else 'FAILED'} (exit {rc})")
    return rc


def _matched(pub, timeout: float | None = None) -> bool:
    """Whether a typed line's publisher reaches a subscriber, waiting up to ``timeout``
    (MATCH_WAIT) s for Zenoh to match them: a sample put before that is lost."""
    end = time.monotonic() + (MATCH_WAIT if timeout is None else timeout)
    while not pub.matching:
        if time.monotonic() >= end:
            return False
        time.sleep(0.01)
    return True


def _interactive(node, d, states, pub, show, stopper, presence, log) -> int:
    try:
        envelope = Envelope.of(d.vehicle_file)      # the bounds of every typed command
    except ScenarioError as e:
        log.error(str(e))
        return 2
    lines: queue.SimpleQueue = queue.SimpleQueue()

    def reader():
        # bytes, decoded here: a byte that is not UTF-8 stays in the line (an escape the
        # parser refuses, naming it), where a strict text stdin would raise and end the input
        for raw in getattr(sys.stdin, "buffer", sys.stdin):
            lines.put(raw.decode(errors="surrogateescape") if isinstance(raw, bytes) else raw)
        lines.put(None)

    threading.Thread(target=reader, daemon=True).start()
    sp = Setpoints()
    typed_keys: set[str] = set()       # the set-points typed so far (parse_operator_line's given)
    last = None
    last_show = 0.0
    sent = None           # (t, fields, line, when) of the last command, until the controller's word on it
    last_ask = 0.0
    fault_pub = node.publisher(topics.FAULT, block=True)
    faults_sent: list = []    # (simulator's count before, seq, fields, line, when) until its word on each
    last_fault_ask = 0.0
    print(prompt(), flush=True)
    while not stopper.stop:
        s = states.latest()
        if s is not None:
            last = s
        presence.poll(last["t"] if last else None)
        node.health.publish_if_due(last["t"] if last else 0.0, d.health_interval)
        try:
            line = lines.get(timeout=0.05)
        except queue.Empty:
            line = ""
        if line is None or line.strip() in ("quit", "exit"):
            break
        if line.strip() == "status":
            print(status_line(last, node.alive(), presence.sim_health), flush=True)
            continue
        if line.split()[:1] in (["fault"], ["clear"]):
            try:
                fields = parse_fault_words(line.split())
            except FaultError as e:
                log.warning(f"fault refused: {e} (nothing sent)")
            else:
                if not _matched(fault_pub):
                    log.warning(f"fault not sent: {line.strip()!r}: nobody subscribes to {fault_pub.key} "
                                f"within {MATCH_WAIT:g} s (is the simulator up?)")
                    continue
                sim_cfg = node.query_config("simulator", timeout=0.5)
                late = faultcmd.past_end(fields, sim_cfg)    # at=T past the run's end (when it has one)
                if late is not None:
                    log.warning(f"fault refused: {late} (nothing sent)")
                    continue
                before = faultcmd.handled(sim_cfg)
                seq = fault_pub.put(fields, last["t"] if last else 0.0)
                log.info(f"fault sent: {line.strip()}")
                faults_sent.append((before, seq, fields, line.strip(), time.monotonic()))
        elif line.strip():
            try:
                new_sp = parse_operator_line(line, sp, envelope=envelope, given=typed_keys)
            except ValueError as e:
                log.warning(f"command refused: {e}")
            else:
                if not _matched(pub):
                    log.warning(f"command not sent: {line.strip()!r}: nobody subscribes to {pub.key} "
                                f"within {MATCH_WAIT:g} s (is the controller_proxy up?)")
                    continue
                sp = new_sp
                typed_keys |= operator_keys(line)
                t_cmd = last["t"] if last else 0.0
                pub.put(sp.as_command(), t_cmd)
                log.info(f"command sent: {line.strip()}")
                sent = (t_cmd, sp.as_command(), line.strip(), time.monotonic())
        now = time.monotonic()
        if sent is not None and now - sent[3] >= 0.2 and now - last_ask >= 0.25:
            # the controller has refused it (outside what it can carry) or taken it: say so if refused
            last_ask = now
            why = refusal_of(node.query_config("controller_proxy", timeout=0.3), sent[0], sent[1])
            if why is not None:
                log.warning(f"the controller_proxy refused the command {sent[2]!r}: {why}")
                sent = None
            elif now - sent[3] > ACK_WAIT:
                sent = None
        if faults_sent and now - last_fault_ask >= 0.25:
            # the simulator's word on each fault sent: applied (what) or refused (why)
            last_fault_ask = now
            cfg = node.query_config("simulator", timeout=0.3)
            for f in list(faults_sent):
                e = faultcmd.outcome(cfg, f[0], f[1], f[2], fault_pub.topic.suffix)
                if e is not None:
                    faults_sent.remove(f)
                    if e.get("result") == "applied":
                        log.info(f"the simulator applied {f[3]!r}: {e.get('fault')}")
                    else:
                        log.warning(f"the simulator refused {f[3]!r}: {e.get('why')}")
                elif now - f[4] > FAULT_WAIT:
                    faults_sent.remove(f)
                    log.warning(f"the simulator did not report handling {f[3]!r} within {FAULT_WAIT:g} s")
        if show and now - last_show > 0.2:
            last_show = now
            sys.stdout.write("\r" + status_line(last, node.alive(), presence.sim_health) + "\x1b[K")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
