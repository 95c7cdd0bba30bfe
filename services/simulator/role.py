"""The ``simulator`` role: steps the vehicle model on the bus.

Subscribes to the controller's actuator commands (topics.ACTUATOR_CMD) and
publishes the truth state (topics.STATE), the clock (topics.CLOCK), the
achieved actuator states (topics.ACTUATOR_STATE), the virtual sensors
(``simulator/sensors/*``) and its timing health.

Clock modes (``--clock``):

* ``realtime``: a fixed period against absolute deadlines (RealtimeClock of
  the runtime: TET, CPU Eq. (10), overruns in the health topic).  The latest
  command received is applied at each step.  Failsafe: when no command has
  arrived for ``failsafe.command_timeout`` s, fins go neutral (or hold) and
  the propeller stops (or holds), the state's ``failsafe`` field is true;
  it releases as soon as commands come back.
* ``lockstep``: publish step k, advance only when the controller's command
  answering k (field ``k``) arrives.  No wall clock enters the dynamics, so a
  run repeats bit for bit.  A silent controller ends the run with an error
  naming it (exit status 3).

A diverged model (a state element not finite, or a body velocity far beyond
anything the vehicle can do: ``model.NU_DIVERGED``) ends the run at once, before
that state is published, with one error line naming the simulation time and
the first bad state field (exit status 6).  Checked once per step.

``--duration S`` stops stepping after S s of simulation time (the role stays
up, publishing its final state and health, until it is terminated).  The
config's ``run`` is ``waiting``, ``running``, then ``ended`` (with ``ended_at``)
when the run ends, at its end or on SIGTERM/SIGINT; its closing counts
(``command_lateness``: CommandDeadline) are in it by then.  A run stopped by a
signal holds that config for a ``hil up`` supervisor on the bus until its second
signal (at most CLOSING_HOLD s): the config is a queryable, gone with the process.
``--wait-operator`` holds step 0 until the operator (the ``base`` role) says
that its scenario's commands have reached the controller (its config
queryable reports ``plan = "delivered"``; an interactive base says so once
every role it waits for is up); ``hil up`` uses it, so scenario time equals
simulation time, lockstep runs repeat bit for bit, and no run (interactive
ones too) starts with the simulator stepping before the controller answers.
A fault command (``base/fault``, the operator's, or ``tools/fault``, ``hil fault``'s: a key
each, so that each key's seq is one publisher's) starting at or past the run's end
(``--duration`` or the scenario's) is refused with the reason, as is every
fault command once the run has ended; one applied is said as it truly acts: from the
time it was applied when its start ``at=T`` had passed, and cut short when it would end
after the run.  Each fault, the scenario's ``[[faults]]`` and the bus's alike, is said when it
begins and when it ends (one acting still at the run's end ends with it); a scenario fault's
begin and end are in the config's ``fault_log`` too (``source`` "scenario", beside the bus
commands' "bus"), and ``faults_acted`` counts the faults that acted by source.  A vehicle
file (the scenario's or the deploy file's) whose name is not the key prefix (the deploy file's ``vehicle``, or --vehicle-name when it names another:
hil up passes the deploy file's own) is said in a warning: the run's samples are filed
under the prefix.

Nothing but decoding and queueing happens in Zenoh's callbacks.
"""
from __future__ import annotations

import argparse
import collections
import math
import sys
import time
import uuid

import numpy as np

from protocols import topics
from services.base.common import (PresenceLog, Stopper, Throttled, add_common_args, load_config,
                                  setup_logging, zenoh_options)
from services.base.deploy import rate_error
from services.base.faultcmd import past_end, run_end
from services.base.scenario import scenario_digest

ROLE = "simulator"
FAILSAFE_KEEP = 20      # failsafe episodes listed in the config (the newest)
EXIT_LOCKSTEP_TIMEOUT = 3
EXIT_SIM_ERROR = 5
EXIT_DIVERGED = 6

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil run simulator", description=__doc__.split("\n\n")[0])
    add_common_args(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default=None)
    p.add_argument("--rate", type=float, default=None, help="step rate, Hz (default: config)")
    p.add_argument("--any-rate", action="store_true",
                   help="run even below the vehicle's lowest stable step rate (to study integration error)")
    p.add_argument("--duration", type=float, default=None, help="stop stepping after S s of simulation time")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario TOML: initial state and environment table")
    p.add_argument("--wait-operator", action="store_true",
                   help="hold step 0 until the base role has delivered its scenario's commands")
    p.add_argument("--low-latency", action="store_true", default=None)
    p.add_argument("--command-timeout", type=float, default=None, help="failsafe timeout, s (realtime)")
    return p


