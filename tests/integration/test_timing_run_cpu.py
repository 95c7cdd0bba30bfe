"""Timing figures from real role processes over real Zenoh: the supervisor's process CPU of
a role over the run (against /proc), the simulator's health during its end-of-run hold,
and the wire controller_proxy's cpu at a rate where it cannot tick every step."""
from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from protocols import topics
from tests.conftest import wait_until
from tests.integration.conftest import role_argv

pytestmark = pytest.mark.integration

# a role that idles before its run, works half of each 8 ms during it, and holds after it (as
# the simulator does: the end-of-run sample at once, then samples marked holding)
CHILD = r"""
import sys, threading, time
from services.runtime.node import Node
phase = ["pre"]
def read():
    for line in sys.stdin:
        phase[0] = line.strip()
threading.Thread(target=read, daemon=True).start()
node = Node("simulator", announce=True)
h = node.health
h.period = 0.0
ended = False
while phase[0] != "quit":
    if phase[0] == "run":
        h.begin()
        t = time.perf_counter()
        while time.perf_counter() - t < 0.004:
            pass
        h.end()
        time.sleep(0.004)
    else:
        if phase[0] == "hold" and not ended:
            h.publish_if_due(1.0, 0.0)
            h.holding = True
            ended = True
        time.sleep(0.01)
    h.publish_if_due(0.0, 0.2)
node.close()
"""


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        f = fh.read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def test_the_supervisors_process_cpu_is_the_runs_by_proc(spawn, mesh, tmp_path):
    """It was the mean of every sample before the end: the start-up's, the first (0.0), the
    hold's, each one the same whatever its window (27.6 % printed, 33.0 % by /proc)."""
    from services.base.deploy import load_deploy
    from services.base.supervisor import Proc, Supervisor
    from services.runtime.node import Node

    m = mesh(["simulator", "supervisor"])
    child = spawn.python(["-c", CHILD], env=m.env("simulator"), stdin=subprocess.PIPE)
    sup = Supervisor(load_deploy(), scenario=None, duration=None, clock="realtime", headless=True, report=None,
                     run_dir=str(tmp_path / "rd"), quiet=True)
    sup.procs_planned = ["simulator"]
    node = Node("supervisor", zenoh=m.options("supervisor"))
    seen = []
    try:
        hsub = node.subscribe(f"hil/{node.vehicle}/*/health", maxlen=4096)
        assert node.wait_for(["simulator"], 60), child.log()[-2000:]

        def follow(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                for item in hsub.drain_items():
                    seen.append(item.sample)
                    sup._on_health(item)
                time.sleep(0.02)

        def say(word: str) -> None:
            child.stdin.write(f"{word}\n".encode())
            child.stdin.flush()

        follow(1.0)                                  # its start-up: idle
        assert seen, child.log()[-2000:]
        say("run")
        sup.t_alive = time.monotonic()
        c0 = _cpu_s(child.pid)
        follow(2.0)
        by_proc = (_cpu_s(child.pid) - c0) / (time.monotonic() - sup.t_alive)
        say("hold")
        follow(1.2)
        sup.t_end = time.monotonic()
        say("quit")
        follow(0.3)
    finally:
        node.close()
        spawn.kill(child)
    sup.procs["simulator"] = Proc("simulator", child, child.out_path, sup.t_alive)
    got = sup.report(None, set(), 0, 1.0)["roles"]["simulator"]["proc_cpu_run"]
    assert by_proc > 0.25, by_proc                    # (it worked, about half of the time)
    assert got == pytest.approx(by_proc, abs=0.08), (got, by_proc)      # (the plain mean: ~0.25)
    assert any(s.get("holding") for s in seen), seen[-3:]


def test_the_simulators_health_marks_its_hold(spawn, mesh):
    from services.runtime.node import Node

    m = mesh(["simulator", "tool"])
    sim = spawn(role_argv("simulator", "--clock", "realtime", "--rate", "100", "--duration", "0.5"),
                env=m.env("simulator"))
    node = Node("tool", zenoh=m.options("tool"), announce=False)
    got = []
    try:
        hsub = node.subscribe(topics.HEALTH["simulator"], maxlen=1000)
        assert node.wait_for(["simulator"], 60), sim.log()[-2000:]

        def holding_twice():
            got.extend(hsub.drain())
            return sum(1 for s in got if s.get("holding")) >= 2
        assert wait_until(holding_twice, 30, 0.05), (got, sim.log()[-2000:])
        sim.send_signal(signal.SIGTERM)
        sim.wait(20)

        def closing():
            got.extend(hsub.drain())
            return got[-1]["steps"] == got[-2]["steps"] and not got[-1].get("holding")
        assert wait_until(closing, 5, 0.05), got[-3:]
    finally:
        node.close()
        spawn.kill(sim)
    run = [s for s in got if not s.get("holding")]
    hold = [s for s in got if s.get("holding")]
    # the end-of-run sample and those before are the run's; once holding, every one until the closing one
    first_hold = got.index(hold[0])
    assert all(s.get("holding") for s in got[first_hold:-1]) and not got[-1]["holding"]
    assert run[0]["holding"] is False and hold[0]["steps"] == got[first_hold - 1]["steps"] >= 50
    # a realtime clock's loop: paced by the wall clock, with its wake-up lateness
    last = got[-1]
    assert last["pace"] == "wall" and 0.0 <= last["late_p99"] <= last["late_max"] < 1.0, last
    assert last["window_steps"] == min(last["steps"], 1000)


def test_the_wire_proxy_at_2khz_reports_its_busy_share(spawn, mesh):
    """It ticks the newest clock, skipping the steps it is behind on: its cpu was Eq. (10)
    against the simulator's period (129 % at 2 kHz, the process using 27 %)."""
    from services.runtime.node import Node

    m = mesh(["controller_proxy", "simulator"])
    p = spawn(role_argv("controller_proxy", "--clock", "realtime", "--rate", "2000"), env=m.env("controller_proxy"))
    node = Node("simulator", zenoh=m.options("simulator"), announce=False)
    seen = []
    try:
        hsub = node.subscribe(topics.HEALTH["controller_proxy"], maxlen=1000)
        clock = node.publisher(topics.CLOCK, block=True)
        assert node.wait_for(["controller_proxy"], 60), p.log()[-2000:]
        k = 0

        def clocks(mode: str, seconds: float) -> None:
            nonlocal k
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                for _ in range(4):                   # four steps at once: the proxy ticks the newest
                    k += 1
                    clock.put({"k": k, "dt": 0.0005, "mode": mode}, k * 0.0005)
                time.sleep(0.002)
                seen.extend(hsub.drain())
        clocks("realtime", 2.5)
        assert wait_until(lambda: seen.extend(hsub.drain()) or any(s["steps"] > 0 for s in seen), 5), seen
        h = [s for s in seen if s["steps"] > 0][-1]
        assert h["pace"] == "input", h
        assert 0.0 <= h["cpu"] <= 1.0 and h["cpu_max"] <= 1.0, h
        # in lockstep it ticks each step: Eq. (10) of the simulated step, a budget share
        seen.clear()
        clocks("lockstep", 2.5)
        assert wait_until(lambda: seen.extend(hsub.drain()) or any(s.get("pace") == "steps" for s in seen), 5), \
            seen[-2:]
    finally:
        node.close()
        spawn.kill(p)
