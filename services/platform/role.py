"""The ``platform`` role (for now: the motion platform model, a stand-in).

Follows the vehicle's truth state (topics.STATE), runs the motion cueing of
:mod:`services.platform.cueing` on every state (simulation time drives the
filters, so lockstep and realtime give the same cues) and publishes
topics.PLATFORM_POSE at ``[platform] rate`` Hz of simulation time.  The real
platform's own encoding goes between this role and the platform later; the
cueing stays.

A pose is published on a state, so the platform's rate is at most the
simulator's step rate (``[clock] rate``, or ``--clock-rate`` when the simulator
runs at another, as ``hil up --rate`` gives it): a rate above it is refused,
naming that bound; one below it is kept on average (PoseSchedule), each pose on
the first state at or after its time.
"""
from __future__ import annotations

import argparse
import collections
import math
import sys
import time

from protocols import topics
from services.base.common import (PresenceLog, Stopper, Throttled, add_common_args, load_config,
                                  setup_logging, zenoh_options)
from services.platform.cueing import Limits, MotionCueing, Washout

ROLE = "platform"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil run platform", description=__doc__.split("\n\n")[0])
    add_common_args(p)
    p.add_argument("--rate", type=float, default=None, help="pose rate, Hz of simulation time")
    p.add_argument("--tilt", action="store_true", help="tilt coordination on")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default=None,
                   help="the run's clock (default: the config's); in lockstep no pose is dropped")
    p.add_argument("--clock-rate", type=float, default=None,
                   help="the simulator's step rate, Hz, the bound of the pose rate (default: the config's "
                        "[clock] rate; hil up --rate passes its own)")
    return p


def washout_from(cfg: dict, where: str) -> Washout:
    w = cfg.get("washout", {})
    if not isinstance(w, dict):
        raise ValueError(f"{where}.washout = {w!r}: expected a table")
    kw = {}
    for k, v in w.items():
        if k not in Washout.__dataclass_fields__:
            raise ValueError(f"{where}.washout.{k}: unknown key; expected one of {sorted(Washout.__dataclass_fields__)}")
        if k == "tilt":
            if not isinstance(v, bool):
                raise ValueError(f"{where}.washout.tilt = {v!r}: expected true or false")
            kw[k] = v
            continue
        if k == "tilt_max_deg":
            k, v = "tilt_max", math.radians(v)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v > 0 and math.isfinite(v)):
            raise ValueError(f"{where}.washout.{k} = {v!r}: expected a positive number")
        kw[k] = float(v)
    return Washout(**kw)


def settings(d, rate_arg: float | None = None, clock_rate: float | None = None,
             notes: list[str] | None = None) -> tuple[Limits, Washout, float]:
    """The [platform] table of deploy `d` as (limits, washout, rate); ValueError
    naming the file and key (``hil up`` checks it before any role starts).  The rate
    (`rate_arg`, --rate, else ``[platform] rate``) is at most the simulator's step rate, one
    pose per state: a ``[platform] rate`` above the file's ``[clock] rate``, or a --rate above
    the step rate, is refused naming it; a ``[platform] rate`` above a run's own step rate
    (`clock_rate`: hil up --rate, below the file's) is that step rate, with a line in `notes`."""
    cfg = d.role(ROLE)
    where = f"{d.path}: platform"
    limits = cfg.get("limits", {})
    if not isinstance(limits, dict):
        raise ValueError(f"{where}.limits = {limits!r}: expected a table")
    lim = Limits.from_mapping(limits, where=f"{where}.limits")
    try:
        wo = washout_from(cfg, where)
    except TypeError:
        raise ValueError(f"{where}.washout: expected numbers (tilt: true or false)") from None
    rate = rate_arg if rate_arg else cfg.get("rate", 50.0)
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not (rate > 0 and math.isfinite(rate)):
        raise ValueError(f"{where}.rate = {rate!r}: expected a positive number of Hz")
    # the step rate of the deploy file ([clock] rate) and of the run (hil up --rate: clock_rate)
    file_clock = d.file_rate
    clock = float(file_clock if clock_rate is None else clock_rate)
    why = "the platform cues on each simulated state, so it can send at most one pose per step"
    if rate > clock * (1.0 + 1e-9):
        if rate_arg or rate > file_clock * (1.0 + 1e-9):
            what = f"--rate {rate:g}" if rate_arg else f"{where}.rate = {rate:g} Hz"
            src = f"{d.path}: clock.rate" if clock_rate is None else "the run's --rate"
            raise ValueError(f"{what}: above the simulator's step rate ({src} = {clock:g} Hz); {why}: "
                             f"give a rate <= {clock:g} Hz")
        # the file's rate, fine for its own clock, above a run's --rate: one pose per step, said
        if notes is not None:
            notes.append(f"{where}.rate = {rate:g} Hz is above this run's step rate ({clock:g} Hz, --rate): "
                         f"the platform sends a pose on every state, {clock:g} a second")
        rate = clock
    if "link" in cfg:
        from services.platform.link import PlatformBridge
        PlatformBridge.check(cfg["link"], f"{where}.link")
    return lim, wo, float(rate)