def step_in_water(model, envm, x, cmd, t: float, dt: float, env, env_mid) -> None:
    """One RK4 step of ``x`` from t, the water (``envm``: an Environment) held at the step's
    midpoint: at t + dt/2 and where the vehicle is then, x + (dt/2) R v, filled into
    ``env_mid`` for the hull ``env`` declares; the hull the step declares goes back to ``env``
    for its next fill (``env`` itself, the water of the state at t, is left for its samples).
    Held at the step's start, the water's forcing was first order in dt and left a mean force:
    a neutral hull in a 1 m, 5 s wave at 3 m sank 1.35 mm/s at 100 Hz (2.6 at 50 Hz) and drifted
    at 0.75 of a particle's speed; at the midpoint it keeps its depth to 1e-5 m/s.  Still water
    with a current that does not change with depth or time: the same water, bit for bit, and
    ``env`` is used as it is (Environment.uniform: no second fill)."""
    from services.simulator.model import position_rate_nb

    if envm.uniform:
        model.step(x, cmd, dt, env)
        return
    h = 0.5 * dt
    rn, re, rd = position_rate_nb(x)
    mid = (x[6] + h * rn, x[7] + h * re, x[8] + h * rd)
    env_mid[11:14] = env[11:14]
    envm.fill(env_mid, t + h, mid)
    model.step(x, cmd, dt, env_mid)
    env[11:14] = env_mid[11:14]


class Simulation:
    """The model, its environment and sensors, stepped by the role's loop."""

    def __init__(self, deploy, scenario, dt: float, log):
        from services.simulator.vehicle import load_vehicle
        from services.simulator.model import VehicleModel, make_env

        from services.simulator.environment import Environment

        self.vehicle = load_vehicle(getattr(scenario, "vehicle", None) or deploy.vehicle_file)
        self.model = VehicleModel(self.vehicle)
        self.envm = Environment.from_config(scenario.environment if scenario else {}, deploy.seed)
        ini = scenario.initial if scenario else {}
        # no [initial] depth: floating at rest at its waterline, in the scenario's water (a CB at the
        # mean level, half the hull out of the water, dropped it 1.1 m and back); a vehicle that
        # does not float there: its CB at the mean level
        depth = ini.get("depth")
        if depth is None:
            surface = make_env(rho=self.envm.water_column.rho_at(0.0), g=self.envm.g)
            depth = self.model.floating_depth(surface) or 0.0
        self.x = self.model.initial_state(depth=depth, heading=ini.get("heading", 0.0),
                                          speed=ini.get("speed", 0.0), north=ini.get("north", 0.0),
                                          east=ini.get("east", 0.0))
        self.env = make_env(rho=1025.0, current_ned=(0.0, 0.0, 0.0))
        self.env_mid = self.env.copy()      # the water at each step's midpoint (step)
        self.dt = dt
        if self.envm.waves is not None:
            # [initial] depth is below the free surface where the vehicle starts, at t = 0: a start
            # at the surface floats on the wave there (a start from the mean level in a trough had
            # the hull fall in from the air and go under for most of a minute); no waves: the same
            self.x[8] -= float(self.envm.surface_elevation(0.0, self.x[6], self.x[7]))
        # [initial] speed is through the water: the vehicle starts moving with the water there
        # (current, wave orbits), as one released in it does
        self.model.move_with_water(self.x, self.env, lambda env: self.envm.fill(env, 0.0, self.x[6:9]))
        from services.simulator.faults import FaultError, full_scales
        from services.simulator.sensors import SensorSuite

        where = f"{getattr(scenario, 'path', None) or 'scenario'}: "
        try:
            self.suite = SensorSuite(self.vehicle, scenario.raw if scenario else {}, deploy.seed)
            # a bias or noise is held to the full scale its sensor declares (its unit's otherwise),
            # the scenario's [[faults]] as the bus commands to come
            self.suite.faults.hold_to(full_scales(self.suite.by_name, getattr(self.envm, "water_column", None)),
                                      where)
        except FaultError as e:     # (the scenario's [[faults]]: said with its file)
            msg = str(e)
            raise FaultError(msg if msg.startswith(where) else where + msg) from None
        self.cmd = self.model.command(delta_r=0.0, delta_e=0.0, delta_a=0.0, prop_rps=0.0)
        if ini.get("speed", 0.0) > 0.0:
            self.cmd[3] = self.model.cruise_rps(ini["speed"])
        bad = self.model.divergence(self.x)       # also compiles the per-step check
        if bad:
            raise ValueError(f"initial state: {bad}")
        self.warm_up()

    def warm_up(self) -> None:
        """Compile (numba) and exercise everything a step calls, before the role
        says it is alive: the first real step must not take seconds."""
        x0 = self.x.copy()
        env0 = self.env.copy()
        self.model.step(x0, self.cmd, self.dt, env0)
        self.model.sample(x0, self.cmd, env0)

    def fill_env(self, t: float):
        self.envm.fill(self.env, t, self.x[6:9])

    def set_command(self, c: dict) -> None:
        self.cmd = self.model.command(delta_r=c["delta_r"], delta_e=c["delta_e"],
                                      delta_a=c["delta_a"], prop_rps=c["prop_rps"])

    def failsafe_command(self, fins: str, prop: str):
        c = self.cmd.copy()
        if fins == "neutral":
            c[0:3] = 0.0
        if prop == "stop":
            c[3] = 0.0
        return c

    def step(self, cmd, t: float) -> None:
        step_in_water(self.model, self.envm, self.x, self.faulted(cmd, t), t, self.dt, self.env, self.env_mid)

    def divergence(self, k: int) -> str | None:
        """None while the state after step k is sane (one compiled pass over the
        state vector); else the error line that ends the run."""
        bad = self.model.divergence(self.x)
        if bad is None:
            return None
        return (f"the model diverged at t={k * self.dt:.3f} s (step {k}): {bad}; "
                f"the run is stopped (last sane state: step {k - 1})")

    def faulted(self, cmd, t: float):
        """The command the actuators really follow under the run's actuator faults
        (faults.py): a jammed surface or fin holds its angle, a propeller or fin
        without power gets 0.  The controller's own command is what is published."""
        fi = self.suite.faults
        if not fi.faults:
            return cmd
        x = self.x
        dr, de, da = self.model.demix(x[13:17])
        c = fi.transform_command(t, {"delta_r": cmd[0], "delta_e": cmd[1], "delta_a": cmd[2], "prop_rps": cmd[3]},
                                 {"delta_r": dr, "delta_e": de, "delta_a": da, "prop_rps": float(x[21])})
        held = fi.transform_fins(t, np.full(4, np.nan), x[13:17])   # NaN: no fin fault
        return self.model.command(**c, fin_overrides={i: float(a) for i, a in enumerate(held)
                                                      if not math.isnan(a)})

    def apply_fault(self, f: dict, t: float):
        """A fault command from the bus (topics.FAULT, topics.TOOL_FAULT): the Fault it started (None for a
        clear); FaultError if bad, nothing applied."""
        return self.suite.apply_fault(f, t)

    def state_sample(self, k: int, failsafe: bool) -> dict:
        # state, actuator states and specific force in one compiled call; the
        # latter two are kept for other_samples of the same step
        s, self._ac, self._sf = self.model.sample(self.x, self.cmd, self.env)
        self._sample_x = self.x.copy()
        s["k"], s["failsafe"] = k, failsafe
        return s

    def other_samples(self, k: int, t: float, cmd, failsafe: bool, s: dict) -> list[tuple[str, dict]]:
        """Actuator states and the sensor samples due at step k (after the state is out)."""
        if cmd is self.cmd and np.array_equal(self._sample_x, self.x):
            a, f = self._ac, self._sf
        else:
            _, a, f = self.model.sample(self.x, cmd, self.env)
        a["k"], a["failsafe"] = k, failsafe
        out = [("simulator/actuators", a)]
        for suffix, fields in self.suite.step(t, s, f, self.envm):
            out.append((suffix if suffix.startswith("simulator/") else f"simulator/{suffix}", fields))
        return out


