"""One-way latency through the runtime against raw Zenoh, in the same run.

    hil bench bus [--json] [--n N] [--rate HZ] [--cpus any|same|split]
    python -m benchmarks.bench_bus [--json]

This process sends; a child process (another Zenoh session, linked over TCP
on 127.0.0.1) receives.  Send and receive times are both time.perf_counter()
(CLOCK_MONOTONIC, shared by the processes of one machine), so one-way latency
is measured directly.  Paths, interleaved in blocks so that machine load hits
them alike:

- raw:      session publisher .put(bytes) -> plain Python callback (Zenoh runs it on
            its own thread); time read once the callback has the payload's bytes
- raw_loop: the same bytes -> Zenoh RingChannel -> a loop thread blocked in recv();
            time read once the loop has the bytes.  The baseline: raw Zenoh
            delivered the way the runtime delivers (to the role's loop thread; the
            runtime keeps work off Zenoh's threads)
- msgpack:  the sample dict msgpack-packed -> callback, unpacked, no validation
            (what any msgpack bus costs)
- codec:    our codec alone (the topic's Struct: convert + pack in C; unpack +
            check in C, into a dict), RingChannel -> loop thread: the cost of the
            sample format plus its validation, without the runtime around it
- runtime:  Node publisher .put(fields, t) -> Node subscriber -> the role's loop,
            sub.get_item(); time read when the loop has the dict
  (runtime_cb: the same samples, Received.t_rx: time just after decode + validate)

codec - raw_loop is what the sample format and its validation cost; runtime -
codec is what the runtime adds around them (sequence numbers and counters,
waiting with a timeout, delivery to the loop).

Two samples: an actuator command (small, the lockstep-critical one) and a
full STATE sample (the largest topic); raw sends bytes of the same length.
Figures in microseconds.

On a VM, one-way latency is often bimodal (a receiving vCPU that idled may
take ~0.2 ms to wake): a pooled p50 then compares whichever mode each path's
median lands in.  The bench finds the two modes (Otsu's threshold on log
latency, pooled over the paths of a sample) and gives each path's p50 and
share within each mode; ``--cpus same`` runs both processes on one CPU, where
no vCPU idles and the latency is unimodal.
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np

BASE_KEY = "hil/pirajuba/bench"
RAW_KEY = f"{BASE_KEY}/raw"
RAWLOOP_KEY = f"{BASE_KEY}/raw_loop"
MP_KEY = f"{BASE_KEY}/msgpack"
CODEC_KEY = f"{BASE_KEY}/codec"
CTL_KEY = f"{BASE_KEY}/ctl"
PATHS = ("command", "state")   # ACTUATOR_CMD (small) and STATE (the largest topic)
KINDS = ("raw", "raw_loop", "msgpack", "codec", "runtime")   # what the sender sends, in this order
RESULTS = KINDS + ("runtime_cb",)
CPUS = ("any", "same", "split")


def _topic(name: str):
    from protocols import topics
    return topics.STATE if name == "state" else topics.ACTUATOR_CMD


def _fields(topic) -> dict:
    from services.runtime.probe import blank

    f = blank(topic)
    for i, name in enumerate(sorted(f)):
        if isinstance(f[name], float):
            f[name] = 0.1 * (i + 1)   # realistic non-zero floats (9-byte msgpack floats)
    if "source" in f:
        f["source"] = "reference"
    return f


def cpu_plan(cpus: str) -> tuple[set[int] | None, set[int] | None]:
    """(sender CPUs, receiver CPUs) for --cpus; None: leave as it is."""
    if cpus not in CPUS:
        raise ValueError(f"bench bus: --cpus {cpus!r}: expected one of {', '.join(CPUS)}")
    if cpus == "any":
        return None, None
    have = sorted(os.sched_getaffinity(0))
    if cpus == "same":
        return {have[-1]}, {have[-1]}
    if len(have) < 2:
        raise ValueError(f"bench bus: --cpus split needs two CPUs; this process may run on {have} only")
    return {have[0]}, {have[-1]}


def pin_process(cpus: set[int]) -> None:
    """Every thread of this process on ``cpus`` (sched_setaffinity pins one thread;
    Zenoh's runtime threads outlive a session and would keep an older mask)."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), cpus)
        except OSError:
            pass             # a thread that ended meanwhile


def check_args(n: int, cpus: str) -> str | None:
    """What is wrong with these options, or None."""
    if n < 1:
        return f"bench bus: --n {n}: expected at least one sample per path"
    try:
        cpu_plan(cpus)
    except ValueError as e:
        return str(e)
    return None


# --------------------------------------------------------------------------- child
def _child(opts_json: str, cpu: str | None) -> int:
    import zenoh

    from services.runtime import codec
    from services.runtime.node import Node
    from services.runtime.session import ZenohOptions

    if cpu:
        pin_process({int(c) for c in cpu.split(",")})
    node = Node("bench_rx", zenoh=ZenohOptions.from_json(opts_json))
    lat: dict[str, list[float]] = {f"{k}_{n}": [] for n in PATHS for k in RESULTS}
    done = threading.Event()
    pc = time.perf_counter

    def raw_cb(name):
        out = lat[f"raw_{name}"]

        def on_raw(zs):
            b = zs.payload.to_bytes()
            out.append(pc() - struct.unpack_from("<d", b)[0])
        return on_raw

    def mp_cb(name):
        out = lat[f"msgpack_{name}"]

        def on_mp(zs):
            d = msgpack.unpackb(zs.payload.to_bytes(), raw=False)
            out.append(pc() - d["t"])
        return on_mp

    for name in PATHS:
        node.session.declare_subscriber(f"{RAW_KEY}/{name}", raw_cb(name))
        node.session.declare_subscriber(f"{MP_KEY}/{name}", mp_cb(name))
    node.session.declare_subscriber(CTL_KEY, lambda zs: done.set())
    rings = {(kind, name): node.session.declare_subscriber(f"{key}/{name}", zenoh.handlers.RingChannel(100000))
             for name in PATHS for kind, key in (("raw_loop", RAWLOOP_KEY), ("codec", CODEC_KEY))}

    def ring_loop(kind, name):
        ring, out = rings[kind, name], lat[f"{kind}_{name}"]
        head, dec = codec.Decoder(_topic(name)).fast_dict
        while True:
            zs = ring.recv()
            b = zs.payload.to_bytes()
            if b == b"end":
                return
            if kind == "raw_loop":
                out.append(pc() - struct.unpack_from("<d", b)[0])
            elif b.startswith(head):
                s = dec(b)
                out.append(pc() - s["t"])
    subs = {name: node.subscribe(_topic(name), maxlen=100000) for name in PATHS}

    # one loop thread per subscriber, as a role's loop would wait on its input;
    # the time read as soon as the loop has the item, as the ring loops read it
    def loop(name):
        sub, out, out_cb = subs[name], lat[f"runtime_{name}"], lat[f"runtime_cb_{name}"]
        get = sub.get_item
        while not done.is_set():
            it = get(timeout=0.05)
            now = pc()
            if it is not None:
                t = it.sample["t"]
                out.append(now - t)
                out_cb.append(it.t_rx - t)
        for it in sub.drain_items():
            now = pc()
            out.append(now - it.sample["t"])
            out_cb.append(it.t_rx - it.sample["t"])
    threads = [threading.Thread(target=loop, args=(n,)) for n in PATHS]
    threads += [threading.Thread(target=ring_loop, args=kn) for kn in rings]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    print(json.dumps({"lat": lat, "rejected": sum(s.rejected for s in subs.values()),
                      "gaps": sum(s.gaps for s in subs.values())}), flush=True)
    node.close()
    return 0


# --------------------------------------------------------------------------- statistics
def _stats(xs) -> dict:
    a = np.asarray(xs) * 1e6
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
            "mean_us": float(a.mean()), "max_us": float(a.max())}


