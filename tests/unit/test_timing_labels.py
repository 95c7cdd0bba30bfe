"""What the timing figures are, and that each is said as what it is: the health's cpu of a
loop that does not run once per period (its busy share, never past 100 %), the wake-up
lateness beside the overruns, the samples of a hold, the supervisor's process CPU over
the run (by window, run only) and the summary's labels (services/runtime/health.py,
clock.py, services/base/supervisor.py)."""
from __future__ import annotations

import threading
import time

import pytest

from services.base.supervisor import RunCpu, Supervisor, low_latency_line, timing_text
from services.runtime.clock import RealtimeClock, low_latency
from services.runtime.health import HealthMeter


def _burn(s: float) -> None:
    t = time.perf_counter()
    while time.perf_counter() - t < s:
        pass


def test_a_loop_that_skips_steps_reports_its_busy_share_not_eq10():
    """The wire proxy at 2 kHz ticks only the newest clock: one TET a tick, ticks every other
    period.  Eq. (10) counted each tick against one period (here 140 %); its busy share of
    wall time is what the loop used (70 %)."""
    period = 0.0005
    h = HealthMeter(period=period)
    h.pace = "input"
    h._update_rates(time.perf_counter())
    t0 = time.perf_counter()
    tets = []
    while time.perf_counter() - t0 < 0.6:
        h.begin()
        _burn(0.0007)                     # 1.4 periods of work
        tets.append(h.end())
        _burn(0.0003)                     # the wait for the next clock (not work)
    h._update_rates(time.perf_counter())
    s = h.snapshot()
    assert sum(tets) / len(tets) / period > 1.2            # what Eq. (10) would say
    assert s["cpu"] <= 1.0 and s["cpu_max"] <= 1.0, s
    assert 0.4 < s["cpu"] < 0.95, s                        # ~0.7, wide for a loaded machine
    assert s["pace"] == "input"
    # a loop paced by the wall clock keeps Eq. (10)
    h.pace = "wall"
    assert h.snapshot()["cpu"] == pytest.approx(sum(list(tets)[-1000:]) / min(len(tets), 1000) / period)


def test_the_realtime_clock_puts_its_wake_up_lateness_in_the_health():
    h = HealthMeter()
    clock = RealtimeClock(0.001, health=h)
    late = []
    clock.start()
    for _ in range(60):
        clock.wait()
        late.append(clock.late_last)
    clock.finish()
    s = h.snapshot()
    assert s["pace"] == "wall" and s["window_steps"] == 60
    assert s["late_max"] == max(late)                      # what the clock measured, each step
    assert 0.0 <= s["late_p99"] <= s["late_max"]
    assert "late_p99" not in HealthMeter(period=0.01).snapshot()   # no clock, no lateness said


def test_samples_of_a_hold_say_so_and_the_closing_one_does_not():
    class _Pub:
        def __init__(self):
            self.samples = []

        def put(self, fields, t):
            self.samples.append(fields)

    class _Node:
        health_topic = None
        _subs, _pubs = [], []

        def __init__(self):
            self.pub = _Pub()

        def publisher(self, topic, block=False):
            return self.pub

    node = _Node()
    h = HealthMeter(period=0.01, node=node)
    h.publish_if_due(0.0, 0.0)
    h.holding = True                        # (as the simulator after its end-of-run sample)
    h.publish_if_due(1.0, 0.0)
    h.publish_final()
    assert [s["holding"] for s in node.pub.samples] == [False, True, False]


def test_the_run_cpu_is_weighted_by_window_and_leaves_out_start_up_and_hold():
    """The supervisor's proc_cpu_run was the plain mean of every sample while the run went,
    from before its start (the roles starting, 0.0 first samples) to the hold's."""
    rc = RunCpu()
    t_start = 10.0

    def put(now, wall, cpu_s, pc, holding=False, t_end=None):
        rc.add("simulator", {"proc_cpu": pc, "wall_s": wall, "proc_cpu_s": cpu_s, "holding": holding},
               now, t_start, t_end)
    put(9.0, 109.0, 1.0, 0.0)              # start-up: the first sample, and one before the start
    put(10.0, 110.0, 1.1, 0.1)
    put(10.5, 110.5, 1.5, 0.8)             # the run: 0.5 s at 80 %, then 1.5 s at 20 %
    put(12.0, 112.0, 1.8, 0.2)
    put(13.0, 113.0, 1.8, 0.0, holding=True)     # the hold: idle
    put(14.0, 114.0, 1.8, 0.0, holding=True)
    put(14.5, 114.5, 1.9, 0.3, t_end=14.2)       # after the end
    assert rc.share("simulator") == pytest.approx((0.4 + 0.3) / 2.0)
    # without the process's clock (an older role, the recorder's health): proc_cpu by arrival gaps
    old = RunCpu()
    for now, pc in ((9.0, 0.0), (10.5, 0.8), (12.0, 0.2)):
        old.add("recorder", {"proc_cpu": pc}, now, 10.0, None)
    assert old.share("recorder") == pytest.approx((0.8 * 0.5 + 0.2 * 1.5) / 2.0)
    assert "base" not in old and old.share("base") is None