class FaultLog:
    """The fault commands from the bus this simulator handled (its config's ``fault_commands``,
    a count, and ``fault_log``, the last ones: n, seq, ``topic`` (the key it came on: "base/fault"
    or "tools/fault"), t, command, result, fault or why, ``source`` "bus"), how ``hil fault`` and
    the operator learn what became of theirs; and,
    in the same ``fault_log`` in the order they came, each scenario fault's begin and end
    (``source`` "scenario", index, event "began" / "ended", t, fault: Fault.describe), every
    one of them kept (a scenario has so many), so that the report shows what the run went
    through.  ``faults_acted``: how many faults began to act, by source."""

    KEEP = 32

    def __init__(self):
        self.handled = 0
        self.last: collections.deque = collections.deque(maxlen=self.KEEP)
        self.scenario: list[tuple[int, dict]] = []
        self._n = 0           # order of every entry, bus and scenario alike

    def add(self, entry: dict) -> None:
        self.handled += 1
        self._n += 1
        self.last.append((self._n, {"source": "bus", **entry}))

    def add_scenario(self, entry: dict) -> None:
        self._n += 1
        self.scenario.append((self._n, {"source": "scenario", **entry}))

    def entries(self) -> list[dict]:
        """The config's ``fault_log``: every scenario event and the last bus commands, in order."""
        return [e for _, e in sorted([*self.last, *self.scenario], key=lambda x: x[0])]


def fault_event(event: tuple, cfg: dict | None) -> tuple[str, dict | None]:
    """A fault's begin or end (FaultInjector.events: t, "began" | "ended", Fault) as the log
    line and, for a scenario fault, its fault_log entry (None: a bus fault's, whose command
    has its entry already): said as fault_reply says an applied one (Fault.describe, with the
    run's end, `cfg`), with the scenario fault's index."""
    t, what, f = event
    end = run_end(cfg)
    text = f.describe(run_end=end)
    if what == "ended" and t + 1e-9 < f.t_start + f.duration and not f.cut_short(end):
        text += f", ended with the run at t={t:g} s"        # (FaultInjector.close: one with no set end)
    line = f"t={t:.2f} s: {f.source if f.origin == 'scenario' else 'fault from the bus'} {what}: {text}"
    if f.origin != "scenario":
        return line, None
    return line, {"index": f.index, "event": what, "t": round(t, 9), "fault": text}


def fault_reply(applied, command: dict, cfg: dict | None) -> str:
    """The simulator's word on a fault command it applied (its log line, the ``fault`` of its
    fault_log entry, which ``hil fault`` and the operator print): the Fault as it truly acts,
    from the time it was applied when its asked start had passed, and cut short by the end of
    the run (`cfg`: the simulator's config, faultcmd.run_end) when it would end after it."""
    if applied is None:
        return f"cleared {command.get('target', 'all')}"
    return applied.describe(run_end=run_end(cfg))