def otsu_threshold(x: np.ndarray, bins: int = 256) -> float:
    """Otsu's threshold of the values x: the cut that maximises the between-class
    variance of the two classes it makes (N. Otsu, IEEE Trans. SMC 9(1), 1979)."""
    hist, edges = np.histogram(x, bins=bins)
    mids = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    s0 = np.cumsum(hist * mids)
    m0 = s0 / np.maximum(w0, 1)
    m1 = (s0[-1] - s0) / np.maximum(w1, 1)
    between = w0 * w1 * (m0 - m1) ** 2
    return float(edges[int(np.argmax(between[:-1])) + 1])


def latency_modes(paths: dict[str, list[float]], min_share: float = 0.05, min_gap: float = 2.0,
                  min_count: int = 30) -> dict | None:
    """The two latency modes of one sample's paths, or None when the latency is not
    bimodal: the threshold (Otsu on log latency, all paths pooled) must leave at
    least ``min_share`` of the samples on each side, with the slow side's median
    at least ``min_gap`` times the fast side's.  A path's p50 within a mode is
    given (not None) only when the mode holds at least ``min_count`` and
    ``min_share`` of that path's samples: a few outliers are not a mode."""
    arrs = [np.asarray(v) for v in paths.values() if len(v)]
    if not arrs:
        return None
    pooled = np.concatenate(arrs)
    pooled = pooled[pooled > 0]
    if pooled.size < 40:
        return None
    cut = float(np.exp(otsu_threshold(np.log(pooled))))
    fast, slow = pooled[pooled < cut], pooled[pooled >= cut]
    if min(fast.size, slow.size) < min_share * pooled.size or np.median(slow) < min_gap * np.median(fast):
        return None
    out: dict = {"threshold_us": cut * 1e6}
    for k, v in paths.items():
        a = np.asarray(v)
        if a.size == 0:
            continue
        f, s = a[a < cut], a[a >= cut]
        enough = max(min_count, min_share * a.size)
        out[k] = {"fast_share": float(f.size / a.size),
                  "fast_p50_us": float(np.median(f) * 1e6) if f.size >= enough else None,
                  "slow_p50_us": float(np.median(s) * 1e6) if s.size >= enough else None}
    return out


