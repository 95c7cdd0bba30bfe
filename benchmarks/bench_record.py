"""``hil bench record``: the recorder's throughput and CPU use over real Zenoh.

A publisher process puts N topics at R Hz each (default 20 x 1 kHz) of
msgpack samples (real topic declarations: state, actuators, sensors, health,
...) to a recorder role in another process.  Measured over the publishing
window: samples per second received by the recorder, the recorder's CPU use
(its process CPU time / wall time, from /proc), CPU per 1000 samples/s, and
whether every sample that was sent is in the MCAP file (seq gaps = drops).
Goal: 20 topics at 1 kHz with no drop, using under 15 % of a core.

The publisher is also used by the recorder's integration tests:
``python -m benchmarks.bench_record --publisher --topics N --rate HZ --seconds S``.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


# -- the publisher --------------------------------------------------------------------
def bench_topics(n: int):
    """n topic declarations: the registry's (state first), then extra ones."""
    from protocols import topics as T
    from protocols.schema import F, Topic

    base = [T.STATE, T.IMU, T.ACTUATOR_STATE, T.COMPASS, T.GPS, T.DVL, T.DEPTH, T.ANALOG, T.CLOCK,
            T.ACTUATOR_CMD, T.COMMAND, T.PLATFORM_POSE,
            *(h for r, h in T.HEALTH.items() if r != "recorder")]   # the recorder publishes its own
    out = list(base[:n])
    i = 0
    while len(out) < n:
        out.append(Topic("simulator", f"bench/extra{i}", tuple(F(f"v{j}") for j in range(8)), "bench topic"))
        i += 1
    return out


def sample_for(topic, k: int, t: float) -> dict:
    s = {}
    for f in topic.fields:
        if f.kind == "float":
            s[f.name] = 0.001 * k + 0.5
        elif f.kind == "int":
            s[f.name] = k
        elif f.kind == "bool":
            s[f.name] = False
        else:
            s[f.name] = "auto" if f.name == "mode" else "bench"
    if "qw" in s:
        s.update(qw=1.0, qx=0.0, qy=0.0, qz=0.0)
    s["t"], s["seq"] = t, k
    return s


def publisher_main(argv=None) -> int:
    """Publish; print {"sent": {key: n}} as JSON on stdout at the end."""
    import msgpack
    import zenoh

    from protocols.schema import encode
    from services.runtime.node import Node
    from services.runtime.session import add_zenoh_args, options_from_args

    p = argparse.ArgumentParser(prog="bench_record --publisher")
    p.add_argument("--publisher", action="store_true")
    p.add_argument("--topics", type=int, default=20)
    p.add_argument("--rate", type=float, default=1000.0)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--vehicle", default="pirajuba")
    p.add_argument("--wait-for", default="recorder", help="role to wait for ('' for none)")
    p.add_argument("--match-timeout", type=float, default=30.0,
                   help="s to wait, after --wait-for, for a subscriber matching every topic")
    p.add_argument("--block", action="store_true", help="CongestionControl.BLOCK (never drop at the publisher)")
    p.add_argument("--gap-at", default="", help="comma-separated seq numbers not sent on the first topic (gaps)")
    add_zenoh_args(p)
    a = p.parse_args(argv)
    tops = bench_topics(a.topics)
    node = Node("benchpub", vehicle=a.vehicle, zenoh=options_from_args(a, "benchpub"))
    if a.wait_for and not node.wait_for([a.wait_for], 30.0):
        print(json.dumps({"error": f"{a.wait_for} not alive"}))
        return 1
    cc = zenoh.CongestionControl.BLOCK if a.block else zenoh.CongestionControl.DROP
    pubs = [(tp, node.session.declare_publisher(tp.key(a.vehicle), congestion_control=cc)) for tp in tops]
    if a.wait_for:
        # the recorder declares its subscriber after its liveliness token: send nothing until
        # every publisher has a matching subscriber, so each key's seq 0 is received
        end = time.monotonic() + a.match_timeout
        while not all(pub.matching_status.matching for _, pub in pubs):
            if time.monotonic() > end:
                missing = [tp.key(a.vehicle) for tp, pub in pubs if not pub.matching_status.matching]
                print(json.dumps({"error": f"no subscriber matched within {a.match_timeout} s: {missing}"}))
                node.close()
                return 1
            time.sleep(0.005)
    gaps = {int(x) for x in a.gap_at.split(",") if x.strip()}
    # a template per topic, validated once; then packed per sample (same bytes as encode())
    templ = [sample_for(tp, 0, 0.0) for tp, _ in pubs]
    for (tp, _), s in zip(pubs, templ):
        encode(tp, s)
    pack = msgpack.Packer(use_bin_type=True).pack
    sent = [0] * len(pubs)
    period = 1.0 / a.rate
    t0 = time.perf_counter()
    k = 0
    n_steps = int(round(a.seconds * a.rate))
    late = 0
    while k < n_steps:
        t = k * period
        for i, (tp, pub) in enumerate(pubs):
            s = templ[i]
            if i == 0 and k in gaps:
                continue
            s["t"], s["seq"] = t, k
            pub.put(pack(s))
            sent[i] += 1
        k += 1
        due = t0 + k * period
        d = due - time.perf_counter()
        if d > 0:
            time.sleep(d)
        elif d < -0.05:
            late += 1
    wall = time.perf_counter() - t0
    time.sleep(0.3)
    print(json.dumps({"sent": {tp.key(a.vehicle): n for (tp, _), n in zip(pubs, sent)},
                      "wall": wall, "rate": sum(sent) / wall, "late_steps": late}), flush=True)
    node.close()
    return 0