def prefix_source(d, vehicle_name: str | None) -> str:
    """Where the bus's key prefix ``d.vehicle`` came from, for the vehicle-prefix warning:
    --vehicle-name when it named a prefix of its own (a lab machine's ``hil run simulator
    --vehicle-name X``), else the deploy file's ``vehicle``, also when --vehicle-name only
    repeats it (as hil up passes the deploy file's vehicle to every role)."""
    from services.base.deploy import Deploy

    own = d.raw.get("vehicle", Deploy.vehicle)
    return "--vehicle-name" if vehicle_name and vehicle_name != own else f"{d.path}: vehicle"


def cut_short_notes(faults, cfg: dict | None) -> list[str]:
    """A line for each of the scenario's faults (``[[faults]]``, in order) that the run's end
    (`cfg`: the simulator's config, faultcmd.run_end) cuts short; none in a run with no set end."""
    end = run_end(cfg)
    if end is None:
        return []
    return [f"scenario faults[{i}]: {f.describe(run_end=end)}" for i, f in enumerate(faults) if f.cut_short(end)]


def vehicle_source(scenario_path, sc_vehicle, vehicle_file_arg: str | None, d) -> str:
    """Where the vehicle file came from, for the vehicle-prefix warning: the scenario's
    ``vehicle``, else --vehicle-file (hil up passes only a scenario's own that way), else the
    deploy file's ``vehicle_file``."""
    if sc_vehicle:
        return f"{scenario_path}: vehicle = {str(sc_vehicle)!r}"
    if vehicle_file_arg:
        return f"--vehicle-file {vehicle_file_arg}"
    return f"{d.path}: vehicle_file"


class CountingStopper(Stopper):
    """The role's Stopper, counting the signals too: a second one ends hold_closing_config."""

    def __init__(self):
        self.signals = 0
        super().__init__()

    def _handler(self, signum, frame):
        self.signals += 1
        super()._handler(signum, frame)


CLOSING_HOLD = 2.0      # s a run cut short by a signal keeps its closing config up for hil up


def hold_closing_config(node, stopper: CountingStopper, hold: float = CLOSING_HOLD, poll: float = 0.01) -> float:
    """A run cut short by a signal: its closing config (run "ended", the final command_lateness)
    is only a queryable, gone with the process.  While a ``hil up`` supervisor is on the bus it
    asks for it after its first SIGTERM and stops the roles with a second: wait for that, for
    the supervisor to go, or `hold` s.  Alone (``hil run simulator``, Ctrl-C) no wait.  Returns
    the time waited."""
    t0 = time.monotonic()
    while (stopper.signals < 2 and time.monotonic() - t0 < hold and "supervisor" in node.alive()):
        time.sleep(poll)
    return time.monotonic() - t0


class CommandDeadline:
    """The controller's deadline in realtime, counted by the one that knows every step: the
    command answering state k (its ``k``) is in time when it is here before the step from
    state k is taken; later, that step ran on an older command.  Two views, both in the
    config's ``command_lateness``:

    * the commands: ``commands`` accepted, ``late`` of them (their k older than the state the
      simulator is at when they come), by up to ``max_steps_late`` steps;
    * the steps: ``steps`` taken; of those after the first (which runs on the command the run
      starts with: the answers to the state published while waiting are not this run's),
      ``stale_steps`` ran on an older command than the one for the state before them (failsafe
      steps too), ``stale_late`` of them because that command came only after the step had
      begun, ``stale_none`` because it never came during the run (the controller or its proxy
      skipped that state).  steps = 1 + (steps in time) + stale_steps.
    """

    KEEP = 4096          # stale steps still waiting for their late command (older ones: none came)

    def __init__(self):
        self.commands = self.late = self.max_steps_late = 0
        self.steps = self.stale = self.stale_late = 0
        self.in_force: int | None = None          # k of the command in force (the last applied)
        self._waiting: dict[int, None] = {}       # stale steps' k, oldest first, whose command may still come

    def command(self, ck: int, k: int) -> None:
        """A command answering state `ck`, applied while the simulator is at state `k`."""
        self.commands += 1
        self.in_force = ck
        lag = k - ck
        if lag > 0:
            self.late += 1
            if lag > self.max_steps_late:
                self.max_steps_late = lag
            if ck in self._waiting:                    # the command of a stale step, come late
                del self._waiting[ck]
                self.stale_late += 1

    def step(self, k: int, failsafe: bool = False) -> None:
        """The step from state `k` is taken (on the failsafe command when `failsafe`)."""
        self.steps += 1
        if self.steps == 1:
            return
        if failsafe or self.in_force != k:
            self.stale += 1
            self._waiting[k] = None
            if len(self._waiting) > self.KEEP:
                del self._waiting[next(iter(self._waiting))]

    def as_dict(self) -> dict:
        return {"commands": self.commands, "late": self.late, "max_steps_late": self.max_steps_late,
                "steps": self.steps, "stale_steps": self.stale, "stale_late": self.stale_late,
                "stale_none": self.stale - self.stale_late}


def _finite_command(c: dict) -> str | None:
    for n in ("delta_r", "delta_e", "delta_a", "prop_rps"):
        if not math.isfinite(c[n]):
            return f"{n} = {c[n]!r} is not finite"
    return None