def _paired_ratio(num: list, den: list, block: int) -> dict | None:
    """The num / den ratio of medians block by block (block j of each path was
    sent in the same cycle of the interleave, within a second of the other), and
    the median and quartiles of those ratios."""
    nb = min(len(num), len(den)) // block
    if nb < 4 or len(num) != len(den):
        return None
    a = np.asarray(num[:nb * block]).reshape(nb, block)
    b = np.asarray(den[:nb * block]).reshape(nb, block)
    q = np.median(a, axis=1) / np.median(b, axis=1)
    return {"blocks": int(nb), "median": float(np.median(q)), "p25": float(np.percentile(q, 25)),
            "p75": float(np.percentile(q, 75))}


def compare(lat: dict[str, list[float]], num: str, den: str, block: int, modes: dict | None) -> dict:
    """num against den: pooled p50 and p99 ratios, block by block, and within each mode."""
    a, b = _stats(lat[num]), _stats(lat[den])
    if not a.get("n") or not b.get("n"):
        return {}
    c = {"p50": a["p50_us"] / b["p50_us"], "p99": a["p99_us"] / b["p99_us"],
         "overhead_p50_us": a["p50_us"] - b["p50_us"]}
    paired = _paired_ratio(lat[num], lat[den], block)
    if paired is not None:
        c["paired"] = paired
    if modes is not None and num in modes and den in modes:
        for m in ("fast", "slow"):
            x, y = modes[num][f"{m}_p50_us"], modes[den][f"{m}_p50_us"]
            if x is not None and y is not None:
                c[f"{m}_mode"] = {"ratio": x / y, "overhead_us": x - y}
        c["fast_share"] = {num: modes[num]["fast_share"], den: modes[den]["fast_share"]}
    return c


