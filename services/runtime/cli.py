"""``hil topic echo|hz|list`` and ``hil bench bus``."""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np


def _number(kind, text: str):
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a{'n integer' if kind is int else ' number'}")
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number")
    return v


def positive_float(text: str) -> float:
    """argparse type: a number of seconds > 0."""
    v = _number(float, text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"{text}: must be > 0")
    return v


def nonneg_float(text: str) -> float:
    """argparse type: a number >= 0."""
    v = _number(float, text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text}: must be >= 0")
    return v


def nonneg_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    v = _number(int, text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text}: must be >= 0")
    return v


def add_commands(sub, bench) -> None:
    from .session import add_zenoh_args

    tp = sub.add_parser("topic", help="look at the bus: list, echo, hz, config")
    tsub = tp.add_subparsers(dest="topic_cmd", metavar="ACTION")
    tp.set_defaults(func=lambda a: (tp.print_help(), 2)[1])

    e = tsub.add_parser("echo", help="print the samples of a key, decoded with the topic registry")
    e.add_argument("key", help="full key expression (hil/pirajuba/**) or a suffix (simulator/state)")
    e.add_argument("--count", "-n", type=nonneg_int, default=0, help="stop after N samples (0: never)")
    e.add_argument("--timeout", type=nonneg_float, default=0.0,
                   help="give up after S seconds (0: never); exit status 1 if nothing arrived")
    e.add_argument("--json", action="store_true", help="one JSON object per line")
    e.add_argument("--raw", action="store_true", help="print the msgpack content without validating it")
    e.add_argument("--vehicle", default=None, help=_VEHICLE_HELP)
    add_zenoh_args(e)
    e.set_defaults(func=cmd_echo)

    h = tsub.add_parser("hz", help="rate, interval jitter and seq gaps of a key")
    h.add_argument("key")
    h.add_argument("--window", type=positive_float, default=1.0, help="report every S seconds (> 0)")
    h.add_argument("--count", "-n", type=nonneg_int, default=0,
                   help="stop after N reports (0: never); exit status 1 if nothing arrived")
    h.add_argument("--vehicle", default=None, help=_VEHICLE_HELP)
    add_zenoh_args(h)
    h.set_defaults(func=cmd_hz)

    ls = tsub.add_parser("list", help="keys seen on the bus and the roles alive")
    ls.add_argument("--seconds", type=positive_float, default=2.0, help="listen this long (> 0)")
    ls.add_argument("--vehicle", default=None, help=_VEHICLE_HELP)
    ls.add_argument("--json", action="store_true")
    add_zenoh_args(ls)
    ls.set_defaults(func=cmd_list)

    cf = tsub.add_parser("config", help="print a role's configuration (its config queryable)")
    cf.add_argument("role")
    cf.add_argument("--timeout", type=positive_float, default=2.0)
    cf.add_argument("--vehicle", default=None, help=_VEHICLE_HELP)
    add_zenoh_args(cf)
    cf.set_defaults(func=cmd_config)

    b = bench.add_parser("bus", help="one-way latency: runtime vs raw zenoh (benchmarks/bench_bus.py)")
    from benchmarks import bench_bus

    bench_bus.add_args(b)
    b.set_defaults(func=bench_bus.run_cli)

    c = bench.add_parser("clock", help="realtime clock wake-up lateness at 100 Hz and 1 kHz, with and without low-latency mode")
    c.add_argument("--json", action="store_true")
    c.add_argument("--seconds", type=float, default=3.0, help="per configuration")
    c.set_defaults(func=cmd_bench_clock)


_VEHICLE_HELP = "the bus's key prefix hil/VEHICLE/... (default: the joined hil up run's, else pirajuba)"


def full_key(key: str, vehicle: str) -> str:
    return key if key.startswith("hil/") else f"hil/{vehicle}/{key.lstrip('/')}"


def vehicle_problem(vehicle: str) -> str | None:
    """Why ``vehicle`` cannot be the VEHICLE of keys hil/VEHICLE/..., or None: the rule of
    every vehicle name (protocols.topics.vehicle_name_problem), then Zenoh's own."""
    from protocols.topics import vehicle_name_problem

    from .node import key_expr_problem

    return vehicle_name_problem(vehicle) or key_expr_problem(vehicle)