def _behind_proxy(node) -> str:
    """Who the silence is likely to be, for the lockstep timeout's message: the
    controller_proxy itself (not alive), or the controller it talks to."""
    if "controller_proxy" not in node.alive():
        return ", which is not alive"
    cc = node.query_config("controller_proxy", timeout=0.5) or {}
    ctl = cc.get("controller")
    if ctl == "wire-external":
        return (", alive: the external controller behind it sent no answer over the wire - is the "
                "embedded computer running and sending to the proxy's endpoints (hil topic config "
                "controller_proxy)?")
    if ctl == "wire-stand-in":
        return ", alive: its stand-in wire controller sent no answer (see the role's log)"
    return ", alive, but it did not answer"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = setup_logging(ROLE, args.log_level)
    d = load_config(args, ROLE, log)
    if d is None:
        return 2
    scenario = None
    if args.scenario:
        from services.base.scenario import ScenarioError, load_scenario
        try:
            scenario = load_scenario(args.scenario, vehicle_file=d.vehicle_file)
        except ScenarioError as e:
            log.error(str(e))
            return 2
    mode = args.clock or d.clock
    rate = args.rate if args.rate is not None else d.rate   # (--rate 0 is refused, not the config's)
    if rate_error(rate):
        log.error(rate_error(rate))
        return 2
    # the fixed-step RK4 must resolve the vehicle's fastest damped mode (step_rate.py);
    # the vehicle is the one Simulation builds: the scenario's own, else the deploy file's
    from services.simulator.step_rate import check_step_rate, step_rate_note
    from services.simulator.vehicle import VehicleError
    try:
        too_slow = check_step_rate(rate, getattr(scenario, "vehicle", None) or d.vehicle_file)
        coarse = step_rate_note(rate, getattr(scenario, "vehicle", None) or d.vehicle_file)
    except (VehicleError, ValueError) as e:
        log.error(f"cannot build the simulation: {e}")
        return 2
    if too_slow and not args.any_rate:
        log.error(too_slow)
        return 2
    if too_slow:
        log.warning(f"{too_slow} -- running anyway (--any-rate): expect integration error, "
                    "and a diverging run ends with exit 6")
    elif coarse:
        log.warning(coarse)
    for name in ("duration", "command_timeout"):
        v = getattr(args, name)
        if v is not None and not (v > 0 and math.isfinite(v)):
            log.error(f"--{name.replace('_', '-')} {v!r}: expected a positive number of seconds")
            return 2
    dt = 1.0 / rate
    duration = args.duration if args.duration is not None else (scenario.duration if scenario else None)
    k_end = int(round(duration / dt)) if duration is not None else None
    cmd_timeout = args.command_timeout or d.command_timeout
    low_lat = d.low_latency if args.low_latency is None else args.low_latency

    try:
        sim = Simulation(d, scenario, dt, log)
    except (VehicleError, ValueError) as e:
        log.error(f"cannot build the simulation: {e}")
        return 2
    # the key prefix hil/{vehicle}/... (the deploy file's vehicle, or --vehicle-name) names every role's
    # samples; a vehicle file chosen by name but named otherwise is said (a bench may have its own prefix)
    sc_vehicle = getattr(scenario, "vehicle", None)
    if (sc_vehicle or d.vehicle_file) and sim.vehicle.name != d.vehicle:
        from services.base.deploy import vehicle_prefix_note
        what = vehicle_source(getattr(scenario, "path", None), sc_vehicle, args.vehicle_file, d)
        log.warning(vehicle_prefix_note(d, sim.vehicle.name, what, prefix_source(d, args.vehicle_name)))

    from services.runtime.node import Node
    stopper = CountingStopper()
    cfg = {"clock": mode, "rate": rate, "dt": dt, "duration": duration, "k_end": k_end, "vehicle": sim.vehicle.name,
           "command_timeout": cmd_timeout, "failsafe": {"fins": d.failsafe_fins, "propeller": d.failsafe_propeller},
           "scenario": getattr(scenario, "path", None),
           "scenario_sha256": scenario_digest(getattr(scenario, "path", None)),
           "run_id": uuid.uuid4().hex,      # this process's run: the base's plan names the run it is for
           # "waiting" for the operator's plan (--wait-operator), else "running": the base checks it
           "run": "waiting" if args.wait_operator else "running"}
    for note in cut_short_notes(sim.suite.faults.faults, cfg):
        log.info(note)
    try:
        node = Node(role=ROLE, vehicle=d.vehicle, zenoh=zenoh_options(args, d, ROLE), config=cfg, announce="later")
    except Exception as e:
        log.error(f"cannot open the Zenoh session: {e}")
        return 2
    with node:
        presence = PresenceLog(node, log)
        crit = mode == "lockstep"
        from services.runtime.clock import FOLLOWER_TAKE_INTERVAL
        # the state and the actuator states in batches too, while a follower takes them so (platform,
        # interface, base in lockstep: subscribed batched, woken once per batch instead of once per step)
        # (lockstep: from the first step; realtime: while a follower in lockstep takes them)
        pubs = {t.suffix: node.publisher(t, block=crit, batch=FOLLOWER_TAKE_INTERVAL if t in topics.LOCKSTEP_BATCHED
                                         else 0.0, batch_always=crit)
                for t in (topics.STATE, topics.CLOCK, topics.ACTUATOR_STATE)}
        from protocols.topics import REGISTRY
        for t in REGISTRY:
            if t.role == ROLE and t.name.startswith("sensors/"):
                # lockstep: the wire proxy answers from the sensors, so they must
                # not be dropped under load either (runs repeat bit for bit)
                pubs[t.suffix] = node.publisher(t, block=crit)
        cmd_sub = node.subscribe(topics.ACTUATOR_CMD, maxlen=256)
        # the operator's (base/fault) and hil fault's (tools/fault): one publisher per key, each seq its own
        fault_subs = [node.subscribe(tp, maxlen=64) for tp in (topics.FAULT, topics.TOOL_FAULT)]
        node.announce()      # alive once subscribed
        refused = Throttled(log)
        fault_log = FaultLog()
        injector = sim.suite.faults
        seen = [0]          # FaultInjector.events said so far

        def faults_seen() -> None:
            """Each fault's begin and end (scenario and bus alike) in the log; a scenario fault's in
            the config's fault_log too; the counts of those that acted (faults_acted)."""
            if len(injector.events) == seen[0]:
                return
            for ev in injector.events[seen[0]:]:
                line, entry = fault_event(ev, node.config)
                log.info(line)
                if entry is not None:
                    fault_log.add_scenario(entry)
            seen[0] = len(injector.events)
            node.set_config({**node.config, "fault_log": fault_log.entries(), "faults_acted": injector.acted()})

        def faults_from_bus(t: float) -> None:
            """Fault commands from the bus take effect at the next step, whole or not at all (those
            of one step: the operator's first, then hil fault's)."""
            faults_seen()         # (those that began or ended in the steps before)
            if not any(sub.pending() for sub in fault_subs):
                return
            from services.simulator.faults import FaultError
            for f, on in [(f, sub.topic.suffix) for sub in fault_subs for f in sub.drain()]:
                entry = {"n": fault_log.handled + 1, "seq": f.get("seq"), "topic": on, "t": round(t, 9),
                         # (long strings cut short)
                         "command": {k: v[:200] if isinstance(v, str) else v for k, v in f.items()
                                     if k not in ("t", "seq")}}
                try:
                    late = past_end(f, node.config)      # at=T at or past this run's end: never acts
                    if late is not None:
                        raise FaultError(late)
                    applied = sim.apply_fault(f, t)
                except FaultError as e:
                    node.health.add_rejected(1)
                    refused(f"t={t:.2f} s: fault command refused: {e}")
                    entry.update(result="refused", why=str(e))
                else:
                    what = fault_reply(applied, f, node.config)
                    log.info(f"t={t:.2f} s: fault command applied: {what}")
                    entry.update(result="applied", fault=what)
                fault_log.add(entry)
            node.set_config({**node.config, "fault_commands": fault_log.handled, "fault_log": fault_log.entries()})
        health = node.health
        health.period = dt

        def publish(k: int, cmd, failsafe: bool) -> None:
            t = k * dt
            # the state first: the controller works on it while the rest is computed and sent
            s = sim.state_sample(k, failsafe)
            pubs["simulator/state"].put(s, t)
            for suffix, fields in sim.other_samples(k, t, cmd, failsafe, s):
                p = pubs.get(suffix)
                if p is None:
                    p = pubs[suffix] = node.publisher(REGISTRY[suffix])
                p.put(fields, fields.get("t", t))   # a sensor sample carries its own time (latency)
            pubs["simulator/clock"].put({"k": k, "dt": dt, "mode": mode}, t)

        sim.fill_env(0.0)        # then after each step, for the state it reached (publish, the next step)
        log.info(f"clock {mode} at {rate:g} Hz, " + (f"duration {duration:g} s" if duration is not None
                                                     else "no set duration (until stopped)"))
        # --- wait for the start --------------------------------------------
        if args.wait_operator or mode == "lockstep":
            last_pub = last_q = last_note = 0.0
            t_wait = time.monotonic()
            operator_ready = not args.wait_operator
            stale_said = False
            while not stopper.stop:
                presence.poll()
                now = time.monotonic()
                if not operator_ready and now - last_q > 0.05 and "base" in node.alive():
                    last_q = now
                    bc = node.query_config("base", timeout=0.5) or {}
                    # delivered for this run (a plan for an earlier simulator process is not this one's)
                    operator_ready = bc.get("plan") == "delivered" and bc.get("plan_for") in (None, cfg["run_id"])
                    if bc.get("plan") == "delivered" and not operator_ready and not stale_said:
                        stale_said = True
                        log.warning("the base delivered its plan to an earlier simulator run, not to this one: "
                                    "waiting for a base started for this run")
                ready = operator_ready and (mode != "lockstep" or "controller_proxy" in node.alive())
                if ready:
                    break
                if mode == "realtime" and now - last_pub > 0.2:
                    # the initial state, so that others see it (the sensors start with the run)
                    pubs["simulator/state"].put(sim.state_sample(0, False), 0.0)
                    pubs["simulator/clock"].put({"k": 0, "dt": dt, "mode": mode}, 0.0)
                    last_pub = now
                if now - last_note > 5.0:
                    last_note = now
                    if now - t_wait > 1.0:
                        log.info("waiting for " + ("the operator's plan (the base role: hil run base --scenario ...)"
                                                  if not operator_ready else "controller_proxy"))
                health.publish_if_due(0.0, d.health_interval)
                time.sleep(0.01)
        if stopper.stop:
            return 0
        cmd_sub.drain()          # answers to the pre-start states are not commands for this run
        log.info("started")
        node.set_config({**node.config, "run": "running"})
        t_started = time.monotonic()
        run_info: dict = {}
        try:
            if mode == "lockstep":
                release = _lockstep_wake(node, log, low_lat, d.lockstep_cpu_dma_latency)
                try:
                    rc = _run_lockstep(node, sim, publish, cmd_sub, k_end, d, stopper, presence, log, run_info,
                                       faults_from_bus, refused)
                finally:
                    release()
            else:
                rc = _run_realtime(node, sim, publish, cmd_sub, k_end, d, dt, cmd_timeout, low_lat,
                                   stopper, presence, log, run_info, faults_from_bus, refused)
        except Exception as e:      # a bug in the model or a sensor: say where, end the run
            log.exception(f"the simulation failed: {type(e).__name__}: {e}")
            return EXIT_SIM_ERROR
        if rc != 0:
            return rc
        # --- hold at the end until terminated -------------------------------
        node.flush_batches()                   # the run's last states, to the followers now
        wall = time.monotonic() - t_started
        steps = run_info.get("steps", 0)
        t_reached = steps * dt                 # (not the planned end: a run can be cut short)
        health.publish_if_due(t_reached, 0.0)  # the end-of-run health at once
        health.holding = True                  # from here on its samples are the hold's, not the run's
        health.publish_if_due(t_reached, 0.0)  # and one at once: the run's end, for the roles that follow it
        waitf = f", {100 * run_info['wait'] / wall:.0f}% of it waiting for the controller" if "wait" in run_info else ""
        log.info(f"{'stopped by a signal' if stopper.stop else 'end of run'}: {steps} steps, {steps * dt:.2f} s "
                 f"simulated in {wall:.3f} s wall ({steps * dt / wall if wall > 0 else 0:.1f}x real time{waitf})"
                 + ("" if stopper.stop else "; holding the final state"))
        # the faults acting still end with the run: said, and in the config before it says "ended"
        injector.close(t_reached)
        faults_seen()
        # fault commands from now on are refused with the reason (the run is over), not left unanswered;
        # the closing counts (command_lateness) are in the config already
        node.set_config({**node.config, "ended_at": t_reached, "run": "ended"})
        if stopper.stop:
            hold_closing_config(node, stopper)
        while not stopper.stop:
            presence.poll(run_over=True)
            faults_from_bus(t_reached)
            health.publish_if_due(t_reached, d.health_interval)
            stopper.wait(0.05)
    return 0


