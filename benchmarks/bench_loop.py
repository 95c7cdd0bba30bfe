"""``hil bench loop``: the closed loop over the role processes.

* lockstep: the shipped default scenario (70 s of simulation at 100 Hz;
  ``--quick``: 56 s, as short as its commands and criteria allow)
  through simulator, controller_proxy, platform, interface (headless) and
  base; the figure is simulated time / wall time of the stepping phase
  (goal: at least 20x real time).  Three times: with the reference controller
  on the bus (the five processes) in the default config (which in lockstep
  holds /dev/cpu_dma_latency at 0 where the machine permits, so that an idle
  CPU wakes without halting: clock.lockstep_cpu_dma_latency), the same without
  that hold (what the machine's halting idle CPUs cost), and through the
  vehicle's wire protocol (the default of ``hil up``: a sixth process, the
  stand-in controller, behind ASCII/binary UDP);
* realtime: the simulator's TET p50/p99/max and overruns at 100 Hz and
  1 kHz, with and without the low-latency mode (SCHED_FIFO, CPU pinning,
  /dev/cpu_dma_latency: whatever the machine permits, reported).

Each run is a real ``hil up`` (the supervisor in-process, the roles as
processes).  ``--json`` prints the figures as one JSON object.  The machine's
own process-to-process wake-up is measured first and printed beside them
(benchmarks/machine.py): the lockstep figure rests on it.
"""
from __future__ import annotations

import json
import re
import sys
import tempfile
import time
from pathlib import Path

from services.base.deploy import load_deploy

RT_SCENARIO = """
name = "bench realtime"
duration = {duration}
[initial]
speed = 1.0
[[commands]]
t = 0.0
mode = "auto"
heading_deg = 0.0
depth = 2.0
speed = 1.0
"""


def _config(workdir: Path, transport: str, hold: bool = True) -> Path:
    """deploy/local.toml with the controller_proxy's transport set, and clock.lockstep_cpu_dma_latency
    (the lockstep default: true) set to ``hold``."""
    from services.base.deploy import DEFAULT_CONFIG

    text = DEFAULT_CONFIG.read_text()
    for pat, to, what in ((r'(?m)^transport = "\w+"', f'transport = "{transport}"', "'transport =' line under [controller_proxy]"),
                          (r'(?m)^lockstep_cpu_dma_latency = \w+', f"lockstep_cpu_dma_latency = {str(hold).lower()}",
                           "'lockstep_cpu_dma_latency =' line under [clock]")):
        text, n = re.subn(pat, to, text)
        if n != 1:
            raise RuntimeError(f"{DEFAULT_CONFIG}: expected one {what}")
    p = workdir / f"deploy-{transport}{'' if hold else '-nohold'}.toml"
    p.write_text(text)
    return p


def _run(clock: str, rate: float, duration: float | None, scenario: str | None, low_latency: bool,
         workdir: Path, tag: str, transport: str = "bus", hold: bool = True) -> dict:
    from services.base.supervisor import Supervisor

    d = load_deploy(_config(workdir, transport, hold))
    d.rate = rate
    d.low_latency = low_latency
    extra = {"simulator": ["--rate", repr(rate)] + (["--low-latency"] if low_latency else []),
             "controller_proxy": ["--rate", repr(rate)]}
    run_dir = workdir / tag
    rep_path = workdir / f"{tag}.json"
    sup = Supervisor(d, scenario=scenario, duration=duration, clock=clock, headless=True,
                     report=str(rep_path), run_dir=str(run_dir), extra_args=extra, quiet=True)
    t0 = time.monotonic()
    rc = sup.run()
    rep = json.loads(rep_path.read_text())
    simlog = (run_dir / "simulator.log").read_text(errors="replace")
    m = re.search(r"end of run: (\d+) steps, ([0-9.]+) s simulated in ([0-9.]+) s wall", simlog)
    ll = re.search(r"low-latency mode: (.*)", simlog)
    held = re.search(r"lockstep: /dev/cpu_dma_latency: (.*?)(?: for the run|;|$)", simlog, re.M)
    h = rep["roles"]["simulator"]["health"] or {}
    out = {"clock": clock, "rate_hz": rate, "low_latency": low_latency, "transport": transport, "exit": rc,
           "wall_total_s": round(time.monotonic() - t0, 2)}
    if held:
        out["cpu_dma_latency"] = held.group(1)
    if m:
        steps, simt, wall = int(m.group(1)), float(m.group(2)), float(m.group(3))
        out.update(steps=steps, sim_s=simt, wall_s=wall, speedup=round(simt / wall, 2) if wall else None)
    if h:
        out.update(tet_p50_ms=round(h["tet_p50"] * 1e3, 4), tet_p99_ms=round(h["tet_p99"] * 1e3, 4),
                   tet_max_ms=round(h["tet_max"] * 1e3, 4), cpu=round(h["cpu"], 4),
                   overruns=h["overruns"], health_steps=h["steps"])
    if ll:
        out["low_latency_report"] = ll.group(1)
        dma = re.search(r"'cpu_dma_latency': '([^']*)'", ll.group(1))
        if dma:
            out["cpu_dma_latency"] = dma.group(1)
    cp = rep["roles"].get("controller_proxy", {}).get("health") or {}
    if cp:
        out["controller_tet_p99_ms"] = round(cp["tet_p99"] * 1e3, 4)
    return out