class PoseSchedule:
    """When a pose is due, at `rate` Hz of simulation time, on states that come every step:
    each pose on the first state at or after its time, the times kept on a fixed grid so
    that the average rate is `rate` also when it does not divide the step rate (30 Hz on
    100 Hz steps: 30 a second, not 25); after a gap (or a reset) it starts again from the
    state that came."""

    def __init__(self, rate: float):
        self.every = 1.0 / rate
        self.next: float | None = None

    def reset(self) -> None:
        self.next = None

    def due(self, t: float) -> bool:
        if self.next is not None and t + 1e-9 < self.next:
            return False
        self.next = (t if self.next is None or t >= self.next + self.every else self.next) + self.every
        return True


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = setup_logging(ROLE, args.log_level)
    d = load_config(args, ROLE, log)
    if d is None:
        return 2
    if args.clock:
        d.clock = args.clock
    try:
        if args.clock_rate is not None and not (args.clock_rate > 0 and math.isfinite(args.clock_rate)):
            raise ValueError(f"--clock-rate {args.clock_rate!r}: expected a positive number of Hz")
        notes: list[str] = []
        lim, wo, rate = settings(d, args.rate, args.clock_rate, notes)
    except ValueError as e:
        log.error(str(e))
        return 2
    for note in notes:
        log.warning(note)
    cfg = d.role(ROLE)
    where = f"{d.path}: platform"
    if args.tilt:
        wo = Washout(**{**wo.__dict__, "tilt": True})
    cue = MotionCueing(lim, wo)
    schedule = PoseSchedule(rate)

    from services.runtime.clock import FOLLOWER_TAKE_INTERVAL, TakePacer
    from services.runtime.node import Node
    stopper = Stopper()
    try:
        node = Node(role=ROLE, vehicle=d.vehicle, zenoh=zenoh_options(args, d, ROLE),
                    # stand_in: no real platform (without a [platform.link], or with its stand-in)
                    config={"rate": rate, "clock": d.clock, "limits": lim.__dict__, "washout": wo.__dict__,
                            "stand_in": True, "link": None},
                    announce="later")
    except Exception as e:
        log.error(f"cannot open the Zenoh session: {e}")
        return 2
    with node:
        presence = PresenceLog(node, log)
        # lockstep (the model, no real platform): the simulator's state in its batches, the poses in ours
        paced = d.clock == "lockstep" and "link" not in cfg
        sub = node.subscribe(topics.STATE, maxlen=8192, batched=paced)
        imu = node.subscribe(topics.IMU, maxlen=8192) if wo.tilt else None   # surge cue only for tilt
        imus: collections.deque = collections.deque()     # IMU samples not yet applied, oldest first
        # lockstep: a pose per state, none dropped (the run goes as fast as the loop, ~28x real time,
        # and a dropping publisher lost bursts of poses to every subscriber); realtime: the newest
        # wins, a slow subscriber never holds the platform's set-points back
        # in batches too, while a follower takes them so (a dashboard in lockstep), a real platform's link or not
        pub = node.publisher(topics.PLATFORM_POSE, block=d.clock == "lockstep", batch=FOLLOWER_TAKE_INTERVAL,
                             batch_always=d.clock == "lockstep")
        link = None
        if "link" in cfg:   # [platform.link]: set-points to the platform computer, its sensors back (services/platform/link.py)
            from services.platform.link import PlatformBridge
            try:
                link = PlatformBridge(node, cfg["link"], f"{where}.link", log)
            except OSError as e:     # before it announces: a second platform never looks alive
                log.error(f"{where}.link: cannot open the platform link: {e.strerror or e}")
                return 2
            except ValueError as e:
                log.error(str(e))
                return 2
            node.set_config({**node.config, "stand_in": link.stand_in is not None,
                             "link": {"local": list(link.link.address),
                                      "remote": list(link.link.udp.remote) if link.link.udp.remote else None}})
        node.announce()      # alive once subscribed (and linked)
        h = node.health
        h.period = 0.0     # event-driven (once per state received): cpu is the loop's busy share of wall time
        last_t = None
        fx = 0.0
        n = 0
        odd = Throttled(log)
        t_cfg = 0.0
        # lockstep: the states of many steps per wake-up, a real platform's link excepted (its set-points
        # go out as the states come)
        pacer = TakePacer.for_clock("lockstep" if paced else "realtime")
        while not stopper.stop:
            pacer.wait(stopper.event)
            t_begin = time.perf_counter()          # TET: taking (decoding) the states too, not the wait
            items = sub.drain()
            if not items:
                s = sub.get(timeout=0.05)
                items = [s] if s is not None else []
                t_begin = time.perf_counter()
            if imu is not None:
                imus.extend(imu.drain())
            n += 1
            if n % 10 == 0:
                presence.poll(last_t)
                h.publish_if_due(last_t or 0.0, d.health_interval)
                if link is not None and time.monotonic() - t_cfg >= 1.0:
                    # the link's counters (rejections by kind, readings) where hil topic config shows them
                    t_cfg = time.monotonic()
                    node.set_config({**node.config, "readings": link.readings,
                                     "link_counters": dict(link.link.counters)})
            if not items:
                pub.flush(due_only=True)   # idle: the last take's poses out (batch s after it at most)
                continue
            for s in items:
                t = s["t"]
                if last_t is not None and t < last_t - 1e-9:
                    log.info(f"simulation time went back ({last_t:.3f} -> {t:.3f} s): cueing reset")
                    cue.reset()
                    last_t = None
                    schedule.reset()
                    imus.clear()                  # (the old run's, and what of the new came with them)
                if last_t is not None and t <= last_t:
                    continue                      # a re-sent state
                dt = 0.0 if last_t is None else t - last_t
                # the surge specific force of the latest IMU sample up to this state's time (a batch of
                # states in lockstep: each its own, not the batch's last; a sample still on its way when
                # the batch is taken is the next state's); realtime: the newest that came
                while imus and imus[0]["t"] <= t + 1e-9:
                    fx = imus.popleft()["ax"]
                if len(imus) > 4096:       # far ahead of the states (a time jump): keep the newest only
                    fx = imus[-1]["ax"]
                    imus.clear()
                pose = cue.step(dt, s["phi"], s["theta"], s["psi"], s["z"], fx)
                if not all(math.isfinite(v) for v in pose.values() if isinstance(v, float)):
                    # a state no vehicle reaches (a forged or broken sample): never a set-point
                    h.add_rejected(1)
                    odd(f"state at t={t:.3f} s (phi={s['phi']:.6g}, theta={s['theta']:.6g}, psi={s['psi']:.6g}, "
                        f"z={s['z']:.6g}) gives a non-finite platform pose: skipped, cueing reset")
                    cue.reset()
                    last_t = None
                    schedule.reset()
                    continue
                last_t = t
                if schedule.due(t):
                    pub.put(pose, t)
                    if link is not None:
                        link.exchange(pose, t)
            pub.flush(due_only=True)       # a take's poses out with it, not with the next take's first
            h.record(time.perf_counter() - t_begin)
    return 0


if __name__ == "__main__":
    sys.exit(main())