def _say_low_latency(node, log, report: dict) -> None:
    """What the low-latency mode got, in the log and the config (hil up's summary reads it)."""
    log.info(f"low-latency mode: {report}")
    try:
        node.set_config({**node.config, "low_latency": report})
    except (TypeError, ValueError):
        pass


def _lockstep_wake(node, log, low_lat: bool, hold: bool):
    """How fast an idle CPU wakes in a lockstep run, where every step waits on another
    process's answer; the release.  The low-latency mode: its report, as the realtime
    mode's (clock.lockstep_low_latency).  Without it, clock.lockstep_cpu_dma_latency (on
    by default) holds /dev/cpu_dma_latency alone, where the machine permits: said in one
    line and in the config's ``cpu_dma_latency``."""
    from services.runtime.clock import hold_cpu_dma_latency, lockstep_low_latency

    if low_lat:
        report, release = lockstep_low_latency()
        _say_low_latency(node, log, report)
        return release
    if hold:
        dma, release = hold_cpu_dma_latency()
        if dma.startswith("ok"):
            log.info(f"lockstep: /dev/cpu_dma_latency: {dma} for the run (clock.lockstep_cpu_dma_latency): "
                     "an idle CPU wakes without halting")
        else:
            log.info(f"lockstep: /dev/cpu_dma_latency: {dma}; the run goes on, slower where idle CPUs "
                     "halt between steps (root, or write access to it, lets it be held)")
    else:
        dma, release = "not held (clock.lockstep_cpu_dma_latency = false)", (lambda: None)
        log.info(f"lockstep: /dev/cpu_dma_latency: {dma}")
    try:
        node.set_config({**node.config, "cpu_dma_latency": dma})
    except (TypeError, ValueError):
        pass
    return release