def lockstep_duration(quick: bool) -> float | None:
    """The lockstep runs' --duration: None (the default scenario's own, 70 s), or with
    --quick the shortest run its commands and criteria allow (their latest time + 1 s)."""
    if not quick:
        return None
    from services.base.scenario import load_scenario

    return load_scenario().latest_time() + 1.0


def main(args) -> int:
    quick = getattr(args, "quick", False)
    as_json = getattr(args, "json", False)
    rt_dur = 5.0 if quick else 10.0
    from benchmarks import machine

    results = {"machine": machine.describe(), "lockstep": None, "lockstep_no_hold": None,
               "lockstep_wire": None, "realtime": []}
    if not as_json:
        print(machine.line(results["machine"]))
    ls_dur = lockstep_duration(quick)
    with tempfile.TemporaryDirectory(prefix="hil-bench-loop-") as tmp:
        w = Path(tmp)
        sc = w / "rt.toml"
        sc.write_text(RT_SCENARIO.format(duration=rt_dur))
        results["lockstep"] = _run("lockstep", 100.0, ls_dur, None, False, w, "lockstep")
        results["lockstep_no_hold"] = _run("lockstep", 100.0, ls_dur, None, False, w, "lockstep-nohold", hold=False)
        results["lockstep_wire"] = _run("lockstep", 100.0, ls_dur, None, False, w,
                                        "lockstep-wire", transport="wire")
        if not as_json:
            for key in ("lockstep", "lockstep_no_hold", "lockstep_wire"):
                _print_lockstep(results[key])
        for rate in (100.0, 1000.0):
            for ll in (False, True):
                r = _run("realtime", rate, None, str(sc), ll, w, f"rt{int(rate)}{'ll' if ll else ''}")
                results["realtime"].append(r)
                if not as_json:
                    _print_rt(r)
    ls, nh = results["lockstep"], results["lockstep_no_hold"]
    results["goal_lockstep_20x"] = bool(ls.get("speedup") and ls["speedup"] >= 20.0)
    if as_json:
        print(json.dumps(results, indent=2))
    else:
        print(f"goal >= 20x real time in lockstep (five processes, the default config): "
              f"{'met' if results['goal_lockstep_20x'] else 'NOT met'} ({ls.get('speedup', '?')}x, "
              f"cpu_dma_latency {ls.get('cpu_dma_latency', '?')}; {nh.get('speedup', '?')}x without the hold)")
    return 0


def _print_lockstep(r: dict) -> None:
    how = ("five processes, controller on the bus" if r["transport"] == "bus"
           else "six processes, controller behind the wire protocol")
    how += ", cpu_dma_latency " + (r.get("cpu_dma_latency") or "?")
    print(f"lockstep 100 Hz, {how}: {r.get('sim_s', '?')} s simulated in {r.get('wall_s', '?')} s wall "
          f"= {r.get('speedup', '?')}x real time (simulator step TET p50 {r.get('tet_p50_ms', '?')} ms, "
          f"p99 {r.get('tet_p99_ms', '?')} ms; exit {r['exit']}"
          + (", criteria not reached in a --quick run)" if r["exit"] == 1 else ")"))


def _print_rt(r: dict) -> None:
    print(f"realtime {r['rate_hz']:6.0f} Hz low-latency {'on ' if r['low_latency'] else 'off'}: "
          f"TET p50 {r.get('tet_p50_ms', '?')} ms p99 {r.get('tet_p99_ms', '?')} ms max {r.get('tet_max_ms', '?')} ms, "
          f"CPU {r.get('cpu', '?')}, overruns {r.get('overruns', '?')} / {r.get('health_steps', '?')} steps"
          + (f"  [{r['low_latency_report']}]" if r.get("low_latency_report") else "") + f" (exit {r['exit']})")


if __name__ == "__main__":
    import argparse

    p = argparse.ArgumentParser(prog="bench_loop")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quick", action="store_true")
    sys.exit(main(p.parse_args()))
