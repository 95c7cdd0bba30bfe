"""Faults on demand, typed by a person: the operator's ``fault`` and ``clear`` commands
(interactive base) and ``hil fault`` (one shot, beside a running simulator).

    fault TARGET KIND [field=NAME] [value=X] [angle=DEG] [duration=S] [at=T]
    clear TARGET|all

``TARGET``/``KIND`` as in a scenario's ``[[faults]]`` (services/simulator/faults.py):
``fault imu bias field=gz value=0.01 duration=10``, ``fault gps dropout``,
``fault rudder jam angle=5``, ``fault prop power_loss``, ``clear all``.  ``at`` is the
simulation time to start (absent: now; already past: now too, and the simulator's word
says so: ``from t=10.02 s (asked for t=2, already past)``, the end staying ``at`` +
``duration``), ``duration`` how long (absent: until cleared; past the run's end: the
simulator's word says it is cut short),
``angle`` a jam's held angle in degrees (``value`` in radians otherwise).  A start at or
past the end of the simulator's run (its config's ``k_end``/``duration``: the scenario's
duration or ``--duration``) is refused, as is any fault once the run has ended; a run with
no set end (interactive, free running) takes any ``at``.

A command is checked whole, by the simulator's own parser, before anything goes on
the bus; the simulator checks it again when it arrives and lists every fault command
it handled, applied or refused with the reason, in its config (``fault_log``), which
is how :func:`send_fault` learns the outcome.

The interactive base puts its commands on ``base/fault`` (topics.FAULT), ``hil fault`` on a
key of its own, ``tools/fault`` (topics.TOOL_FAULT, the same fields): a key's seq is followed
as one publisher's, and the base's count and each ``hil fault`` run's (a new process, from
seq 0: a reset to its subscribers, not a gap) interleaved on one key made phantom seq gaps
(and could hide a real one).  The simulator takes both alike; its ``fault_log`` entry names
the key a command came on (``topic``).
"""
from __future__ import annotations

import math
import re
import time

from protocols import topics
from services.simulator.faults import FaultError, FaultInjector

_WORDS = {"field": "field", "value": "value", "angle": "angle_deg", "duration": "duration_s", "at": "t_s"}
USAGE = ("fault TARGET KIND [field=NAME] [value=X] [angle=DEG] [duration=S] [at=T]  |  clear TARGET|all")


def repeated_keys(words: list[str]) -> list[str]:
    """A message for each key of ``key=value`` words typed more than once (fault words and
    operator commands alike: a command is taken whole, never with one of two values)."""
    keys = [w.partition("=")[0] for w in words if "=" in w]
    return [f"{k!r} given {keys.count(k)} times" for k in dict.fromkeys(keys) if keys.count(k) > 1]


def parse_fault_words(words: list[str]) -> dict:
    """``["fault", "imu", "bias", "value=0.01"]`` or ``["clear", "imu"]`` -> the
    topics.FAULT fields; raises FaultError naming every bad word (nothing is sent)."""
    if not words or words[0] not in ("fault", "clear"):
        raise FaultError(f"expected: {USAGE}")
    if words[0] == "clear":
        if len(words) != 2:
            raise FaultError(f"clear takes one target or 'all', got {' '.join(words[1:]) or 'nothing'!r}")
        fields = {"target": words[1], "kind": "clear"}
    else:
        if len(words) < 3 or "=" in words[1] or "=" in words[2]:
            raise FaultError(f"expected: {USAGE}")
        table: dict = {"target": words[1], "kind": words[2]}
        bad = repeated_keys(words[3:])
        for w in words[3:]:
            k, eq, v = w.partition("=")
            if not eq:
                bad.append(f"{w!r}: expected key=value with key one of {sorted(_WORDS)}")
            elif k not in _WORDS:
                bad.append(f"{k!r}: unknown key; expected one of {sorted(_WORDS)}")
            elif k == "field":
                table["field"] = v
            else:
                try:
                    table[_WORDS[k]] = float(v)
                except ValueError:
                    bad.append(f"{k}={v!r}: expected a number")
        if bad:
            raise FaultError("; ".join(bad))
        fields = table
    check_fault(fields)
    if "angle_deg" in fields:               # the bus topic carries the angle as value, rad
        fields["value"] = math.radians(fields.pop("angle_deg"))
    return fields


