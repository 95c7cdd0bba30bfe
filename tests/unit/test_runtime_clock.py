"""Realtime and lockstep clocks, timing health (paper Eq. 10)."""
import time

import numpy as np
import pytest

from protocols import topics
from services.runtime.clock import LockstepClock, LockstepTimeout, RealtimeClock, low_latency, measure_tet
from services.runtime.health import HealthMeter, cpu_use


def test_cpu_use_is_eq10():
    # CPU = 1 - (T_TS - T_TET)/T_TS
    assert cpu_use(0.002, 0.01) == pytest.approx(0.2)
    assert cpu_use(0.01, 0.01) == pytest.approx(1.0)
    assert cpu_use(0.015, 0.01) == pytest.approx(1.5)


def test_health_snapshot_statistics_and_overruns():
    h = HealthMeter(period=0.01, window=100)
    tets = [0.001 * (i % 10 + 1) for i in range(100)] + [0.02]  # the last one overruns
    for t in tets:
        h.record(t)
    snap = h.snapshot()
    win = np.array(tets[-100:])
    assert snap["tet_p50"] == pytest.approx(np.percentile(win, 50))
    assert snap["tet_p99"] == pytest.approx(np.percentile(win, 99))
    assert snap["tet_max"] == pytest.approx(0.02)
    assert snap["cpu"] == pytest.approx(win.mean() / 0.01)
    assert snap["cpu_max"] == pytest.approx(2.0)
    assert snap["overruns"] == 1 and snap["steps"] == 101
    # the snapshot is a valid HEALTH sample
    topics.HEALTH["simulator"].validate({**snap, "t": 0.0, "seq": 0})


def test_health_begin_end_measures_tet():
    h = HealthMeter(period=0.1)
    h.begin()
    time.sleep(0.02)
    tet = h.end()
    assert 0.015 < tet < 0.5
    assert h.snapshot()["tet_max"] == pytest.approx(tet)


def test_empty_health_is_zero():
    snap = HealthMeter(period=0.01).snapshot()
    assert snap["tet_p50"] == 0.0 and snap["steps"] == 0


def test_realtime_clock_counts_an_induced_overrun():
    h = HealthMeter()
    clock = RealtimeClock(0.005, health=h)
    ks = []
    for k in clock.steps(30):
        ks.append(k)
        if len(ks) == 10:
            time.sleep(0.0225)  # 4.5 periods: one overrun, 4 deadlines skipped
    assert clock.overruns >= 1          # the induced one (a loaded machine may add more)
    assert h.overruns == clock.overruns
    assert h.period == 0.005 and h.steps == 30
    # k counts periods: the k after the long step jumped past the missed deadlines
    assert ks[10] - ks[9] >= 4
    assert np.all(np.diff(ks) >= 1)


def test_realtime_clock_holds_absolute_deadlines():
    clock = RealtimeClock(0.002)
    clock.start()
    lates = []
    for _ in range(200):
        k = clock.wait()
        lates.append(time.perf_counter() - clock.deadline(k))
    clock.finish()
    # never early, and no drift: the steps start on their grid points (a "did not hang" margin
    # of 12.5 periods: a shared 2-core machine without SCHED_FIFO may wake a thread late;
    # the wake-up lateness itself is measured by `hil bench clock`)
    assert min(lates) >= 0
    assert np.median(lates) < 0.025
    assert clock.k >= 199


def test_realtime_clock_rejects_bad_period():
    with pytest.raises(ValueError, match="period"):
        RealtimeClock(0.0)


def test_low_latency_reports_what_it_got():
    rep, release = low_latency()
    try:
        for key in ("sched_fifo", "affinity", "cpu_dma_latency"):
            assert rep[key].startswith(("ok", "refused"))
    finally:
        release()
    import os
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # released


def test_measure_tet_figures():
    r = measure_tet(lambda k: sum(range(200)), 0.002, 0.2)
    assert r["steps"] == 100 and 0 < r["tet_p50"] <= r["tet_p99"] <= r["tet_max"]


class FakeSub:
    """Stands in for a Subscriber's get(): a list of samples."""

    key = "hil/pirajuba/controller_proxy/actuators"

    def __init__(self, samples):
        self.samples = list(samples)

    def get(self, timeout=None):
        if self.samples:
            return self.samples.pop(0)
        if timeout:
            time.sleep(min(timeout, 0.01))
        return None