def _run_lockstep(node, sim, publish, cmd_sub, k_end, d, stopper, presence, log, info,
                  faults_from_bus, refused) -> int:
    from services.runtime.clock import LockstepClock, LockstepTimeout

    health = node.health
    health.pace = "steps"          # once per simulation step: Eq. (10) of the simulated step, a budget share
    retry = 0.25                                   # republish step k if unanswered this long
    ls = LockstepClock(timeout=retry)
    k = 0
    health.begin()
    publish(0, sim.cmd, False)
    health.end()
    while not stopper.stop:
        if k_end is not None and k >= k_end:
            return 0
        waited = 0.0
        tw = time.perf_counter()
        while True:
            try:
                c = ls.wait(cmd_sub, k, role="controller_proxy")
                info["wait"] = info.get("wait", 0.0) + time.perf_counter() - tw
                break
            except LockstepTimeout:
                waited += retry
                presence.poll()
                if stopper.stop:
                    return 0
                if waited >= d.lockstep_timeout:
                    log.error(f"lockstep: the controller_proxy is silent: no "
                              f"{topics.ACTUATOR_CMD.key(node.vehicle)} for step {k} within "
                              f"{d.lockstep_timeout:g} s (role 'controller_proxy'{_behind_proxy(node)})")
                    return EXIT_LOCKSTEP_TIMEOUT
                publish(k, sim.cmd, False)        # the subscriber may have missed it
        health.begin()
        bad = _finite_command(c)
        if bad:
            node.health.add_rejected(1)
            refused(f"step {k}: command from {c.get('source')!r} refused ({bad}); previous command held")
        else:
            sim.set_command(c)
        faults_from_bus(k * sim.dt)
        sim.step(sim.cmd, k * sim.dt)
        k += 1
        bad = sim.divergence(k)
        if bad:
            log.error(bad)
            return EXIT_DIVERGED
        sim.fill_env(k * sim.dt)      # the water at the new state's time and place: its samples, the next step
        info["steps"] = k
        publish(k, sim.cmd, False)
        health.end()
        if k % 64 == 0:
            presence.poll()
            health.publish_if_due(k * sim.dt, d.health_interval)
    return 0