def check_fault(fields: dict) -> None:
    """The simulator's own check (FaultInjector.apply on a throw-away injector), with
    the messages it would log; raises FaultError."""
    try:
        FaultInjector().apply(dict(fields), 0.0)
    except FaultError as e:
        msg = str(e).replace("fault command.", "").replace("fault command: ", "")
        for word, key in _WORDS.items():      # the typed words, not the table's keys
            msg = re.sub(rf"\b{key}\b", word, msg)
        raise FaultError(msg) from None


def run_end(cfg: dict | None) -> float | None:
    """The simulation time at which the simulator's run ends (its config's ``k_end`` steps of
    ``dt``, else its ``duration``), or None when it has no set end (interactive, free running)."""
    cfg = cfg or {}
    k_end, dt, dur = cfg.get("k_end"), cfg.get("dt"), cfg.get("duration")
    ok = (lambda x: isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x))
    if isinstance(k_end, int) and not isinstance(k_end, bool) and ok(dt) and dt > 0:
        return k_end * dt
    return float(dur) if ok(dur) else None


def past_end(fields: dict, cfg: dict | None) -> str | None:
    """Why a fault command cannot act in the simulator's run (its config `cfg`): its start
    ``at=T`` is at or past the run's end, or the run has ended already; None when it can
    (no set end: any time is accepted)."""
    ended = (cfg or {}).get("ended_at")
    if isinstance(ended, (int, float)) and not isinstance(ended, bool):
        return f"the simulator's run has ended (at t = {ended:g} s): no fault command can act any more"
    end = run_end(cfg)
    if end is None or fields.get("kind") == "clear":
        return None
    t_s = fields.get("t_s")
    if isinstance(t_s, (int, float)) and not isinstance(t_s, bool) and t_s >= end:
        return (f"at={t_s:g}: the run ends at t = {end:g} s (the simulator's duration), so a fault "
                f"starting at t = {t_s:g} s would never act; give at < {end:g}")
    return None


def handled(cfg: dict | None) -> int:
    n = (cfg or {}).get("fault_commands")
    return n if isinstance(n, int) else 0


def outcome(cfg: dict | None, after: int, seq: int, fields: dict, topic: str | None = None) -> dict | None:
    """The simulator's word on the command with this seq and these fields, handled after
    its count was `after` (None: not yet); `topic`: the key's suffix it was put on
    ("base/fault", "tools/fault"), when given an entry of the other key is not it (an entry
    naming no key, a simulator's from before keys were named, matches any)."""
    for e in (cfg or {}).get("fault_log", []):
        if (isinstance(e, dict) and isinstance(e.get("n"), int) and e["n"] > after
                and e.get("seq") == seq and e.get("command") == fields
                and (topic is None or e.get("topic", topic) == topic)):
            return e
    return None


def sample_time(clock: dict | None, sim_cfg: dict | None) -> float:
    """The simulation time to stamp a fault command with (its sample's ``t``, which a
    recording files it under): the simulator's latest clock sample, else the time its run
    ended at, else 0 (a run not begun)."""
    if isinstance(clock, dict) and isinstance(clock.get("t"), float):
        return clock["t"]
    ended = (sim_cfg or {}).get("ended_at")
    return float(ended) if isinstance(ended, (int, float)) and not isinstance(ended, bool) else 0.0


def send_fault(node, pub, fields: dict, t: float = 0.0, timeout: float = 3.0) -> tuple[bool | None, str]:
    """Put one fault command on the bus and wait for the simulator to handle it:
    (True, what it applied), (False, why it refused), (None, why there is no word)."""
    before = handled(node.query_config("simulator", timeout=1.0))
    seq = pub.put(fields, t)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        cfg = node.query_config("simulator", timeout=0.5)
        e = outcome(cfg, before, seq, fields, pub.topic.suffix)
        if e is not None:
            if e.get("result") == "applied":
                return True, str(e.get("fault", "applied"))
            return False, str(e.get("why", "refused"))
        time.sleep(0.05)
    return None, f"the simulator did not report handling it within {timeout:g} s (is it stepping?)"