# --------------------------------------------------------------------------- sender
def run(n: int = 2000, rate: float = 500.0, block: int = 50, cpus: str = "any") -> dict:
    """n samples per path (each of KINDS x PATHS), interleaved in blocks."""
    import msgspec
    import zenoh

    from services.runtime import codec
    from services.runtime.node import Node
    from services.runtime.session import Mesh, free_port

    err = check_args(n, cpus)
    if err:
        raise ValueError(err)
    tx_cpus, rx_cpus = cpu_plan(cpus)
    n = -(-n // block) * block   # whole blocks, so that every path gets n samples
    from benchmarks import machine
    host = machine.describe()    # (before the receiver starts: its wake-up figures are the machine's)
    mesh = Mesh.local(["bench_tx", "bench_rx"], ports=[free_port(), free_port()])
    t_start = time.perf_counter()
    cmd = [sys.executable, "-m", "benchmarks.bench_bus", "--child", mesh.options("bench_rx").to_json()]
    if rx_cpus is not None:
        cmd += ["--child-cpu", ",".join(map(str, sorted(rx_cpus)))]
    old_cpus = os.sched_getaffinity(0)
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, start_new_session=True)
    try:
        if tx_cpus is not None:
            pin_process(tx_cpus)
        node = Node("bench_tx", zenoh=mesh.options("bench_tx"))
        if not node.wait_for(["bench_rx"], timeout=20.0):
            raise RuntimeError("bench bus: the receiver process did not come up within 20 s")
        t_linked = time.perf_counter() - t_start
        tps = {name: _topic(name) for name in PATHS}
        pubs = {name: node.publisher(tps[name], block=True) for name in PATHS}

        def zpub(key):
            return node.session.declare_publisher(key, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        zp = {(kind, name): zpub(f"{key}/{name}") for name in PATHS
              for kind, key in (("raw", RAW_KEY), ("raw_loop", RAWLOOP_KEY), ("msgpack", MP_KEY), ("codec", CODEC_KEY))}
        fields = {name: _fields(tps[name]) for name in PATHS}
        bodies = {name: codec.Encoder(tps[name]).fast for name in PATHS}   # (Struct type, packer)
        sizes = {name: len(codec.encode(tps[name], {**fields[name], "t": 0.0, "seq": 0})) for name in PATHS}
        pads = {name: b"\0" * (sizes[name] - 8) for name in PATHS}
        # wait until every subscription reached us
        end = time.perf_counter() + 10.0
        allp = [p._pub for p in pubs.values()] + list(zp.values())
        while time.perf_counter() < end and not all(p.matching_status.matching for p in allp):
            time.sleep(0.01)
        time.sleep(0.2)
        period = 1.0 / rate
        t_next = time.perf_counter()
        order = [(kind, name) for name in PATHS for kind in KINDS]
        sent = {f"{kind}_{name}": 0 for kind, name in order}
        convert = msgspec.convert
        total = len(order) * n
        cycle = len(order) * block
        progress = sys.stderr.isatty()
        for i in range(total):
            if progress and i % cycle == 0:   # between blocks, well inside a period
                print(f"\rbench bus: {100 * i // total:3d} % of {total} samples, "
                      f"~{(total - i) * period:.0f} s left ", end="", file=sys.stderr, flush=True)
            kind, name = order[(i // block) % len(order)]
            t_next += period
            while time.perf_counter() < t_next:
                pass
            f = fields[name]
            f["k"] = i
            if kind == "runtime":
                pubs[name].put(f, time.perf_counter())
            elif kind == "codec":
                st, pack = bodies[name]
                t = time.perf_counter()       # before the conversion, as Publisher.put's caller reads it
                obj = convert(f, st)
                obj.t = t
                obj.seq = i
                zp[kind, name].put(pack(obj))
            elif kind == "msgpack":
                zp[kind, name].put(msgpack.packb({"t": time.perf_counter(), "seq": i, **f}, use_bin_type=True))
            else:
                zp[kind, name].put(struct.pack("<d", time.perf_counter()) + pads[name])
            sent[f"{kind}_{name}"] += 1
        if progress:
            print("\r" + " " * 60 + "\r", end="", file=sys.stderr, flush=True)
        time.sleep(0.3)
        for name in PATHS:
            zp["raw_loop", name].put(b"end")
            zp["codec", name].put(b"end")
        node.session.put(CTL_KEY, b"done")
        outb, _ = child.communicate(timeout=30)
        node.close()
    finally:
        if tx_cpus is not None:
            pin_process(old_cpus)
        if child.poll() is None:
            child.kill()
            child.wait()
    res = json.loads(outb.decode().strip().splitlines()[-1])
    out = {"machine": host, "rate_hz": rate, "block": block, "n": n, "cpus": cpus, "link_up_s": t_linked,
           "sent": sent,
           "payload_bytes": sizes, "rejected": res["rejected"], "gaps": res["gaps"]}
    for name in PATHS:
        lat = {k: res["lat"][f"{k}_{name}"] for k in RESULTS}
        r = {k: _stats(v) for k, v in lat.items()}
        modes = latency_modes({k: lat[k] for k in KINDS})
        r["modes"] = modes
        r["vs_raw_loop"] = compare(lat, "runtime", "raw_loop", block, modes)
        r["vs_raw"] = compare(lat, "runtime", "raw", block, modes)
        r["codec_vs_raw_loop"] = compare(lat, "codec", "raw_loop", block, modes)
        r["runtime_vs_codec"] = compare(lat, "runtime", "codec", block, modes)
        r["runtime_vs_msgpack"] = compare(lat, "runtime", "msgpack", block, modes)
        out[name] = r
    return out


# --------------------------------------------------------------------------- report
GOAL = 1.2
_NAMES = {"raw": "raw zenoh put -> callback", "raw_loop": "raw zenoh put -> ring recv() in a loop",
          "msgpack": "raw + msgpack, no validation (callback)",
          "codec": "our codec alone (C), ring recv() in a loop",
          "runtime": "Node put -> sub.get_item() in the loop",
          "runtime_cb": "  (the same, t_rx just after validation)"}


def _ratio_line(label: str, c: dict, modes: dict | None) -> list[str]:
    if not c:
        return []
    lines = [f"  {label}: p50 {c['p50']:.2f}x ({c['overhead_p50_us']:+.1f} us)  p99 {c['p99']:.2f}x"]
    if "paired" in c:
        pr = c["paired"]
        lines[0] += f";  block by block {pr['median']:.2f}x ({pr['p25']:.2f}-{pr['p75']:.2f})"
    if modes is not None:
        parts = []
        for m, what in (("fast", "fast mode"), ("slow", "slow mode")):
            if f"{m}_mode" in c:
                mm = c[f"{m}_mode"]
                parts.append(f"{what} {mm['ratio']:.2f}x ({mm['overhead_us']:+.1f} us)")
        if parts:
            lines.append("      within each mode: " + ",  ".join(parts))
    return lines


def verdict(r: dict, name: str) -> str:
    """Met / not met for the goal (runtime within 1.2x of raw Zenoh delivered to a
    loop): every comparable figure of the sample must be within it (pooled p50 when
    the latency is unimodal, each mode's p50 when it is bimodal)."""
    c = r[name]["vs_raw_loop"]
    if not c:
        return "no samples"
    figs = []
    if r[name]["modes"] is not None:
        figs = [c[f"{m}_mode"]["ratio"] for m in ("fast", "slow") if f"{m}_mode" in c]
    worst = max(figs or [c["p50"]])   # no mode that both paths share: the pooled p50
    return f"{'met' if worst <= GOAL else 'NOT met'} (worst {worst:.2f}x, goal <= {GOAL}x)"


def format_result(r: dict) -> str:
    lines = [f"bench bus: one-way latency to another process over TCP on 127.0.0.1, {r['rate_hz']:g} Hz, "
             f"CPUs: {r.get('cpus', 'any')} (link up in {r['link_up_s']:.2f} s)"]
    if r.get("machine"):
        from benchmarks import machine
        lines.append(" " + machine.line(r["machine"]))
    titles = {"command": "controller_proxy/actuators", "state": "simulator/state"}
    for name in PATHS:
        rr = r[name]
        modes = rr.get("modes")
        lines.append(f" {titles[name]} ({r['payload_bytes'][name]} B):")
        for k in RESULTS:
            s = rr[k]
            if not s.get("n"):
                lines.append(f"  {_NAMES[k]:42s} no samples")
                continue
            line = (f"  {_NAMES[k]:42s} n={s['n']:5d}  p50 {s['p50_us']:7.1f} us  "
                    f"p99 {s['p99_us']:8.1f} us  max {s['max_us']:8.1f} us")
            if modes is not None and k in modes:
                m = modes[k]
                fp = f"{m['fast_p50_us']:6.1f}" if m["fast_p50_us"] is not None else "     -"
                sp = f"{m['slow_p50_us']:6.1f}" if m["slow_p50_us"] is not None else "     -"
                line += f"   | fast {m['fast_share'] * 100:3.0f} % p50 {fp}, slow p50 {sp}"
            lines.append(line)
        if modes is not None:
            lines.append(f"  bimodal: fast mode below {modes['threshold_us']:.0f} us (a receiving vCPU awake), "
                         "slow mode above (woken from idle)")
        lines += _ratio_line("runtime / raw_loop (both to a loop thread)", rr["vs_raw_loop"], modes)
        lines += _ratio_line("runtime / raw (callback)               ", rr["vs_raw"], modes)
        cc, rc = rr["codec_vs_raw_loop"], rr["runtime_vs_codec"]
        if cc and rc:
            in_fast = "fast_mode" in cc and "fast_mode" in rc      # one basis for both terms
            fmt, rt = ((cc["fast_mode"]["overhead_us"], rc["fast_mode"]["overhead_us"]) if in_fast
                       else (cc["overhead_p50_us"], rc["overhead_p50_us"]))
            lines.append(f"  where it goes, p50 {'in the fast mode' if in_fast else 'of the run'}: "
                         f"sample format + validation (codec - raw_loop) {fmt:+.1f} us, "
                         f"runtime around it (runtime - codec) {rt:+.1f} us")
        mc = rr["runtime_vs_msgpack"]
        if mc:
            lines.append(f"  runtime / msgpack without validation: p50 {mc['p50']:.2f}x")
        lines.append(f"  goal, runtime within {GOAL}x of raw_loop: {verdict(r, name)}")
    lines.append(f" rejected {r['rejected']}, gaps {r['gaps']}")
    return "\n".join(lines)


def add_args(ap: argparse.ArgumentParser) -> None:
    """The options of ``hil bench bus`` (also ``python -m benchmarks.bench_bus``)."""
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--n", type=int, default=2000, help="samples per path (default 2000)")
    ap.add_argument("--rate", type=float, default=500.0, help="send rate, Hz (default 500)")
    ap.add_argument("--cpus", choices=CPUS, default="any",
                    help="any: where the OS puts them; same: sender and receiver on one CPU (no idle "
                         "vCPU, unimodal latency); split: on two different CPUs")


def run_cli(a: argparse.Namespace) -> int:
    """Check the options, run, print; exit status 2 for a bad option."""
    err = check_args(a.n, a.cpus)
    if err:
        print(err, file=sys.stderr)
        return 2
    r = run(a.n, a.rate, cpus=a.cpus)
    print(json.dumps(r, indent=2) if a.json else format_result(r))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hil bench bus")
    add_args(ap)
    ap.add_argument("--child", metavar="OPTS", help=argparse.SUPPRESS)
    ap.add_argument("--child-cpu", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return _child(a.child, a.child_cpu)
    return run_cli(a)


if __name__ == "__main__":
    sys.exit(main())
