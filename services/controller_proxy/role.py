"""The ``controller_proxy`` role (for now: the reference controller on Zenoh).

Subscribes to the truth state (topics.STATE) and the operator's commands
(topics.COMMAND), runs :class:`~services.controller_proxy.reference.ReferenceController`
and publishes topics.ACTUATOR_CMD with ``k`` of the state it answers and
``source`` (``reference`` in auto/idle, ``manual`` for operator pass-through).

Operator commands carry in ``t`` the simulation time from which they hold:
they are queued and applied at the first state with ``t >= command t``, so a
scenario published ahead of time takes effect at the same step in every run
(lockstep repeats bit for bit).  A command that is malformed (bad mode, not
finite) or outside the vehicle's envelope (services.base.scenario.Envelope) is
refused whole, logged with what was wrong, counted in health and listed with
its reason in the role's config (``operator_refusals``), where the base finds it.

The control law is a pure class; the vehicle's ASCII/UDP wire protocol will
later sit between this role and the controller, which then becomes its own
process.  Only the state's fields go in, only the command's fields come out.
"""
from __future__ import annotations

import argparse
import bisect
import math
import sys

from protocols import topics
from services.base.common import (PresenceLog, Stopper, add_common_args, load_config,
                                  setup_logging, zenoh_options)
from services.base.deploy import rate_error
from services.base.scenario import Envelope, ScenarioError
from services.controller_proxy.operator import OperatorLedger
from services.controller_proxy.reference import Gains, ReferenceController, Setpoints

ROLE = "controller_proxy"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil run controller_proxy", description=__doc__.split("\n\n")[0])
    add_common_args(p)
    p.add_argument("--rate", type=float, default=None, help="nominal step rate, Hz (default: config)")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default=None,
                   help="the simulator's clock mode (default: config)")
    return p


