"""One-way latency through the runtime against raw Zenoh, in the same run.

    hil bench bus [--json] [--n N] [--rate HZ]
    python -m benchmarks.bench_bus [--json]

This process sends; a child process (another Zenoh session, linked over TCP
on 127.0.0.1) receives.  Send and receive times are both time.perf_counter()
(CLOCK_MONOTONIC, shared by the processes of one machine), so one-way latency
is measured directly.  Paths, interleaved in blocks so that machine load hits
them alike:

- raw:      session publisher .put(bytes)  -> plain Python callback (zenoh runs it on its
            own Python thread: one hand-off); time read in the callback
- raw_loop: the same bytes -> zenoh RingChannel -> a loop thread blocked in sub.recv()
            (raw zenoh delivered to a role-loop thread, measured like the runtime)
- msgpack:  the same, the sample dict msgpack-packed and unpacked, no validation
            (what any msgpack bus costs; shows where the runtime's time goes)
- runtime:  Node publisher .put(fields, t) (validate + msgpack)
            -> Node subscriber (zenoh ring channel; decode + validate on the loop's thread)
            -> the role's loop, sub.get_item(); time read when the loop has the dict
  (runtime_cb: the same samples, Received.t_rx: time just after decode + validate)

Two samples: an actuator command (small, the lockstep-critical one) and a
full STATE sample (the largest topic); raw sends bytes of the same length.
Figures in microseconds.  A loaded machine widens every p99; compare the
paths of one run, not runs with each other.
"""
from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np

RAW_KEY = "hil/pirajuba/bench/raw"
RAWLOOP_KEY = "hil/pirajuba/bench/raw_loop"
MP_KEY = "hil/pirajuba/bench/msgpack"
PATHS = ("command", "state")   # ACTUATOR_CMD (small) and STATE (the largest topic)
CTL_KEY = "hil/pirajuba/bench/ctl"


def _fields(topic) -> dict:
    from services.runtime.probe import blank

    f = blank(topic)
    for i, name in enumerate(sorted(f)):
        if isinstance(f[name], float):
            f[name] = 0.1 * (i + 1)   # realistic non-zero floats (9-byte msgpack floats)
    return f


# --------------------------------------------------------------------------- child
def _child(opts_json: str) -> int:
    from protocols import topics
    from services.runtime.node import Node
    from services.runtime.session import ZenohOptions

    node = Node("bench_rx", zenoh=ZenohOptions.from_json(opts_json))
    lat: dict[str, list[float]] = {f"{p}_{n}": [] for n in PATHS
                                   for p in ("raw", "raw_loop", "msgpack", "runtime", "runtime_cb")}
    done = threading.Event()

    def raw_cb(name):
        out = lat[f"raw_{name}"]

        def on_raw(zs):
            now = time.perf_counter()
            out.append(now - struct.unpack_from("<d", zs.payload.to_bytes())[0])
        return on_raw

    def mp_cb(name):
        out = lat[f"msgpack_{name}"]

        def on_mp(zs):
            d = msgpack.unpackb(zs.payload.to_bytes(), raw=False)
            out.append(time.perf_counter() - d["t"])
        return on_mp

    for name in PATHS:
        node.session.declare_subscriber(f"{RAW_KEY}/{name}", raw_cb(name))
        node.session.declare_subscriber(f"{MP_KEY}/{name}", mp_cb(name))
    node.session.declare_subscriber(CTL_KEY, lambda zs: done.set())
    import zenoh
    rings = {name: node.session.declare_subscriber(f"{RAWLOOP_KEY}/{name}", zenoh.handlers.RingChannel(100000))
             for name in PATHS}

    def raw_loop(name):
        ring, out = rings[name], lat[f"raw_loop_{name}"]
        while True:
            zs = ring.recv()
            now = time.perf_counter()
            b = zs.payload.to_bytes()
            if b == b"end":
                return
            out.append(now - struct.unpack_from("<d", b)[0])
    subs = {name: node.subscribe(getattr(topics, name.upper() if name == "state" else "ACTUATOR_CMD"), maxlen=100000)
            for name in PATHS}

    def take(name, it):
        now = time.perf_counter()
        lat[f"runtime_{name}"].append(now - it.sample["t"])
        lat[f"runtime_cb_{name}"].append(it.t_rx - it.sample["t"])

    # one loop thread per subscriber, as a role's loop would wait on its input
    def loop(name):
        sub = subs[name]
        while not done.is_set():
            it = sub.get_item(timeout=0.05)
            if it is not None:
                take(name, it)
        for it in sub.drain_items():
            take(name, it)
    threads = [threading.Thread(target=loop, args=(n,)) for n in PATHS]
    threads += [threading.Thread(target=raw_loop, args=(n,)) for n in PATHS]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    print(json.dumps({"lat": lat, "rejected": sum(s.rejected for s in subs.values()),
                      "gaps": sum(s.gaps for s in subs.values())}), flush=True)
    node.close()
    return 0