def _run_realtime(node, sim, publish, cmd_sub, k_end, d, dt, cmd_timeout, low_lat,
                  stopper, presence, log, info, faults_from_bus, refused) -> int:
    from services.runtime.clock import RealtimeClock

    health = node.health
    clock = RealtimeClock(period=dt, health=health, low_latency=low_lat)
    if low_lat:
        _say_low_latency(node, log, clock.report)
    last_cmd = time.monotonic()
    failsafe = False
    episodes: collections.deque = collections.deque(maxlen=FAILSAFE_KEEP)   # {engaged, released} times, s
    fs_count = 0
    k = 0
    behind = 0              # deadlines the clock skipped after overruns: sim time lags wall time by behind*dt
    t_behind = -1e9
    # the controller's deadline: its command for step k (the state published after step k) is in time
    # when it is here before step k + 1 is taken; later, step k + 1 ran on the older command
    deadline = CommandDeadline()
    lateness = deadline.as_dict
    # the state at t = 0 with its sensors, as in lockstep: each sensor's samples start on its own
    # grid, k / rate (from the first step, t = dt, a 1 Hz GPS went 0.11, 1.10, 2.10 s: one step
    # off, and the wire's pacing then held back its second sample); the controller's answer
    # to it is the first step's command when it comes in time
    publish(0, sim.cmd, False)
    try:
        for kc in clock.steps():
            if stopper.stop:
                break
            if kc - k > behind:
                behind = kc - k
                now_b = time.monotonic()
                if now_b - t_behind >= 1.0:          # at most once a second: the loop is late already
                    t_behind = now_b
                    log.warning(f"simulation time is now {behind * dt * 1e3:.0f} ms behind wall time (step {k}: "
                                f"overruns missed {behind} deadline{'s' if behind > 1 else ''} in all, skipped, "
                                "not caught up)")
                    node.set_config({**node.config, "behind_s": behind * dt})
            items = cmd_sub.drain()
            now = time.monotonic()
            for c in items:
                bad = _finite_command(c)
                if bad:
                    health.add_rejected(1)
                    refused(f"step {k}: command refused ({bad})")
                    continue
                sim.set_command(c)
                last_cmd = now
                deadline.command(c["k"], k)
            silent = now - last_cmd > cmd_timeout
            if silent != failsafe:
                failsafe = silent
                if failsafe:
                    log.warning(f"failsafe engaged at t={k * dt:.2f} s: no actuator command for "
                                f"{now - last_cmd:.2f} s (fins {d.failsafe_fins}, propeller {d.failsafe_propeller})")
                    episodes.append({"engaged": round(k * dt, 9), "released": None})
                    fs_count += 1
                else:
                    log.info(f"failsafe released at t={k * dt:.2f} s: commands are back")
                    if episodes:
                        episodes[-1]["released"] = round(k * dt, 9)
                # the run's failsafe episodes in the config (the newest few), for hil up's report
                node.set_config({**node.config, "failsafe_count": fs_count, "failsafe_episodes": list(episodes)})
            cmd = sim.failsafe_command(d.failsafe_fins, d.failsafe_propeller) if failsafe else sim.cmd
            faults_from_bus(k * dt)
            sim.step(cmd, k * dt)
            deadline.step(k, failsafe)
            k += 1
            bad = sim.divergence(k)
            if bad:
                log.error(bad)
                return EXIT_DIVERGED
            sim.fill_env(k * dt)      # the water at the new state's time and place: its samples, the next step
            info["steps"] = k
            publish(k, cmd, failsafe)
            if k % 16 == 0:
                presence.poll()
            if health.publish_if_due(k * dt, d.health_interval):
                # the lateness so far with each health sample (an interactive run's report is taken
                # before the stop), and the run's in the end (below)
                node.set_config({**node.config, "command_lateness": lateness()})
            if k_end is not None and k >= k_end:
                break
    finally:
        finish = getattr(clock, "finish", None)
        if finish is not None:
            finish()          # the last step's TET (a break leaves clock.steps() before it does)
        clock.close()
        # the run's, for hil up's report
        node.set_config({**node.config, "command_lateness": lateness(), "behind_s": behind * dt})
    return 0


if __name__ == "__main__":
    sys.exit(main())