class CommandSchedule:
    """Operator commands ordered by the simulation time they take effect."""

    def __init__(self):
        self._t: list[float] = []
        self._sp: list[Setpoints] = []
        self.active = Setpoints()
        self.late = 0

    def add(self, t: float, sp: Setpoints, now: float | None) -> bool:
        """Queue; return False if it arrived after its time had passed."""
        i = bisect.bisect_right(self._t, t)
        self._t.insert(i, t)
        self._sp.insert(i, sp)
        if now is not None and t < now - 1e-9:
            self.late += 1
            return False
        return True

    def at(self, t: float) -> Setpoints:
        while self._t and self._t[0] <= t + 1e-9:
            self._t.pop(0)
            self.active = self._sp.pop(0)
        return self.active


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = setup_logging(ROLE, args.log_level)
    d = load_config(args, ROLE, log)
    if d is None:
        return 2
    rc_cfg = d.role(ROLE)
    if args.rate is not None:
        if rate_error(args.rate):
            log.error(rate_error(args.rate))
            return 2
        d.rate = args.rate
    if args.clock:
        d.clock = args.clock
    transport = rc_cfg.get("transport", "bus")
    if transport not in ("bus", "wire"):
        log.error(f"{d.path}: controller_proxy.transport = {transport!r}: expected \"bus\" or \"wire\"")
        return 2
    if transport == "wire":   # [controller_proxy] transport = "wire": docs/wire-protocol.md
        from services.controller_proxy.wire_proxy import run_wire
        return run_wire(args, d, log, rc_cfg)
    try:
        gains = Gains.from_mapping(rc_cfg.get("gains", {}), where=f"{d.path}: controller_proxy.gains")
    except ValueError as e:
        log.error(str(e))
        return 2
    cruise = None
    try:
        from services.simulator.model import VehicleModel
        from services.simulator.vehicle import load_vehicle
        model = VehicleModel(load_vehicle(d.vehicle_file))
        cruise = model.cruise_rps
        log.info("speed feed-forward from the vehicle model (cruise_rps)")
    except ImportError:
        log.info(f"no vehicle model: speed feed-forward {gains.rps_per_mps:g} rev/s per m/s")
    except Exception as e:
        log.error(f"cannot build the vehicle model for the feed-forward: {e}")
        return 2
    ctrl = ReferenceController(gains, cruise_rps=cruise)
    try:
        envelope = Envelope.of(d.vehicle_file)   # operator commands outside it are refused whole
    except ScenarioError as e:
        log.error(str(e))
        return 2
    dt_nom = 1.0 / d.rate

    from services.runtime.node import Node
    stopper = Stopper()
    try:
        node = Node(role=ROLE, vehicle=d.vehicle, zenoh=zenoh_options(args, d, ROLE),
                    config={"controller": "reference", "gains": gains.__dict__, "dt": dt_nom,
                            **OperatorLedger().config()}, announce="later")
    except Exception as e:
        log.error(f"cannot open the Zenoh session: {e}")
        return 2
    with node:
        presence = PresenceLog(node, log)
        state_sub = node.subscribe(topics.STATE, maxlen=4096)
        op_sub = node.subscribe(topics.COMMAND, maxlen=256)
        pub = node.publisher(topics.ACTUATOR_CMD, block=True)
        node.announce()      # alive once subscribed
        h = node.health
        h.period = dt_nom
        # lockstep: one answer per simulation step (Eq. (10), a budget share); realtime: it answers
        # the newest state and skips those it is behind on, so its cpu is its busy share of wall time
        h.pace = "steps" if d.clock == "lockstep" else "input"
        sched = CommandSchedule()
        last_k = None
        last_t = None
        saved = None            # controller inner state before the last answered step
        prev_t = None
        ledger = OperatorLedger()   # operator commands taken / refused (each once), for the base
        base_cfg = {"controller": "reference", "gains": gains.__dict__, "dt": dt_nom}
        state_t = None
        n = 0
        while not stopper.stop:
            item = state_sub.get(timeout=0.05)
            for it in op_sub.drain_items():
                c = it.sample
                try:                  # checked first: a refused command changes nothing at all
                    sp, bad = Setpoints.from_command(c), None
                    why = envelope.command_fault(c)
                    if why is not None:
                        raise ValueError(f"outside the vehicle's envelope: {why}")
                except ValueError as e:
                    bad = e
                if ledger.new_session(c, valid=bad is None):
                    log.info(f"operator commands from a new session ({it.key} seq went back to {c['seq']}): "
                             "the last session's commands dropped")
                    sched = CommandSchedule()
                if ledger.known(c):
                    node.set_config({**base_cfg, **ledger.config()})
                    continue          # the operator re-sends its plan until we acknowledge it
                if bad is not None:
                    ledger.refuse(c, str(bad))   # counted and logged once, never applied in part
                    h.add_rejected(1)
                    log.warning(f"operator command refused ({it.key}, t={c.get('t')!r}): {bad}")
                    node.set_config({**base_cfg, **ledger.config()})
                    continue
                ledger.take(c)
                if sp.mode == "auto":
                    ctrl.feedforward_rps(sp.speed)   # the model's cruise_rps takes a while: now, not in a step
                node.set_config({**base_cfg, **ledger.config()})
                if not sched.add(c["t"], sp, state_t):
                    log.warning(f"operator command for t={c['t']:.3f} s arrived late (state at "
                                f"t={state_t:.3f} s): applied now")
            n += 1
            if n % 20 == 0:
                presence.poll()
                h.publish_if_due(state_t or 0.0, d.health_interval)
            if item is None:
                continue
            # answer only the newest state (realtime: no backlog; lockstep: one at a time)
            rest = state_sub.drain()
            if rest:
                item = rest[-1]
            h.begin()
            k, t = item["k"], item["t"]
            if last_k is not None and k == last_k and saved is not None:
                ctrl.restore(saved)           # a re-sent step: answer it again from the same inner state
                t_prev = prev_t
            else:
                if last_k is not None and k < last_k:
                    log.info(f"state step went back from {last_k} to {k}: simulator restarted, controller reset")
                    ctrl.reset()
                    last_t = None
                saved = ctrl.save()
                t_prev = prev_t = last_t
            dt = (t - t_prev) if (t_prev is not None and t > t_prev) else dt_nom
            state_t = t
            sp = sched.at(t)
            cmd = ctrl.update(item, sp, dt)
            out = cmd.as_dict()
            out["k"] = k
            out["source"] = "manual" if sp.mode == "manual" else "reference"
            if not all(math.isfinite(out[f]) for f in ("delta_r", "delta_e", "delta_a", "prop_rps")):
                log.warning(f"step {k}: non-finite command {out} (state had non-finite values?); controller reset")
                ctrl.reset()
                out.update(delta_r=0.0, delta_e=0.0, delta_a=0.0, prop_rps=0.0)
            pub.put(out, t)
            last_k, last_t = k, t
            h.end()
    return 0


if __name__ == "__main__":
    sys.exit(main())