# --------------------------------------------------------------------------- sender
def _stats(xs) -> dict:
    a = np.asarray(xs) * 1e6
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99)),
            "mean_us": float(a.mean()), "max_us": float(a.max())}


def _paired_ratio(runtime: list, raw: list, block: int) -> dict | None:
    """The runtime / raw ratio of medians block by block (block j of each path was
    sent in the same cycle of the interleave, within a fraction of a second of the
    other), and the median and quartiles of those ratios.  Robust where the
    pooled p50 is not: on a machine whose latency is bimodal, the pooled median
    of each path can land in different clusters."""
    nb = min(len(runtime), len(raw)) // block
    if nb < 4 or len(runtime) != len(raw):
        return None
    a = np.asarray(runtime[:nb * block]).reshape(nb, block)
    b = np.asarray(raw[:nb * block]).reshape(nb, block)
    q = np.median(a, axis=1) / np.median(b, axis=1)
    return {"blocks": int(nb), "median": float(np.median(q)), "p25": float(np.percentile(q, 25)),
            "p75": float(np.percentile(q, 75))}


def run(n: int = 2000, rate: float = 500.0, block: int = 50) -> dict:
    """n samples per path (raw/runtime x command/state), interleaved in blocks."""
    import zenoh

    from protocols import topics
    from services.runtime import codec
    from services.runtime.node import Node
    from services.runtime.session import Mesh, free_port

    mesh = Mesh.local(["bench_tx", "bench_rx"], ports=[free_port(), free_port()])
    t_start = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-m", "benchmarks.bench_bus", "--child",
                              mesh.options("bench_rx").to_json()],
                             stdout=subprocess.PIPE, start_new_session=True)
    try:
        node = Node("bench_tx", zenoh=mesh.options("bench_tx"))
        if not node.wait_for(["bench_rx"], timeout=20.0):
            raise RuntimeError("bench bus: the receiver process did not come up within 20 s")
        t_linked = time.perf_counter() - t_start
        tps = {"command": topics.ACTUATOR_CMD, "state": topics.STATE}
        pubs = {name: node.publisher(tps[name], block=True) for name in PATHS}
        raws = {name: node.session.declare_publisher(f"{RAW_KEY}/{name}", express=True,
                                                     congestion_control=zenoh.CongestionControl.BLOCK)
                for name in PATHS}
        rawls = {name: node.session.declare_publisher(f"{RAWLOOP_KEY}/{name}", express=True,
                                                      congestion_control=zenoh.CongestionControl.BLOCK)
                 for name in PATHS}
        fields = {name: _fields(tps[name]) for name in PATHS}
        if "source" in fields["command"]:
            fields["command"]["source"] = "reference"
        sizes = {name: len(codec.encode(tps[name], {**fields[name], "t": 0.0, "seq": 0})) for name in PATHS}
        pads = {name: b"\0" * (sizes[name] - 8) for name in PATHS}
        # wait until every subscription reached us
        end = time.perf_counter() + 10.0
        mps = {name: node.session.declare_publisher(f"{MP_KEY}/{name}", express=True,
                                                    congestion_control=zenoh.CongestionControl.BLOCK)
               for name in PATHS}
        allp = [p._pub for p in pubs.values()] + list(raws.values()) + list(rawls.values()) + list(mps.values())
        while time.perf_counter() < end and not all(p.matching_status.matching for p in allp):
            time.sleep(0.01)
        time.sleep(0.2)
        period = 1.0 / rate
        t_next = time.perf_counter()
        order = [(kind, name) for name in PATHS for kind in ("raw", "raw_loop", "msgpack", "runtime")]
        sent = {f"{kind}_{name}": 0 for kind, name in order}
        for i in range(len(order) * n):
            kind, name = order[(i // block) % len(order)]
            t_next += period
            while time.perf_counter() < t_next:
                pass
            if kind == "raw":
                raws[name].put(struct.pack("<d", time.perf_counter()) + pads[name])
            elif kind == "raw_loop":
                rawls[name].put(struct.pack("<d", time.perf_counter()) + pads[name])
            elif kind == "msgpack":
                f = fields[name]
                f["k"] = i
                mps[name].put(msgpack.packb({"t": time.perf_counter(), "seq": i, **f}, use_bin_type=True))
            else:
                f = fields[name]
                f["k"] = i
                pubs[name].put(f, time.perf_counter())
            sent[f"{kind}_{name}"] += 1
        time.sleep(0.3)
        for name in PATHS:
            rawls[name].put(b"end")
        node.session.put(CTL_KEY, b"done")
        outb, _ = child.communicate(timeout=30)
        node.close()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    res = json.loads(outb.decode().strip().splitlines()[-1])
    out = {"rate_hz": rate, "block": block, "link_up_s": t_linked, "sent": sent, "payload_bytes": sizes,
           "rejected": res["rejected"], "gaps": res["gaps"]}
    for name in PATHS:
        r = {k: _stats(res["lat"][f"{k}_{name}"]) for k in ("raw", "raw_loop", "msgpack", "runtime", "runtime_cb")}
        if r["raw"].get("n") and r["runtime"].get("n"):
            r["ratio_p50"] = r["runtime"]["p50_us"] / r["raw"]["p50_us"]
            r["ratio_p99"] = r["runtime"]["p99_us"] / r["raw"]["p99_us"]
            r["ratio_cb_p50"] = r["runtime_cb"]["p50_us"] / r["raw"]["p50_us"]
            r["overhead_p50_us"] = r["runtime"]["p50_us"] - r["raw"]["p50_us"]
            if r["raw_loop"].get("n"):
                r["ratio_loop_p50"] = r["runtime"]["p50_us"] / r["raw_loop"]["p50_us"]
                r["ratio_loop_p99"] = r["runtime"]["p99_us"] / r["raw_loop"]["p99_us"]
            if r["msgpack"].get("n"):
                r["ratio_msgpack_p50"] = r["runtime"]["p50_us"] / r["msgpack"]["p50_us"]
            paired = _paired_ratio(res["lat"][f"runtime_{name}"], res["lat"][f"raw_{name}"], block)
            if paired is not None:
                r["ratio_paired_p50"] = paired
        out[name] = r
    return out


def format_result(r: dict) -> str:
    lines = [f"bench bus: one-way latency to another process over TCP on 127.0.0.1, {r['rate_hz']:g} Hz "
             f"(link up in {r['link_up_s']:.2f} s)"]
    names = {"raw": "raw zenoh put -> callback", "raw_loop": "raw zenoh put -> ring recv() in a loop",
             "msgpack": "raw + msgpack, no validation (callback)",
             "runtime": "Node put -> sub.get() in the loop",
             "runtime_cb": "  (the same, t_rx just after validation)"}
    titles = {"command": "controller_proxy/actuators", "state": "simulator/state"}
    for name in PATHS:
        rr = r[name]
        lines.append(f" {titles[name]} ({r['payload_bytes'][name]} B):")
        for k in ("raw", "raw_loop", "msgpack", "runtime", "runtime_cb"):
            s = rr[k]
            if not s.get("n"):
                lines.append(f"  {names[k]:42s} no samples")
                continue
            lines.append(f"  {names[k]:42s} n={s['n']:5d}  p50 {s['p50_us']:7.1f} us  "
                         f"p99 {s['p99_us']:8.1f} us  max {s['max_us']:8.1f} us")
        if "ratio_p50" in rr:
            lines.append(f"  runtime / raw: p50 {rr['ratio_p50']:.2f}x (+{rr['overhead_p50_us']:.1f} us)  "
                         f"p99 {rr['ratio_p99']:.2f}x   goal <= 1.2x"
                         + (f";  runtime / msgpack p50 {rr['ratio_msgpack_p50']:.2f}x" if "ratio_msgpack_p50" in rr else ""))
        if "ratio_paired_p50" in rr:
            pr = rr["ratio_paired_p50"]
            lines.append(f"  runtime / raw block by block ({pr['blocks']} pairs of {r.get('block', 50)} samples sent "
                         f"in the same cycle): median {pr['median']:.2f}x (quartiles {pr['p25']:.2f}-{pr['p75']:.2f})")
        if "ratio_loop_p50" in rr:
            lines.append(f"  runtime / raw_loop (both to a loop thread): p50 {rr['ratio_loop_p50']:.2f}x  "
                         f"p99 {rr['ratio_loop_p99']:.2f}x")
    lines.append(f" rejected {r['rejected']}, gaps {r['gaps']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hil bench bus")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--n", type=int, default=2000, help="samples per path (default 2000)")
    ap.add_argument("--rate", type=float, default=500.0, help="send rate, Hz (default 500)")
    ap.add_argument("--child", metavar="OPTS", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return _child(a.child)
    r = run(a.n, a.rate)
    print(json.dumps(r, indent=2) if a.json else format_result(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
