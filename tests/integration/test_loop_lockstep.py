"""The five roles in lockstep through `hil up`, the reference controller on the
bus (the wire protocol's own lockstep tests are in test_wire_closed_loop.py):
the closed-loop dive to 5 m and the heading change reach their targets, and
the same scenario run twice gives the same final state bit for bit."""
from __future__ import annotations

import math
import os

import pytest

pytestmark = pytest.mark.integration

FIVE = ("simulator", "controller_proxy", "platform", "interface", "base")


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Run the shipped default scenario twice in lockstep (module scope: ~2 x 8 s), the
    second time with the low-latency mode on (it changes how fast the run goes, not what it computes)."""
    import json
    import subprocess
    import sys

    from services.base.supervisor import REPO
    from tests.integration.conftest import bus_config

    out = []
    base = tmp_path_factory.mktemp("lockstep")
    cfg = bus_config(base / "bus.toml")
    fast = base / "bus-low-latency.toml"
    assert "low_latency = false" in cfg.read_text()
    fast.write_text(cfg.read_text().replace("low_latency = false", "low_latency = true"))
    for i in range(2):
        rep = base / f"report{i}.json"
        env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
        record = ["--record", str(base / "rec")] if i == 0 else []
        p = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--clock", "lockstep", "--headless",
                              "--config", str(fast if i else cfg), "--report", str(rep), "--run-dir", str(base / f"run{i}"), *record],
                             cwd=str(REPO), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             start_new_session=True)
        try:
            text, _ = p.communicate(timeout=120)
        finally:
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.wait()
        out.append((p.returncode, json.loads(rep.read_text()) if rep.exists() else None,
                    text.decode(errors="replace")))
    out.append(base / "rec")
    return out


def test_lockstep_dive_and_turn_through_the_five_roles(two_runs):
    rc, rep, text = two_runs[0]
    assert rep is not None, text[-3000:]
    assert rc == 0, text[-3000:]
    assert set(rep["roles"]) >= set(FIVE)
    for r in FIVE:
        e = rep["roles"][r]
        assert e["alive"], (r, e)
        assert e["samples_in"] > 0 or r == "simulator" and e["samples_out"] > 0, (r, e)
    # the loop really closed: the controller answered (nearly) every step, the simulator heard it
    steps = rep["final_state"]["k"]
    assert steps == round(70.0 / 0.01)
    assert rep["roles"]["simulator"]["samples_in"] >= steps
    assert rep["roles"]["controller_proxy"]["samples_out"] >= steps
    assert rep["roles"]["platform"]["samples_out"] > 0
    # the followers took every state, from the simulator's batches (lockstep), none lost
    for r in ("platform", "base"):
        assert rep["roles"][r]["samples_in"] >= steps, (r, rep["roles"][r])
        assert rep["roles"][r]["health"]["gaps"] == 0, (r, rep["roles"][r]["health"])
    fs = rep["final_state"]
    assert abs(fs["z"] - 5.0) < 0.5
    heading = math.degrees(fs["psi"]) % 360.0
    assert abs(heading - 90.0) < 5.0
    assert abs(fs["speed"] - 1.0) < 0.15
    assert all(c["passed"] for c in rep["scenario"]["criteria"])
    assert rep["scenario"]["passed"]


def test_lockstep_runs_repeat_bit_for_bit(two_runs):
    (rc1, a, t1), (rc2, b, t2) = two_runs[:2]
    assert a is not None and b is not None, (t1[-2000:], t2[-2000:])
    fa, fb = a["final_state"], b["final_state"]
    assert fa["k"] == fb["k"] > 0
    diff = {k: (fa[k], fb[k]) for k in fa if k != "seq" and fa[k] != fb[k]}
    assert not diff, diff


def test_lockstep_low_latency_mode_holds_only_the_idle_states(two_runs):
    """The second run asked for the low-latency mode: in lockstep the simulator takes
    /dev/cpu_dma_latency only (granted or refused, said), not SCHED_FIFO or the pinning."""
    import re

    rc, rep, text = two_runs[1]
    sim_log = (two_runs[2].parent / "run1" / "simulator.log").read_text()
    m = re.search(r"low-latency mode: .*'cpu_dma_latency': '(ok|refused)", sim_log)
    assert m, sim_log[-2000:]
    assert "'sched_fifo': 'not taken in lockstep" in sim_log
    assert "simulator low-latency mode: cpu_dma_latency" in text        # hil up's summary says it
    first = (two_runs[2].parent / "run0" / "simulator.log").read_text()
    assert "low-latency mode" not in first                             # (off in the first run)
    # which in lockstep holds cpu_dma_latency by default all the same (clock.lockstep_cpu_dma_latency)
    assert re.search(r"lockstep: /dev/cpu_dma_latency: (ok held at 0|refused)", first), first[-2000:]


def test_lockstep_recording_shows_one_answer_per_step(two_runs):
    """The first run was recorded (hil up --record): read the MCAP back. Every
    step's state is there once, the controller answered each step k with k,
    and the last state is the report's final state."""
    import glob

    import msgpack
    from mcap.reader import make_reader

    rc, rep, text = two_runs[0]
    files = glob.glob(str(two_runs[2] / "*.mcap"))
    assert len(files) == 1, (files, text[-2000:])
    states, cmds = {}, {}
    with open(files[0], "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(topics=["hil/pirajuba/simulator/state",
                                                               "hil/pirajuba/controller_proxy/actuators"]):
            s = msgpack.unpackb(msg.data)
            (states if ch.topic.endswith("state") else cmds).setdefault(s["k"], s)
    k_end = rep["final_state"]["k"]
    assert set(range(1, k_end + 1)) <= set(states)
    assert set(range(1, k_end)) <= set(cmds)
    assert all(cmds[k]["source"] == "reference" for k in range(1, k_end))
    last = states[k_end]
    assert {k: v for k, v in last.items() if k != "seq"} == {k: v for k, v in rep["final_state"].items() if k != "seq"}
    assert cmds[k_end - 1]["t"] == states[k_end - 1]["t"]
    # the recording starts at step 0 (the controller's first answer included):
    # the control-law check below must run, not be skipped
    assert 0 in states and 0 in cmds, (sorted(states)[:3], sorted(cmds)[:3])
    # the controller process computed exactly what the pure control law gives on the same states
    from services.base.scenario import load_scenario
    from services.controller_proxy.reference import ReferenceController
    from services.simulator.model import VehicleModel
    from services.simulator.vehicle import load_vehicle

    sc = load_scenario()
    ctrl = ReferenceController(cruise_rps=VehicleModel(load_vehicle(None)).cruise_rps)
    t_prev = None
    for k in range(0, k_end):
        st = states[k]
        dt = st["t"] - t_prev if t_prev is not None else 0.01
        c = ctrl.update(st, sc.setpoints_at(st["t"]), dt).as_dict()
        t_prev = st["t"]
        assert c == {n: cmds[k][n] for n in c}, (k, c, cmds[k])