def bare_main(argv=None) -> int:
    """The floor: a Zenoh subscriber that only takes each sample's key, payload
    and receive time (what the recorder does before writing), counting them."""
    import mmap
    import struct
    import threading

    import zenoh

    from services.runtime.node import Node
    from services.runtime.session import add_zenoh_args, options_from_args

    p = argparse.ArgumentParser(prog="bench_record --bare-subscriber")
    p.add_argument("--bare-subscriber", action="store_true")
    p.add_argument("--count-file", required=True)
    p.add_argument("--vehicle", default="pirajuba")
    p.add_argument("--rx", choices=("poll", "callback"), default="poll")
    p.add_argument("--drain-interval", type=float, default=0.002)
    add_zenoh_args(p)
    a = p.parse_args(argv)
    with open(a.count_file, "wb") as fh:
        fh.write(b"\0" * 8)
    fh = open(a.count_file, "r+b")
    mm = mmap.mmap(fh.fileno(), 8)
    node = Node("recorder", vehicle=a.vehicle, zenoh=options_from_args(a, "recorder"))
    n = [0]
    PUT = zenoh.SampleKind.PUT
    time_ns = time.time_ns
    sink = []

    def cb(zs):
        if zs.kind != PUT:
            return
        sink.append((str(zs.key_expr), zs.payload.to_bytes(), time_ns()))
        if len(sink) > 1000:
            sink.clear()
        n[0] += 1
        struct.pack_into("<Q", mm, 0, n[0])

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *x: stop.set())
    if a.rx == "poll":
        # Zenoh queues without the GIL; Python drains every 2 ms with try_recv
        sub = node.session.declare_subscriber(f"hil/{a.vehicle}/**", zenoh.handlers.FifoChannel(200000))
        try_recv = sub.try_recv
        while not stop.is_set():
            while True:
                zs = try_recv()
                if zs is None:
                    break
                cb(zs)
            stop.wait(a.drain_interval)
    else:
        sub = node.session.declare_subscriber(f"hil/{a.vehicle}/**", cb)
        stop.wait()
    sub.undeclare()
    node.close()
    return 0


# -- the benchmark ------------------------------------------------------------------------
def _proc_cpu(pid: int) -> float:
    """utime + stime of a process (s), from /proc/PID/stat."""
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return (int(f[11]) + int(f[12])) / tck


