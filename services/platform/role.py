"""The ``platform`` role (for now: the motion platform model, a stand-in).

Follows the vehicle's truth state (topics.STATE), runs the motion cueing of
:mod:`services.platform.cueing` on every state (simulation time drives the
filters, so lockstep and realtime give the same cues) and publishes
topics.PLATFORM_POSE at ``[platform] rate`` Hz of simulation time.  The real
platform's own encoding goes between this role and the platform later; the
cueing stays.
"""
from __future__ import annotations

import argparse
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


def settings(d, rate_arg: float | None = None) -> tuple[Limits, Washout, float]:
    """The [platform] table of deploy `d` as (limits, washout, rate); ValueError
    naming the file and key (``hil up`` checks it before any role starts)."""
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
    if "link" in cfg:
        from services.platform.link import PlatformBridge
        PlatformBridge.check(cfg["link"], f"{where}.link")
    return lim, wo, float(rate)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = setup_logging(ROLE, args.log_level)
    d = load_config(args, ROLE, log)
    if d is None:
        return 2
    try:
        lim, wo, rate = settings(d, args.rate)
    except ValueError as e:
        log.error(str(e))
        return 2
    cfg = d.role(ROLE)
    where = f"{d.path}: platform"
    if args.tilt:
        wo = Washout(**{**wo.__dict__, "tilt": True})
    cue = MotionCueing(lim, wo)
    every = 1.0 / rate

    from services.runtime.node import Node
    stopper = Stopper()
    try:
        node = Node(role=ROLE, vehicle=d.vehicle, zenoh=zenoh_options(args, d, ROLE),
                    # stand_in: no real platform (without a [platform.link], or with its stand-in)
                    config={"rate": rate, "limits": lim.__dict__, "washout": wo.__dict__, "stand_in": True,
                            "link": None},
                    announce="later")
    except Exception as e:
        log.error(f"cannot open the Zenoh session: {e}")
        return 2
    with node:
        presence = PresenceLog(node, log)
        sub = node.subscribe(topics.STATE, maxlen=8192)
        imu = node.subscribe(topics.IMU, maxlen=64) if wo.tilt else None   # surge cue only for tilt
        pub = node.publisher(topics.PLATFORM_POSE)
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
        next_pub = 0.0
        fx = 0.0
        n = 0
        odd = Throttled(log)
        t_cfg = 0.0
        while not stopper.stop:
            t_begin = time.perf_counter()          # TET: taking (decoding) the states too, not the wait
            items = sub.drain()
            if not items:
                s = sub.get(timeout=0.05)
                items = [s] if s is not None else []
                t_begin = time.perf_counter()
            lat = imu.latest() if imu is not None else None
            if lat is not None:
                fx = lat["ax"]
            n += 1
            if n % 10 == 0:
                presence.poll()
                h.publish_if_due(last_t or 0.0, d.health_interval)
                if link is not None and time.monotonic() - t_cfg >= 1.0:
                    # the link's counters (rejections by kind, readings) where hil topic config shows them
                    t_cfg = time.monotonic()
                    node.set_config({**node.config, "readings": link.readings,
                                     "link_counters": dict(link.link.counters)})
            if not items:
                continue
            for s in items:
                t = s["t"]
                if last_t is not None and t < last_t - 1e-9:
                    log.info(f"simulation time went back ({last_t:.3f} -> {t:.3f} s): cueing reset")
                    cue.reset()
                    last_t, next_pub = None, 0.0
                if last_t is not None and t <= last_t:
                    continue                      # a re-sent state
                dt = 0.0 if last_t is None else t - last_t
                pose = cue.step(dt, s["phi"], s["theta"], s["psi"], s["z"], fx)
                if not all(math.isfinite(v) for v in pose.values() if isinstance(v, float)):
                    # a state no vehicle reaches (a forged or broken sample): never a set-point
                    h.add_rejected(1)
                    odd(f"state at t={t:.3f} s (phi={s['phi']:.6g}, theta={s['theta']:.6g}, psi={s['psi']:.6g}, "
                        f"z={s['z']:.6g}) gives a non-finite platform pose: skipped, cueing reset")
                    cue.reset()
                    last_t, next_pub = None, 0.0
                    continue
                last_t = t
                if t + 1e-9 >= next_pub:
                    pub.put(pose, t)
                    if link is not None:
                        link.exchange(pose, t)
                    next_pub = t + every
            h.record(time.perf_counter() - t_begin)
    return 0


if __name__ == "__main__":
    sys.exit(main())