def _rep(clock, **roles):
    return {"ok": True, "exit": 0, "wall_time": 1.0, "clock": clock,
            "roles": {r: {"health": h, "alive": True, "died": False, "samples_in": 1, "samples_out": 1,
                          "proc_cpu_run": 0.33} for r, h in roles.items()}}


H = dict(period=0.01, tet_p99=1e-4, tet_max_run=5e-3, cpu=0.1, overruns=3, steps=5000)


def test_the_summary_names_each_figure_for_what_it_is(capsys):
    class _Quiet:
        quiet = False
    Supervisor.summary(_Quiet(), _rep(
        "realtime", simulator=dict(H, pace="wall", window_steps=1000, late_p99=2e-4, late_max=1.5e-3),
        controller_proxy=dict(H, period=0.0005, cpu=0.27, pace="input", window_steps=1000)))
    lines = {ln.split()[0]: ln for ln in capsys.readouterr().err.splitlines()[1:]}
    sim, px = lines["simulator"], lines["controller_proxy"]
    assert "TET p99 0.100 ms (last 1000 steps; run max 5.000 ms)" in sim
    assert "overruns 3 (wake-up late p99 0.200 ms, max 1.500 ms; last 1000 steps)" in sim
    assert "Eq. (10) TET/T_TS 10.0 %" in sim and "process CPU 33.0 % over the run" in sim
    assert " CPU 10" not in sim and "budget" not in sim
    assert "busy 27.0 % of wall time" in px and "Eq. (10)" not in px and "overruns" not in px
    # lockstep: the simulator's figure is a budget share and no deadline is missed; the
    # interface's wall-clock tick is real load, overruns and all
    Supervisor.summary(_Quiet(), _rep("lockstep", simulator=dict(H, pace="steps", window_steps=1000),
                                      interface=dict(H, period=0.04, pace="wall", window_steps=200),
                                      base=dict(H, period=0.0, cpu=0.05, overruns=0)))
    lines = {ln.split()[0]: ln for ln in capsys.readouterr().err.splitlines()[1:]}
    sim, ui, base = lines["simulator"], lines["interface"], lines["base"]
    assert "budget share 10.0 % (Eq. (10) of the simulated step" in sim and "steps over the budget 3" in sim
    assert "overruns" not in sim
    assert "TET p99 0.100 ms (last 200 steps;" in ui and "overruns 3" in ui and "Eq. (10) TET/T_TS" in ui
    assert "busy 5.0 % of wall time" in base and "over the period" not in base
    # health from before pace and window_steps: by the period and the clock, the window at most 1000
    old = timing_text(dict(H, steps=300), "lockstep")
    assert "(last 300 steps;" in old and "budget share" in old and "process CPU - over the run" in old


def test_low_latency_says_it_is_the_main_threads():
    rep, release = low_latency()
    release()
    for key in ("sched_fifo", "affinity"):
        if rep[key].startswith("ok"):
            assert "main thread only" in rep[key], rep
    other = {}

    def run():
        r, rel = low_latency()
        rel()
        other.update(r)
    t = threading.Thread(target=run, name="not-main")
    t.start()
    t.join()
    for key in ("sched_fifo", "affinity"):
        if other[key].startswith("ok"):
            assert "thread 'not-main' only" in other[key], other
    line = low_latency_line({"low_latency": {"low_latency": True, **rep}})
    assert line.startswith("simulator low-latency mode: sched_fifo ") and rep["affinity"] in line
    assert low_latency_line({"low_latency": {"low_latency": False}}) is None