def run_once(topics: int, rate: float, seconds: float, workdir: Path, flush_interval: float = 0.25,
             bare: bool = False, rx: str = "poll") -> dict:
    from services.recorder.info import info
    from services.recorder.role import read_count_file
    from services.runtime.session import Mesh, free_port

    mesh = Mesh.local(["recorder", "benchpub"], ports=[free_port(), free_port()])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p))
    out = workdir / f"bench-{topics}x{rate:g}.mcap"
    cnt = workdir / "count.bin"
    if bare:
        cmd = ["-m", "benchmarks.bench_record", "--bare-subscriber", "--count-file", str(cnt), "--rx", rx]
    else:
        cmd = ["-m", "services.recorder", "--out", str(out), "--count-file", str(cnt), "--rx", rx,
               "--flush-interval", str(flush_interval), "--log-level", "WARNING"]
    rec = subprocess.Popen([sys.executable, *cmd, *mesh.args("recorder")],
                           env=env, cwd=str(REPO), start_new_session=True,
                           stdout=subprocess.DEVNULL, stderr=open(workdir / "recorder.log", "wb"))
    pub = None
    try:
        pub = subprocess.Popen([sys.executable, "-m", "benchmarks.bench_record", "--publisher", "--topics", str(topics),
                                "--rate", str(rate), "--seconds", str(seconds), *mesh.args("benchpub")],
                               env=env, cwd=str(REPO), start_new_session=True, stdout=subprocess.PIPE,
                               stderr=open(workdir / "publisher.log", "wb"))
        samples = []   # (wall, cpu, count)
        deadline = time.monotonic() + seconds + 40
        while pub.poll() is None and time.monotonic() < deadline:
            try:
                samples.append((time.monotonic(), _proc_cpu(rec.pid), read_count_file(cnt) if cnt.exists() else 0))
            except (OSError, ValueError, IndexError):
                pass
            time.sleep(0.05)
        pub_out = pub.communicate(timeout=10)[0].decode()
        res = json.loads(pub_out.strip().splitlines()[-1])
        os.killpg(rec.pid, signal.SIGTERM)
        rec.wait(timeout=20)
    finally:
        for p in (pub, rec):
            if p is not None and p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    # the publishing window: from the first sample counted to the last change of the count
    # (the recorder's own health samples count too: start once the stream is clearly flowing)
    act = [s for s in samples if s[2] > 50]
    if len(act) < 2:
        raise RuntimeError("the recorder received nothing")
    last = max(i for i, s in enumerate(act) if s[2] == act[-1][2])
    first_final = min(i for i, s in enumerate(act) if s[2] == act[-1][2])
    w0, w1 = act[0], act[max(first_final, 1)]
    dt = w1[0] - w0[0]
    cpu = (w1[1] - w0[1]) / dt
    thr = (w1[2] - w0[2]) / dt
    if bare:
        return {"throughput_msgs_s": thr, "recorder_cpu_core": cpu, "received": act[-1][2],
                "sent": sum(res["sent"].values())}
    d = info(out)
    recorded = sum(c["count"] for c in d["channels"] if c["topic"] in res["sent"])
    sent = sum(res["sent"].values())
    gaps = sum(c["gaps"] for c in d["channels"] if c["topic"] in res["sent"])
    return {"topics": topics, "rate_hz": rate, "seconds": seconds, "sent": sent,
            "publisher_rate": res["rate"], "received": act[-1][2], "recorded": recorded,
            "dropped": sent - recorded, "seq_gaps": gaps,
            "throughput_msgs_s": thr, "recorder_cpu_core": cpu,
            "cpu_pct_per_1k_msgs_s": 100.0 * cpu / (thr / 1000.0) if thr > 0 else None,
            "file_bytes": out.stat().st_size, "bytes_per_msg": out.stat().st_size / max(recorded, 1),
            "_unused": last}


def main(args=None) -> int:
    if args is None or isinstance(args, list):
        p = argparse.ArgumentParser(prog="bench_record")
        p.add_argument("--json", action="store_true")
        p.add_argument("--topics", type=int, default=20)
        p.add_argument("--rate", type=float, default=1000.0)
        p.add_argument("--seconds", type=float, default=6.0)
        p.add_argument("--baseline", action="store_true")
        p.add_argument("--rx", choices=("poll", "callback"), default="poll")
        args = p.parse_args(args)
    with tempfile.TemporaryDirectory(prefix="hil-bench-record-") as tmp:
        rx = getattr(args, "rx", "poll")
        r = run_once(args.topics, args.rate, args.seconds, Path(tmp), rx=rx)
        r["rx"] = rx
        if getattr(args, "baseline", False):
            b = run_once(args.topics, args.rate, args.seconds, Path(tmp), bare=True, rx=rx)
            r["bare_subscriber_cpu_core"] = b["recorder_cpu_core"]
            r["bare_subscriber_received"] = b["received"]
    r.pop("_unused", None)
    r["keeps_up"] = r["dropped"] == 0 and r["recorder_cpu_core"] < 0.15
    if args.json:
        print(json.dumps(r, indent=1))
    else:
        print(f"recorder (--rx {r['rx']}): {r['topics']} topics x {r['rate_hz']:g} Hz for {r['seconds']:g} s over Zenoh")
        print(f"  sent {r['sent']} (publisher {r['publisher_rate']:.0f}/s), recorded {r['recorded']}, "
              f"dropped {r['dropped']}, seq gaps {r['seq_gaps']}")
        print(f"  throughput {r['throughput_msgs_s']:.0f} samples/s, recorder CPU {100 * r['recorder_cpu_core']:.1f} % "
              f"of a core = {r['cpu_pct_per_1k_msgs_s']:.2f} % per 1000 samples/s")
        if "bare_subscriber_cpu_core" in r:
            print(f"  baseline: a bare Zenoh subscriber (--rx {r['rx']}: key, payload, time only) uses "
                  f"{100 * r['bare_subscriber_cpu_core']:.1f} % of a core for the same stream")
        print(f"  file {r['file_bytes'] / 1e6:.2f} MB, {r['bytes_per_msg']:.0f} B/sample (zstd)")
        print(f"  keeps up (no drop, < 15 % of a core): {'yes' if r['keeps_up'] else 'NO'}")
    return 0


if __name__ == "__main__":
    if "--publisher" in sys.argv[1:]:
        sys.exit(publisher_main(sys.argv[1:]))
    if "--bare-subscriber" in sys.argv[1:]:
        sys.exit(bare_main(sys.argv[1:]))
    sys.exit(main(sys.argv[1:]))