def test_lockstep_waits_for_step_k_and_discards_stale():
    sub = FakeSub([{"k": 0}, {"k": 1}, {"k": 3}, {"k": 2}])
    ls = LockstepClock(timeout=0.5)
    assert ls.wait(sub, 1, role="controller_proxy") == {"k": 1}
    assert ls.stale == 1
    assert ls.wait(sub, 2)["k"] == 2           # the early k=3 was kept aside
    assert ls.wait(sub, 3)["k"] == 3


def test_lockstep_timeout_names_the_silent_role():
    ls = LockstepClock(timeout=0.05)
    t0 = time.perf_counter()
    with pytest.raises(LockstepTimeout) as ei:
        ls.wait(FakeSub([{"k": 0}]), 5, role="controller_proxy")
    assert time.perf_counter() - t0 < 2.0
    e = ei.value
    assert e.role == "controller_proxy" and e.k == 5
    assert "controller_proxy" in str(e) and "step 5" in str(e) and "actuators" in str(e)


def test_lockstep_low_latency_takes_the_idle_states_only():
    import os

    from services.runtime.clock import lockstep_low_latency
    before = os.sched_getaffinity(0)
    rep, release = lockstep_low_latency()
    try:
        assert rep["low_latency"] is True
        assert rep["cpu_dma_latency"].startswith(("ok held at 0", "refused"))
        assert rep["sched_fifo"].startswith("not taken") and rep["affinity"].startswith("not taken")
        assert os.sched_getscheduler(0) == os.SCHED_OTHER and os.sched_getaffinity(0) == before
    finally:
        release()
    release()                      # twice: nothing left to undo, no error


def _dma_now() -> int | None:
    """The machine's current /dev/cpu_dma_latency request (us), or None where unreadable."""
    import os
    import struct
    try:
        fd = os.open("/dev/cpu_dma_latency", os.O_RDONLY)
    except OSError:
        return None
    try:
        b = os.read(fd, 4)
    finally:
        os.close(fd)
    return struct.unpack("i", b)[0] if len(b) == 4 else None


@pytest.mark.parametrize("hold", [True, False])
def test_lockstep_run_holds_cpu_dma_latency_by_its_config(pair, hold, caplog):
    """clock.lockstep_cpu_dma_latency (the lockstep default: on): the simulator holds
    /dev/cpu_dma_latency at 0 for the run where the machine lets it, says what it got in
    its log and its config; off: says it is not held, and holds nothing."""
    import logging

    from services.simulator.role import _lockstep_wake
    sim, _ = pair
    log = logging.getLogger("test-wake")
    with caplog.at_level(logging.INFO, logger="test-wake"):
        release = _lockstep_wake(sim, log, low_lat=False, hold=hold)
    try:
        got = sim.config["cpu_dma_latency"]
        if not hold:
            assert got == "not held (clock.lockstep_cpu_dma_latency = false)"
        else:
            assert got.startswith(("ok held at 0", "refused"))
            if got.startswith("ok"):
                assert _dma_now() == 0          # while it is held, the machine's request is 0 us
        assert f"lockstep: /dev/cpu_dma_latency: {got}" in caplog.text
        assert "low-latency mode" not in caplog.text
    finally:
        release()
    release()


def test_take_pacer_takes_at_most_once_an_interval_in_lockstep_only():
    import threading

    from services.runtime.clock import FOLLOWER_TAKE_INTERVAL, TakePacer
    ev = threading.Event()
    p = TakePacer.for_clock("lockstep")
    assert p.interval == FOLLOWER_TAKE_INTERVAL > 0
    t0 = time.monotonic()
    for _ in range(4):
        p.wait(ev)
    assert time.monotonic() - t0 >= 3 * FOLLOWER_TAKE_INTERVAL * 0.9   # the first take at once, then paced
    rt = TakePacer.for_clock("realtime")
    t0 = time.monotonic()
    for _ in range(100):
        rt.wait(ev)
    assert time.monotonic() - t0 < 0.5                                  # never waits
    ev.set()                                                            # a stop ends a wait at once
    slow = TakePacer(30.0)
    slow.wait(ev)
    t0 = time.monotonic()
    slow.wait(ev)
    assert time.monotonic() - t0 < 5.0