def vehicle_error(given: str | None, vehicle: str) -> str | None:
    """The one-line refusal of the vehicle a tool is to use (``given``: its --vehicle, else
    the one of the hil up run it joined), or None when it is fine."""
    why = vehicle_problem(vehicle)
    if why is None:
        return None
    where = "--vehicle" if given is not None else "the vehicle of the hil up run joined,"
    return f"{where} {vehicle!r} is not a vehicle name ({why})"


def key_error(what: str, given: str, key: str) -> str | None:
    """The one-line refusal of a key expression made from the user's ``given`` (the
    option or argument ``what``), or None when Zenoh takes it."""
    from .node import key_expr_problem

    why = key_expr_problem(key)
    if why is None:
        return None
    full = f" ({key})" if key != given else ""
    return f"{what} {given!r}{full} is not a valid key expression: {why}"


def _tool_node(args, name: str, check=None):
    """The tool's Node (not announced), or None after a one-line message on stderr.
    ``check(args)``: a message refusing the arguments once the vehicle is known (nothing
    opened then), or None."""
    from .node import Node
    from .runs import tool_vehicle
    from .session import ZenohConfigError, options_from_args

    role = f"{name}-{os.getpid()}"
    given = args.vehicle
    if given is not None and (why := vehicle_error(given, given)):     # before any session
        print(f"hil topic {name}: {why}", file=sys.stderr)
        return None
    try:
        opts = options_from_args(args, role, attach=True, tool=f"topic {name}")   # beside a hil up run: join it
        args.vehicle = tool_vehicle(args.vehicle)                                 # (and its vehicle)
        why = vehicle_error(given, args.vehicle) or (check(args) if check is not None else None)
        if why:
            print(f"hil topic {name}: {why}", file=sys.stderr)
            return None
        return Node(role, vehicle=args.vehicle, zenoh=opts, announce=False)
    except (ZenohConfigError, ValueError) as e:
        print(f"hil topic: {e}", file=sys.stderr)
        return None


def _key_check(args):
    return key_error("KEY", args.key, full_key(args.key, args.vehicle))


def _subscribe_raw(node, name: str, key: str, **kw):
    """node.subscribe_raw(key), or None after a one-line message (a key Zenoh refuses)."""
    import zenoh

    try:
        return node.subscribe_raw(key, **kw)
    except (ValueError, zenoh.ZError) as e:
        print(f"hil topic {name}: {' '.join(str(e).split())}", file=sys.stderr)
        return None


def format_sample(key: str, sample: dict, topic=None) -> str:
    """One readable line; angles (unit rad or rad/s) also in degrees."""
    parts = [key]
    units = {f.name: f.unit for f in topic.fields} if topic is not None else {}
    for k, v in sample.items():
        if isinstance(v, float):
            s = f"{k}={v:.6g}"
            u = units.get(k, "")
            if u in ("rad", "rad/s") and math.isfinite(v):
                s += f"({math.degrees(v):.2f}°{'/s' if u == 'rad/s' else ''})"
        else:
            s = f"{k}={v!r}" if isinstance(v, str) else f"{k}={v}"
        parts.append(s)
    return " ".join(parts)