# --- hil fault ---------------------------------------------------------------
def add_command(sub) -> None:
    from services.runtime.session import add_zenoh_args

    p = sub.add_parser("fault", help="inject or clear a fault in the running simulator",
                       description="Inject a fault into the running simulator, or clear one, and print "
                                   "what it applied (exit 0) or why it refused (exit 2; 1: no simulator, or "
                                   "no word from it). Usage: hil "
                                   + USAGE.replace("  |  clear", "  |  hil fault clear"),
                       epilog="examples: hil fault imu bias field=gz value=0.01 duration=10;  "
                              "hil fault gps dropout;  hil fault rudder jam angle=5;  hil fault clear all")
    p.add_argument("words", nargs="+", metavar="WORD", help="TARGET KIND [key=value ...], or clear TARGET|all")
    from services.runtime.cli import positive_float
    p.add_argument("--timeout", type=positive_float, default=3.0, help="s to wait for the simulator (> 0, default 3)")
    p.add_argument("--vehicle", default=None,
                   help="key prefix hil/VEHICLE/... (default: that of the hil up run it joins, else pirajuba)")
    add_zenoh_args(p)
    p.set_defaults(func=cmd_fault)


def cmd_fault(args) -> int:
    import os
    import sys

    from services.runtime.node import Node
    from services.runtime.runs import tool_vehicle
    from services.runtime.session import ZenohConfigError, options_from_args

    words = list(args.words)
    words = words if words[0] == "clear" else ["fault", *words]
    try:
        fields = parse_fault_words(words)
    except FaultError as e:
        print(f"hil fault: {e}", file=sys.stderr)
        return 2
    from services.runtime.cli import vehicle_error
    if args.vehicle is not None and (bad := vehicle_error(args.vehicle, args.vehicle)):   # before any session
        print(f"hil fault: {bad}: nothing sent", file=sys.stderr)
        return 2
    role = f"fault-{os.getpid()}"
    try:
        opts = options_from_args(args, role, attach=True)     # beside a hil up run: join it (and its vehicle)
        vehicle = tool_vehicle(args.vehicle)
        if bad := vehicle_error(args.vehicle, vehicle):     # (a run's vehicle)
            print(f"hil fault: {bad}: nothing sent", file=sys.stderr)
            return 2
        node = Node(role, vehicle=vehicle, zenoh=opts, announce=False)
    except (ZenohConfigError, ValueError) as e:
        print(f"hil fault: {e}", file=sys.stderr)
        return 2
    try:
        clock = node.subscribe(topics.CLOCK, maxlen=8)    # the run's time, for the command's t
        if not node.wait_for(["simulator"], args.timeout):
            print(f"hil fault: no simulator on the bus within {args.timeout:g} s: nothing sent", file=sys.stderr)
            return 1
        sim_cfg = node.query_config("simulator", timeout=1.0)
        why = past_end(fields, sim_cfg)
        if why is not None:        # the run's end, from the simulator's config: refused, nothing sent
            print(f"hil fault: {why}: nothing sent", file=sys.stderr)
            return 2
        node.settle_links()      # linked to the tools beside the run (a hil record) before the one put
        pub = node.publisher(topics.TOOL_FAULT, block=True)    # a key of its own: one publisher a key
        end = time.monotonic() + args.timeout
        while not pub.matching and time.monotonic() < end:
            time.sleep(0.01)
        ok, what = send_fault(node, pub, fields, t=sample_time(clock.latest(), sim_cfg), timeout=args.timeout)
    finally:
        node.close()
    if ok:
        print(f"hil fault: applied: {what}")
        return 0
    print(f"hil fault: {'refused by the simulator: ' if ok is False else ''}{what}", file=sys.stderr)
    return 2 if ok is False else 1
