"""The wire protocol's figures.

    hil bench wire [--json] [--n N] [--rate HZ] [--no-loop]
    python -m benchmarks.bench_wire [--json]

* codec: messages per second, encode and decode, of every message of the
  default profile (controller side and platform link), wire values only and
  the whole sample path (``from_sample`` + ``encode``, ``decode`` + ``to_sample``);
* wire round trip: a step's sensor messages and the actuator node's status
  frame leave the proxy (in this process) over real UDP on 127.0.0.1 to the
  reference controller running as its own process, and its ``act_cmd``
  comes back decoded and checked as an ACTUATOR_CMD sample;
* HIL loop round trip: this process plays the simulator on Zenoh (publishes
  a step's actuator state, sensors and clock), the controller_proxy role runs
  as its own process in wire mode with its stand-in controller process; the
  time is from the first sample of step k leaving here to the ACTUATOR_CMD
  answering k arriving back here (Zenoh -> UDP -> controller -> UDP -> Zenoh).

Goal (issue 4): loop p50 <= 1 ms, p99 <= 3 ms.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

ACT = dict(delta_1=0.0, delta_2=0.0, delta_3=0.0, delta_4=0.0, delta_r=0.0, delta_e=0.0, delta_a=0.0,
           prop_rps=0.0, cmd_delta_r=0.0, cmd_delta_e=0.0, cmd_delta_a=0.0, cmd_prop_rps=0.0,
           motor_power=0.0, failsafe=False)
SENSORS = {
    "simulator/sensors/imu": dict(ax=0.1, ay=-0.2, az=-9.8, gx=0.01, gy=-0.02, gz=0.03, valid=True),
    "simulator/sensors/compass": dict(heading=0.5, pitch=0.05, roll=-0.02, valid=True),
    "simulator/sensors/depth": dict(depth=2.5, pressure=126000.0, valid=True),
    "simulator/sensors/analog": dict(i_fin_1=0.2, i_fin_2=0.2, i_fin_3=0.2, i_fin_4=0.2, i_motor=2.0, leak=False),
    "simulator/sensors/gps": dict(fix=True, lat=-0.41, lon=-0.81, alt=0.1, north=1.0, east=2.0, sog=1.0,
                                  cog=0.3, sats=8, hdop=0.9),
}
# Pirajuba's sensor output rates, Hz (vehicles/pirajuba.toml [sensors.*])
SENSOR_RATES = {"simulator/sensors/imu": 100.0, "simulator/sensors/compass": 10.0, "simulator/sensors/depth": 10.0,
                "simulator/sensors/analog": 10.0, "simulator/sensors/gps": 1.0}
SAMPLE_FOR = {
    "act_cmd": dict(delta_r=0.1, delta_e=-0.05, delta_a=0.01, prop_rps=14.0),
    "act_status": ACT,
    "ana": {**SENSORS["simulator/sensors/analog"], **SENSORS["simulator/sensors/depth"]},
    "gpgga": SENSORS["simulator/sensors/gps"], "gprmc": SENSORS["simulator/sensors/gps"],
    "gpvtg": SENSORS["simulator/sensors/gps"],
    "tcm2": SENSORS["simulator/sensors/compass"], "imu": SENSORS["simulator/sensors/imu"],
    "cmd": dict(mode="auto", heading=1.0, depth=5.0, speed=1.0, delta_r=0.0, delta_e=0.0, prop_rps=0.0),
    "setpoint": dict(roll=0.1, pitch=-0.1, yaw=0.5, heave=0.02),
    "pose_fb": dict(roll=0.1, pitch=-0.1, yaw=0.5, heave=0.02),
    "sensors": {**SENSORS["simulator/sensors/imu"], **SENSORS["simulator/sensors/compass"]},
}


def _rate(fn, seconds: float) -> float:
    n, t0 = 0, time.perf_counter()
    end = t0 + seconds
    while True:
        for _ in range(50):
            fn()
        n += 50
        t = time.perf_counter()
        if t >= end:
            return n / (t - t0)


def run_codec(seconds: float = 0.15) -> dict:
    from protocols.wire import load_profile

    out = {}
    for prof in (load_profile("pirajuba"), load_profile("pirajuba", file="platform.toml")):
        ctx = dict(prof.time_context(1234.5), seq=42, temperature=20.0, status=0)
        for name, m in prof.messages.items():
            s = SAMPLE_FOR[name]
            w = m.from_sample(s, ctx)
            data = m.encode(w)
            out[name] = {
                "kind": m.kind, "bytes": len(data),
                "encode_per_s": _rate(lambda: m.encode(w), seconds),
                "decode_per_s": _rate(lambda: m.decode(data), seconds),
                "sample_encode_per_s": _rate(lambda: m.encode(m.from_sample(s, ctx)), seconds),
                "sample_decode_per_s": _rate(lambda: m.to_sample(m.decode(data)), seconds),
            }
    return out


def _stats(lat_s: list[float]) -> dict:
    a = np.asarray(lat_s) * 1e3
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()), "mean_ms": float(a.mean())}


def _pace(t_next: float) -> None:
    while True:
        left = t_next - time.perf_counter()
        if left <= 0:
            return
        if left > 0.0005:
            time.sleep(left - 0.0003)


def run_wire_rtt(n: int = 2000, rate: float = 100.0) -> dict:
    from protocols.wire import load_profile
    from services.controller_proxy.wire_proxy import WireProxy, start_stand_in, stop_process

    prof = load_profile("pirajuba")
    for e in prof.endpoints.values():
        e.local = ("127.0.0.1", 0)
    px = WireProxy(prof)
    p = None
    lat, missing = [], 0
    try:
        p = start_stand_in(px, extra=["--no-model"], new_session=True)
        px.on_command(dict(t=0.0, seq=0, **SAMPLE_FOR["cmd"]))
        period = 1.0 / rate
        t_next = time.perf_counter()
        for k in range(n + 50):
            t_next += period
            _pace(t_next)
            t = k * period
            t0 = time.perf_counter()
            for suffix, s in SENSORS.items():
                px.on_sample(suffix, dict(s, t=t, seq=k))
            px.on_sample("simulator/actuators", dict(ACT, t=t, seq=k, k=k))
            px.step(k, t)
            got = px.wait(0.1)
            t1 = time.perf_counter()
            if not got or got[-1]["k"] != k:
                missing += 1
            elif k >= 50:               # warm-up steps are not counted
                lat.append(t1 - t0)
    finally:
        stop_process(p)
        px.close()
    return {"rate_hz": rate, "missing": missing, "rejected": px.counters.rejected, **_stats(lat)}


def run_loop_rtt(n: int = 2000, rate: float = 100.0, timeout: float = 60.0, every_sensor_every_step=False) -> dict:
    """This process plays the simulator on Zenoh; controller_proxy (wire mode) is a process.
    Each step publishes the sensor samples due at Pirajuba's output rates (the IMU every
    step, the compass, depth and analog node at 10 Hz, the GPS at 1 Hz) - or, with
    ``every_sensor_every_step``, all of them at every step (the worst case) - then the
    actuator states and the clock tick; the latency runs from the first put to the
    command for that step arriving back on Zenoh."""
    from protocols import topics
    from protocols.topics import REGISTRY
    from services.runtime.node import Node
    from services.runtime.session import Mesh, free_port

    mesh = Mesh.local(["bench_sim", "controller_proxy"], ports=[free_port(), free_port()])
    tmp = tempfile.mkdtemp(prefix="bench-wire-")
    cfg = os.path.join(tmp, "deploy.toml")
    with open(cfg, "w") as f:
        f.write('vehicle = "pirajuba"\n[clock]\nmode = "lockstep"\nrate = %r\n'
                '[controller_proxy]\ntransport = "wire"\n[controller_proxy.wire]\ncontroller = "stand_in"\n' % rate)
    env = dict(os.environ, **mesh.env("controller_proxy"))
    logf = open(os.path.join(tmp, "controller_proxy.log"), "w")
    proc = subprocess.Popen([sys.executable, "-m", "services.controller_proxy", "--config", cfg],
                            env=env, stdout=logf, stderr=subprocess.STDOUT, start_new_session=True)
    lat, missing = [], 0
    try:
        node = Node("bench_sim", zenoh=mesh.options("bench_sim"))
        with node:
            pubs = {s: node.publisher(REGISTRY[s], block=True) for s in
                    (*SENSORS, "simulator/actuators", "simulator/clock")}
            sub = node.subscribe(topics.ACTUATOR_CMD, maxlen=10000)
            if not node.wait_for(["controller_proxy"], timeout=timeout):
                raise RuntimeError(f"bench wire: controller_proxy did not come up within {timeout:g} s "
                                   f"(log {logf.name})")
            # the role is up once its stand-in answered the first steps
            period = 1.0 / rate
            k = 0
            t_end = time.monotonic() + timeout
            while time.monotonic() < t_end:
                for suffix, s in SENSORS.items():
                    pubs[suffix].put(s, k * period)
                pubs["simulator/actuators"].put(dict(ACT, k=k), k * period)
                pubs["simulator/clock"].put({"k": k, "dt": period, "mode": "lockstep"}, k * period)
                c = sub.get(timeout=0.2)
                if c is not None and c["k"] == k:
                    break
                k += 1
            else:
                raise RuntimeError(f"bench wire: no answer from the wire controller (log {logf.name})")
            sub.drain()
            k0 = k + 1
            t_next = time.perf_counter()
            every = {sfx: 1 if every_sensor_every_step else max(1, int(round(rate / SENSOR_RATES[sfx])))
                     for sfx in SENSORS}
            for k in range(k0, k0 + n + 50):
                t_next += period
                _pace(t_next)
                t = k * period
                t0 = time.perf_counter()
                for suffix, s in SENSORS.items():
                    if k % every[suffix] == 0:
                        pubs[suffix].put(s, t)
                pubs["simulator/actuators"].put(dict(ACT, k=k), t)
                pubs["simulator/clock"].put({"k": k, "dt": period, "mode": "lockstep"}, t)
                deadline = t0 + 0.2
                ok = False
                while time.perf_counter() < deadline:
                    it = sub.get_item(timeout=max(0.0, deadline - time.perf_counter()))
                    if it is None:
                        break
                    if it.sample["k"] == k:
                        ok = True
                        if k >= k0 + 50:
                            lat.append(it.t_rx - t0)
                        break
                missing += not ok
    finally:
        try:
            os.killpg(proc.pid, 15)
            proc.wait(5)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(proc.pid, 9)
            except ProcessLookupError:
                pass
        logf.close()
    return {"rate_hz": rate, "missing": missing, **_stats(lat)}


def run(n: int = 2000, rate: float = 100.0, loop: bool = True) -> dict:
    from benchmarks import machine

    out = {"machine": machine.describe(), "codec": run_codec(), "wire_rtt": run_wire_rtt(n, rate)}
    if loop:
        try:
            out["loop_rtt"] = run_loop_rtt(n, rate)
        except (RuntimeError, ImportError) as e:
            out["loop_rtt"] = {"error": str(e)}
        try:
            out["loop_rtt_every_sensor"] = run_loop_rtt(n, rate, every_sensor_every_step=True)
        except (RuntimeError, ImportError) as e:
            out["loop_rtt_every_sensor"] = {"error": str(e)}
    return out


def format_result(r: dict) -> str:
    lines = ["bench wire: codec throughput (messages/s; 'sample' = with the SI sample mapping)",
             f"  {'message':10s} {'kind':7s} {'bytes':>5s} {'encode':>10s} {'decode':>10s} "
             f"{'sample enc':>11s} {'sample dec':>11s}"]
    if r.get("machine"):
        from benchmarks import machine
        lines.insert(0, machine.line(r["machine"]))
    for name, c in r["codec"].items():
        lines.append(f"  {name:10s} {c['kind']:7s} {c['bytes']:5d} {c['encode_per_s']:10.0f} {c['decode_per_s']:10.0f} "
                     f"{c['sample_encode_per_s']:11.0f} {c['sample_decode_per_s']:11.0f}")
    for key, title in (("wire_rtt", "wire round trip (proxy in-process -> UDP -> wire controller process -> UDP)"),
                       ("loop_rtt", "HIL loop round trip (Zenoh -> controller_proxy -> UDP -> wire controller -> "
                                    "UDP -> Zenoh), sensors at Pirajuba's rates"),
                       ("loop_rtt_every_sensor", "the same, every sensor at every step (worst case)")):
        s = r.get(key)
        if s is None:
            continue
        if "error" in s:
            lines.append(f" {title}: {s['error']}")
            continue
        if not s.get("n"):
            lines.append(f" {title}: no samples (missing {s.get('missing')})")
            continue
        lines.append(f" {title}, {s['rate_hz']:g} Hz:")
        lines.append(f"  n={s['n']}  p50 {s['p50_ms']:.3f} ms  p99 {s['p99_ms']:.3f} ms  max {s['max_ms']:.3f} ms  "
                     f"missing {s['missing']}   goal p50 <= 1 ms, p99 <= 3 ms")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hil bench wire", description=__doc__.split("\n\n")[0])
    add_args(ap)
    return cmd(ap.parse_args(argv))


def add_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--n", type=int, default=2000, help="round trips per path (default 2000)")
    ap.add_argument("--rate", type=float, default=100.0, help="steps per second (default 100)")
    ap.add_argument("--no-loop", action="store_true", help="skip the Zenoh HIL loop (wire round trip only)")


def cmd(a) -> int:
    if a.n < 1 or not (a.rate > 0 and math.isfinite(a.rate)):
        print("bench wire: --n must be >= 1 and --rate a positive number", file=sys.stderr)
        return 2
    r = run(a.n, a.rate, not a.no_loop)
    print(json.dumps(r, indent=2) if a.json else format_result(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