def cmd_echo(args) -> int:
    import msgpack

    from protocols import topics
    from protocols.schema import SampleError

    from . import codec

    node = _tool_node(args, "echo", check=_key_check)
    if node is None:
        return 2
    key = full_key(args.key, args.vehicle)
    raw = _subscribe_raw(node, "echo", key)
    # until the first sample of `key`: the keys that do go by, for the "nothing arrived" note
    seen: set[str] = set()
    wide = None if raw is None else _subscribe_raw(node, "echo", f"hil/{args.vehicle}/**",
                                                   callback=lambda it: seen.add(it.key), maxlen=1)
    if raw is None or wide is None:
        node.close()
        return 2
    n = 0
    timed_out = False
    t_end = time.monotonic() + args.timeout if args.timeout > 0 else None
    try:
        while args.count <= 0 or n < args.count:
            rem = None if t_end is None else t_end - time.monotonic()
            if rem is not None and rem <= 0:
                timed_out = True
                break
            item = raw.get(timeout=0.2 if rem is None else min(rem, 0.2))
            if item is None:
                continue
            if wide is not None:
                wide.close()
                wide = None
            topic = topics.REGISTRY.for_key(item.key)
            try:
                if args.raw or topic is None:
                    sample = msgpack.unpackb(item.payload, raw=False)
                    if not isinstance(sample, dict):
                        sample = {"value": sample}
                else:
                    sample = codec.decode(topic, item.payload)
            except (SampleError, ValueError, msgpack.UnpackException) as e:
                print(f"{item.key}: REJECTED {e}", flush=True)
                n += 1
                continue
            if args.json:
                print(json.dumps({"key": item.key, **sample}, default=str), flush=True)
            else:
                print(format_sample(item.key, sample, topic), flush=True)
            n += 1
        if timed_out and n == 0:
            print(nothing_arrived(key, args.timeout, sorted(node.alive()), sorted(seen)),
                  file=sys.stderr, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
    return 0 if n > 0 or (args.count <= 0 and not timed_out) else 1


def nothing_arrived(key: str, seconds: float, alive: list[str], seen: list[str], show: int = 8) -> str:
    """The note `hil topic echo --timeout` gives when no sample of `key` came."""
    msg = f"hil topic echo: nothing arrived on {key} within {seconds:g} s"
    msg += f"; roles alive: {', '.join(alive)}" if alive else "; no role is alive on the bus"
    if seen:
        more = f" (+{len(seen) - show} more)" if len(seen) > show else ""
        msg += f"; keys seen meanwhile: {', '.join(seen[:show])}{more}"
    elif alive:
        msg += "; no sample on any key"
    return msg


class RateMeter:
    """Per key: arrival times and seq, summarised per window (used by `hil topic hz`)."""

    def __init__(self):
        self.t: dict[str, list[float]] = {}
        self.last_seq: dict[str, int] = {}
        self.gaps: dict[str, int] = {}
        self.resets: dict[str, int] = {}
        self.prev: dict[str, float] = {}
        self.rejected = 0                        # undecodable samples, all keys, since the start
        self.bad: dict[str, int] = {}            # undecodable samples this window, by key

    def add_undecodable(self, key: str) -> None:
        """A sample that is not msgpack: counted (and said), not in the rate nor the intervals."""
        self.rejected += 1
        self.bad[key] = self.bad.get(key, 0) + 1

    def add(self, key: str, t_rx: float, seq: int | None) -> None:
        self.t.setdefault(key, []).append(t_rx)
        if seq is not None:
            last = self.last_seq.get(key)
            if last is not None and seq > last + 1:
                self.gaps[key] = self.gaps.get(key, 0) + seq - last - 1
            elif last is not None and seq <= last:     # the publisher started again
                self.resets[key] = self.resets.get(key, 0) + 1
            self.last_seq[key] = seq

    def report(self, window: float) -> dict:
        out = {}
        for key in self.bad:
            self.t.setdefault(key, [])
        for key, ts in self.t.items():
            seq = ([self.prev[key]] if key in self.prev else []) + ts
            d = np.diff(seq) if len(seq) > 1 else np.array([])
            out[key] = {
                "n": len(ts),
                "rate_hz": len(ts) / window if window > 0 else 0.0,
                "mean_dt": float(d.mean()) if d.size else float("nan"),
                "jitter_std": float(d.std()) if d.size else float("nan"),
                "max_dt": float(d.max()) if d.size else float("nan"),
                "gaps": self.gaps.get(key, 0),
                "resets": self.resets.get(key, 0),
                "undecodable": self.bad.get(key, 0),
            }
        for k, ts in self.t.items():
            if ts:
                self.prev[k] = ts[-1]  # the next window's first interval starts here
        self.t = {k: [] for k in self.t}
        self.bad = {}
        return out


def cmd_hz(args) -> int:
    import msgpack

    node = _tool_node(args, "hz", check=_key_check)
    if node is None:
        return 2
    key = full_key(args.key, args.vehicle)
    meter = RateMeter()

    def on_raw(item):
        t = time.perf_counter()
        try:
            obj = msgpack.unpackb(item.payload, raw=False)
        except Exception:
            meter.add_undecodable(item.key)     # said, not in the rate
            return
        s = obj.get("seq") if isinstance(obj, dict) else None
        meter.add(item.key, t, s if isinstance(s, int) and not isinstance(s, bool) else None)

    if _subscribe_raw(node, "hz", key, callback=on_raw) is None:
        node.close()
        return 2
    reports = 0
    seen = False
    try:
        while args.count <= 0 or reports < args.count:
            time.sleep(args.window)
            rep = meter.report(args.window)
            reports += 1
            seen = seen or any(r["n"] for r in rep.values())
            if not rep:
                print(f"{key}: no samples in {args.window:g} s", flush=True)
            for k, r in sorted(rep.items()):
                bad = (f"  undecodable {r['undecodable']} (not msgpack: not in the rate)"
                       if r.get("undecodable") else "")
                if r["n"] == 0:
                    print(f"{k}: no {'decodable ' if bad else ''}samples in {args.window:g} s"
                          f"{bad if bad else ' (last seen before)'}", flush=True)
                    continue
                rs = f"  resets {r['resets']} (publisher restarted)" if r["resets"] else ""
                print(f"{k}: {r['rate_hz']:8.2f} Hz  mean dt {r['mean_dt'] * 1e3:7.3f} ms  "
                      f"jitter(std) {r['jitter_std'] * 1e3:7.3f} ms  max dt {r['max_dt'] * 1e3:7.3f} ms  "
                      f"gaps {r['gaps']}{rs}{bad}", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
    return 0 if seen else 1        # as hil topic echo: nothing arrived is exit status 1


def cmd_list(args) -> int:
    node = _tool_node(args, "list")
    if node is None:
        return 2
    counts: dict[str, int] = {}

    def on_raw(item):
        counts[item.key] = counts.get(item.key, 0) + 1

    if _subscribe_raw(node, "list", f"hil/{args.vehicle}/**", callback=on_raw) is None:
        node.close()
        return 2
    try:
        time.sleep(args.seconds)
    except KeyboardInterrupt:
        pass
    alive = sorted(node.alive())
    node.close()
    if args.json:
        print(json.dumps({"alive": alive, "keys": {k: {"n": n, "rate_hz": n / args.seconds}
                                                   for k, n in sorted(counts.items())}}))
        return 0
    print(f"alive: {', '.join(alive) if alive else '(none)'}")
    for k, n in sorted(counts.items()):
        print(f"  {k:50s} {n / args.seconds:8.1f} Hz")
    if not counts:
        print(f"  no samples in {args.seconds:g} s")
    if not counts and not alive:      # nothing reached: say where it looked
        o = node.zenoh_options
        eps = "; ".join(x for x in (f"connecting to {', '.join(o.connect)}" if o.connect else "",
                                    f"listening on {', '.join(o.listen)}" if o.listen else "") if x)
        print(f"hil topic list: no role and no sample, {eps or 'with no endpoints'} (a hil up run on this machine is joined by itself; "
              "--connect EP or HIL_ZENOH for another bus)", file=sys.stderr)
    return 0


def cmd_config(args) -> int:
    from protocols.topics import ROLES, config_key

    def role_check(a):
        if not a.role or "/" in a.role or "*" in a.role:
            return (f"ROLE {a.role!r} is not a role name: one key chunk, without '/' or a wildcard "
                    f"(the roles: {', '.join(ROLES)})")
        return key_error("ROLE", a.role, config_key(a.vehicle, a.role))

    node = _tool_node(args, "config", check=role_check)
    if node is None:
        return 2
    try:
        node.wait_for([args.role], args.timeout)
        cfg = node.query_config(args.role, timeout=args.timeout)
    finally:
        node.close()
    if cfg is None:
        hint = "" if args.role in ROLES else f" ({args.role!r} is none of the roles {', '.join(ROLES)})"
        print(f"hil topic config: no reply from role {args.role!r} within {args.timeout:g} s{hint}", file=sys.stderr)
        return 1
    print(json.dumps(cfg, indent=2))
    return 0


def cmd_bench_clock(args) -> int:
    """Wake-up lateness of RealtimeClock (an empty step), the floor under any role's timing."""
    from .clock import measure_tet

    rows = []
    for rate in (100.0, 1000.0):
        for ll in (False, True):
            r = measure_tet(lambda k: None, 1.0 / rate, args.seconds, low_latency_mode=ll)
            r["rate_hz"] = rate
            rows.append(r)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"bench clock: RealtimeClock, empty step, {args.seconds:g} s per row; late = wake-up after the deadline")
    for r in rows:
        ll = r["low_latency"]
        got = ", ".join(f"{k} {v}" for k, v in ll.items() if k != "low_latency") if ll.get("low_latency") else "off"
        print(f"  {r['rate_hz']:6.0f} Hz  late p50 {r['late_p50'] * 1e6:7.1f} us  p99 {r['late_p99'] * 1e6:7.1f} us  "
              f"max {r['late_max'] * 1e6:8.1f} us  overruns {r['overruns']}/{r['steps']}  low-latency: {got}")
    return 0
