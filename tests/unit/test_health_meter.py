"""What the health sample says about a loop and its process (services/runtime/health.py)."""
import threading
import time

import pytest

from services.runtime.health import HealthMeter


def _burn(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def test_process_cpu_counts_what_the_loops_tet_leaves_out():
    """Eq. (10) counts the loop's step only; a thread of the process (as Zenoh's are) that
    burns CPU outside it showed nowhere: proc_cpu, over the health window, counts it."""
    h = HealthMeter(period=0.01)
    h._update_rates(time.perf_counter())                   # the window's start (the first publish)
    t0 = time.perf_counter()
    burnt = []
    t = threading.Thread(target=lambda: (_burn(0.4), burnt.append(time.thread_time())))
    t.start()
    for _ in range(40):                                     # 40 steps of ~0.1 ms in 0.4 s
        h.begin()
        _burn(0.0001)
        h.end()
        time.sleep(0.0099)
    t.join()
    now = time.perf_counter()
    h._update_rates(now)
    s = h.snapshot()
    assert s["cpu"] < 0.1                                   # the loop: ~1 % of its period
    # the process: at least what the other thread burnt (whatever share of a CPU it got)
    assert s["proc_cpu"] * (now - t0) >= 0.9 * burnt[0], (s, burnt)
    assert s["proc_cpu"] > s["cpu"] + 0.5 * burnt[0] / (now - t0)


def test_an_event_driven_loop_reports_its_busy_share_not_zero():
    """With no period (the base, the platform) cpu was 0.0 % whatever the loop did."""
    h = HealthMeter(period=0.0)
    h._update_rates(time.perf_counter())
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < 0.5:
        h.begin()
        _burn(0.002)                                        # busy 2 ms in every ~4 ms
        h.end()
        time.sleep(0.002)
    h._update_rates(time.perf_counter())
    s = h.snapshot()
    assert 0.15 < s["cpu"] < 0.8, s                          # about half, wide for a loaded machine
    assert s["cpu_max"] == s["cpu"]


def test_the_runs_worst_tet_outlives_the_window():
    h = HealthMeter(period=0.01, window=10)
    h.record(0.05)                                          # one long step, then the window rolls on
    for _ in range(20):
        h.record(0.001)
    s = h.snapshot()
    assert s["tet_max"] == pytest.approx(0.001) and s["tet_max_run"] == pytest.approx(0.05)
