"""The machine line of the benchmarks, and bench loop's --quick lockstep run."""
import math
import os

import pytest

from benchmarks import bench_loop, machine
from services.base.scenario import ScenarioError, load_scenario


def _children() -> set[str]:
    """This process's children, zombies included (/proc/self/task/*/children)."""
    out: set[str] = set()
    for t in os.listdir("/proc/self/task"):
        with open(f"/proc/self/task/{t}/children") as f:
            out |= set(f.read().split())
    return out


def test_wake_latency_is_measured_and_its_child_reaped():
    before = _children()
    r = machine.wake_latency(n=50, gap_s=2e-4)
    assert 0 < r["p50_us"] <= r["p99_us"] < 1e6
    assert _children() <= before             # the pinged child was waited for: none is left


def test_describe_without_measuring_reads_only():
    m = machine.describe(measure=False)
    assert m["cpus"] == os.cpu_count()
    assert "wake_p50_us" not in m
    text = machine.line(m)
    assert text.startswith(f"machine: {os.cpu_count()} CPUs") and "wake-up" not in text


def test_line_gives_the_wake_up_figures_and_the_idle_driver():
    m = {"cpus": 2, "cpu_model": "Xeon", "hypervisor": True, "cpuidle": "haltpoll", "halt_poll_ns": 0,
         "wake_p50_us": 12.4, "wake_p99_us": 80.2, "wake_busy_p50_us": 2.6}
    text = machine.line(m)
    assert "under a hypervisor" in text and "haltpoll (halt-poll 0 ns)" in text
    assert "wake-up p50 12 us (p99 80) from idle, 3 us awake" in text


def test_describe_measures_finite_figures():
    m = machine.describe()
    for k in ("wake_p50_us", "wake_p99_us", "wake_busy_p50_us"):
        assert math.isfinite(m[k]) and m[k] > 0


def test_quick_lockstep_run_is_long_enough_for_the_default_scenario():
    assert bench_loop.lockstep_duration(False) is None          # the scenario's own
    quick = bench_loop.lockstep_duration(True)
    sc = load_scenario()
    assert quick < sc.duration
    sc.with_duration(quick, "bench loop --quick")               # accepted: every criterion inside it
    with pytest.raises(ScenarioError, match="needs --duration"):
        sc.with_duration(quick - 2.0, "bench loop --quick")     # (and a second less than needed is not)
