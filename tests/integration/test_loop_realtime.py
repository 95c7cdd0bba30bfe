"""Realtime runs of the roles as processes: 10 s at 100 Hz without overruns,
failsafe engage/release, a killed role noticed within a second, a silent
controller ending a lockstep run with its name, and `hil up` leaving no
orphans on SIGTERM."""
from __future__ import annotations

import json
import os
import re
import signal
import time

import pytest

from protocols import topics
from tests.integration.conftest import (SHORT_DIVE, bus_config, descendants, left_in, procs, role_argv, wait_until,
                                       write_scenario)

pytestmark = pytest.mark.integration


def test_realtime_10s_at_100hz_without_overruns(hil_up, tmp_path):
    """With the low-latency mode (it takes what the machine permits): the
    simulator keeps its 10 ms deadlines on a shared 2-core machine."""
    from services.base.deploy import DEFAULT_CONFIG

    sc = write_scenario(tmp_path / "dive.toml", SHORT_DIVE.format(duration=10.0))
    cfg = tmp_path / "local.toml"
    text = DEFAULT_CONFIG.read_text()
    assert "low_latency = false" in text
    cfg.write_text(text.replace("low_latency = false", "low_latency = true"))
    rc, rep, p = hil_up(["--clock", "realtime", "--scenario", sc, "--config", cfg], timeout=60)
    assert rep is not None, p.log()[-3000:]
    assert rc == 0, p.log()[-3000:]
    h = rep["roles"]["simulator"]["health"]
    assert h["period"] == pytest.approx(0.01)
    assert h["steps"] >= 990                       # 10 s at 100 Hz
    # the simulator says what the low-latency mode got (SCHED_FIFO needs root or CAP_SYS_NICE)
    sim_log = (tmp_path / "run1" / "simulator.log").read_text()
    m = re.search(r"low-latency mode: .*'sched_fifo': '(ok|refused)", sim_log)
    assert m, sim_log[-2000:]
    if m.group(1) == "ok":
        # real-time priority granted: the odd missed deadline, not 1 in 100; the work fits its period
        assert h["overruns"] <= h["steps"] // 100, h
        assert h["tet_p99"] < h["period"], h
    else:
        # an ordinary time-shared process on a shared 2-core machine: a "did not hang" margin
        assert h["overruns"] <= h["steps"] // 20, h
        assert h["tet_p99"] < 2 * h["period"], h
    assert 0.0 < h["cpu"] < 1.0
    assert rep["final_state"]["t"] == pytest.approx(10.0)
    assert all(e["alive"] for e in rep["roles"].values()), rep["roles"]


def _state_waiter(sub):
    last = {}

    def latest():
        s = sub.latest()
        if s is not None:
            last["s"] = s
        return last.get("s")
    return latest


@pytest.fixture
def realtime_loop(spawn, mesh, tmp_path):
    """simulator (realtime, failsafe after 0.3 s) + controller_proxy + platform, and a test node."""
    from services.runtime.node import Node

    m = mesh(["simulator", "controller_proxy", "platform", "test"])
    sim = spawn(role_argv("simulator", "--clock", "realtime", "--duration", "120", "--command-timeout", "0.3"),
                env=m.env("simulator"))
    ctl = spawn(role_argv("controller_proxy"), env=m.env("controller_proxy"))
    plat = spawn(role_argv("platform"), env=m.env("platform"))
    node = Node("test", zenoh=m.options("test"))
    try:
        states = node.subscribe(topics.STATE, maxlen=100)
        acts = node.subscribe(topics.ACTUATOR_STATE, maxlen=100)
        cmd = node.publisher(topics.COMMAND, block=True)
        assert node.wait_for(["simulator", "controller_proxy", "platform"], 30), node.alive()
        state = _state_waiter(states)
        act = _state_waiter(acts)
        # auto mode, now: the propeller runs and the failsafe is off
        def running():
            s = state()
            if s is None:
                return False
            cmd.put({"mode": "auto", "heading": 0.0, "depth": 1.0, "speed": 1.0,
                     "delta_r": 0.0, "delta_e": 0.0, "prop_rps": 0.0}, s["t"])
            a = act()
            return a is not None and not a["failsafe"] and a["cmd_prop_rps"] > 1.0
        assert wait_until(running, 20, 0.1), (sim.log()[-2000:], ctl.log()[-2000:])
        yield dict(node=node, sim=sim, ctl=ctl, plat=plat, state=state, act=act, spawn=spawn)
    finally:
        node.close()


def test_failsafe_engages_and_releases(realtime_loop):
    L = realtime_loop
    engaged = re.compile(r"failsafe engaged at t=[0-9.]+ s: no actuator command for ([0-9.]+) s")
    n_before = len(engaged.findall(L["sim"].log()))   # (the start-up may have engaged it once already)
    os.killpg(L["ctl"].pid, signal.SIGSTOP)           # the controller freezes: commands stop
    t0 = time.monotonic()
    try:
        assert wait_until(lambda: (L["act"]() or {}).get("failsafe") is True, 3.0), L["sim"].log()[-2000:]
        t_engaged = time.monotonic() - t0
        a = L["act"]()
        assert a["cmd_prop_rps"] == 0.0                # propeller stopped
        assert (a["cmd_delta_r"], a["cmd_delta_e"], a["cmd_delta_a"]) == (0.0, 0.0, 0.0)   # fins neutral
        assert L["state"]()["failsafe"] is True
        # the simulator times out from the last command it received (which may be a little
        # before the SIGSTOP): its own log gives the silence it saw, 0.3 s and not before
        assert wait_until(lambda: len(engaged.findall(L["sim"].log())) > n_before, 2.0), L["sim"].log()[-2000:]
        silence = float(engaged.findall(L["sim"].log())[n_before])
        assert 0.3 <= silence < 2.0, silence           # (the upper bound: it did not hang)
        assert t_engaged < 3.0, t_engaged
    finally:
        os.killpg(L["ctl"].pid, signal.SIGCONT)
    assert wait_until(lambda: (L["act"]() or {}).get("failsafe") is False, 3.0), L["sim"].log()[-2000:]
    assert wait_until(lambda: (L["act"]() or {}).get("cmd_prop_rps", 0.0) > 1.0, 3.0)
    log = L["sim"].log()
    assert "failsafe engaged" in log and "failsafe released" in log
    # and the simulator's config lists the episode, for hil up's report and summary
    cfg = L["node"].query_config("simulator")
    assert cfg["failsafe_count"] == n_before + 1 == len(cfg["failsafe_episodes"]), cfg
    e = cfg["failsafe_episodes"][-1]
    assert e["released"] is not None and 0.0 < e["released"] - e["engaged"] < 5.0, cfg   # (SIGCONT soon after)


def _noticed_at(log: str, role: str) -> float | None:
    """The wall time (epoch) a role's log says it noticed ``role`` lost: the line's date and
    the note's UTC clock, ``... presence: ROLE lost (noticed at 22:41:13.224Z, ...)``."""
    from datetime import datetime, timezone

    m = re.search(rf"^(\d{{4}}-\d\d-\d\d)T\S+ \S+ \w+: presence: {role} lost "
                  rf"\(noticed at (\d\d:\d\d:\d\d\.\d{{3}})Z", log, re.M)
    if not m:
        return None
    return datetime.fromisoformat(f"{m.group(1)}T{m.group(2)}").replace(tzinfo=timezone.utc).timestamp()


def test_killed_role_is_noticed_within_a_second(realtime_loop):
    L = realtime_loop
    node = L["node"]
    t_kill = time.time()
    os.killpg(L["ctl"].pid, signal.SIGKILL)
    assert wait_until(lambda: "controller_proxy" not in node.alive(), 1.0), node.alive()
    # the other roles noticed too (their log lines carry the wall time they did)
    assert wait_until(lambda: _noticed_at(L["sim"].log(), "controller_proxy") is not None, 2.0), L["sim"].log()[-1500:]
    assert wait_until(lambda: _noticed_at(L["plat"].log(), "controller_proxy") is not None, 2.0)
    for p in (L["sim"], L["plat"]):
        assert _noticed_at(p.log(), "controller_proxy") - t_kill < 1.0
    # and the simulator, with no commands, went to its failsafe
    assert wait_until(lambda: (L["act"]() or {}).get("failsafe") is True, 2.0)
    assert L["sim"].poll() is None and L["plat"].poll() is None   # nobody else died


def test_silent_controller_ends_a_lockstep_run_naming_it(spawn, mesh):
    m = mesh(["simulator", "controller_proxy"])
    sim = spawn(role_argv("simulator", "--clock", "lockstep", "--duration", "600"), env=m.env("simulator"))
    ctl = spawn(role_argv("controller_proxy"), env=m.env("controller_proxy"))
    assert wait_until(lambda: "started" in sim.log(), 30), sim.log()[-2000:]
    time.sleep(0.5)                                  # lockstep running
    spawn.kill(ctl)
    rc = sim.wait(timeout=15)
    assert rc == 3
    log = sim.log()
    assert "controller_proxy" in log and "silent" in log
    assert re.search(r"for step \d+ within 2 s", log), log[-1500:]


def test_bad_commands_are_refused_and_the_run_goes_on(spawn, mesh, tmp_path):
    """Malformed samples on the command topics: counted, logged, never used."""
    from services.runtime.node import Node

    m = mesh(["simulator", "controller_proxy", "test"])
    cfg = bus_config(tmp_path / "bus.toml")   # the bus proxy's own refusal of a bad mode
    sim = spawn(role_argv("simulator", "--clock", "realtime", "--duration", "120", "--config", cfg),
                env=m.env("simulator"))
    ctl = spawn(role_argv("controller_proxy", "--config", cfg), env=m.env("controller_proxy"))
    with Node("test", zenoh=m.options("test")) as node:
        assert node.wait_for(["simulator", "controller_proxy"], 30)
        states = node.subscribe(topics.STATE, maxlen=10)
        health = node.subscribe(topics.HEALTH["controller_proxy"].key(node.vehicle), maxlen=100)
        assert wait_until(lambda: states.latest() is not None, 20)
        import msgpack
        # a COMMAND with a wrong type: rejected by the codec, never queued
        node.session.put(topics.COMMAND.key(node.vehicle),
                         msgpack.packb({"t": 0.0, "seq": 0, "mode": "auto", "heading": "north", "depth": 1.0,
                                        "speed": 1.0, "delta_r": 0.0, "delta_e": 0.0, "prop_rps": 0.0}))
        # a well-typed COMMAND with an unknown mode: refused whole by the controller
        bad = node.publisher(topics.COMMAND)
        bad.put({"mode": "warp", "heading": 0.0, "depth": 1.0, "speed": 9.0,
                 "delta_r": 0.0, "delta_e": 0.0, "prop_rps": 0.0}, 0.0)
        # garbage on the actuator command topic
        node.session.put(topics.ACTUATOR_CMD.key(node.vehicle), b"\xc1not msgpack")

        def rejected():
            h = health.latest()
            return h is not None and h["rejected"] >= 2
        assert wait_until(rejected, 5.0), ctl.log()[-2000:]
        assert "mode 'warp'" in ctl.log()
        time.sleep(0.3)
        assert sim.poll() is None and ctl.poll() is None
        s = states.latest() or states.get(timeout=1.0)
        assert s is not None and not s["failsafe"]      # the controller kept answering


def test_hil_up_sigterm_leaves_no_orphans(spawn, tmp_path):
    rep = tmp_path / "rep.json"
    run_dir = tmp_path / "run"
    p = spawn.python(["-m", "services.cli", "up", "--clock", "realtime", "--headless",
                      "--report", str(rep), "--run-dir", str(run_dir)])
    # wait until the run is going (the simulator started stepping)
    assert wait_until(lambda: "started" in (run_dir / "simulator.log").read_text()
                      if (run_dir / "simulator.log").exists() else False, 40), p.log()[-3000:]
    # the whole tree: the 5 roles and their children (the wire stand-in controller is a grandchild)
    assert wait_until(lambda: any("wire_controller" in e[5] for e in descendants(p.pid)), 30), \
        descendants(p.pid)
    tree = descendants(p.pid)
    ids = {p.pid} | {e[3] for e in tree} | {e[2] for e in tree}   # their sessions and process groups
    os.kill(p.pid, signal.SIGTERM)
    rc = p.wait(timeout=20)
    assert rc == 128 + signal.SIGTERM
    report = json.loads(rep.read_text())
    assert report["interrupted"] is True
    pids = [e["pid"] for e in report["roles"].values()]
    assert len(pids) == 5
    assert set(pids) <= {e[0] for e in tree}
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)                           # gone, and reaped
        with pytest.raises(ProcessLookupError):
            os.killpg(pid, 0)                         # nothing left in its process group
    # nothing left running in any session or group of the tree (grandchildren included)
    assert wait_until(lambda: not left_in(ids), 3.0), left_in(ids)
    for pid, *_ in tree:
        assert not [e for e in procs() if e[0] == pid and e[4] != "Z"], pid


def test_platform_follows_the_vehicle_attitude(realtime_loop):
    L = realtime_loop
    node = L["node"]
    poses = node.subscribe(topics.PLATFORM_POSE, maxlen=1000)
    states = node.subscribe(topics.STATE, maxlen=5000)
    time.sleep(4.0)                                   # diving to 1 m: the vehicle pitches nose down
    ps = poses.drain()
    ss = {round(s["t"], 6): s for s in states.drain()}
    assert len(ps) > 20, len(ps)
    matched = 0
    for p in ps:
        s = ss.get(round(p["t"], 6))
        if s is None:
            continue
        matched += 1
        assert p["pitch_sp"] == pytest.approx(s["theta"]) and p["roll_sp"] == pytest.approx(s["phi"])
        if not p["limited"]:
            assert p["pitch"] == pytest.approx(s["theta"], abs=1e-9)
    assert matched > 10
    assert min(p["pitch"] for p in ps) < -0.02, min(p["pitch"] for p in ps)   # the nose-down attitude is cued


def test_a_scenario_run_says_how_long_the_failsafe_held(spawn, mesh, tmp_path):
    """A run whose controller was frozen for a while passed its criteria without a word
    on the failsafe; the base now gives the time it held, in its log and its result."""
    m = mesh(["simulator", "controller_proxy", "base"])
    sc = write_scenario(tmp_path / "dive.toml", SHORT_DIVE.format(duration=8.0))
    res = tmp_path / "result.json"
    sim = spawn(role_argv("simulator", "--clock", "realtime", "--scenario", sc, "--wait-operator",
                          "--command-timeout", "0.3"), env=m.env("simulator"))
    ctl = spawn(role_argv("controller_proxy"), env=m.env("controller_proxy"))
    base = spawn(role_argv("base", "--scenario", sc, "--no-status", "--result", res), env=m.env("base"))
    assert wait_until(lambda: "plan delivered" in base.log(), 60), base.log()[-2000:]
    time.sleep(2.0)
    os.killpg(ctl.pid, signal.SIGSTOP)               # the controller freezes for ~1.5 s
    time.sleep(1.5)
    os.killpg(ctl.pid, signal.SIGCONT)
    assert base.wait(timeout=60) in (0, 3), base.log()[-3000:]
    r = json.loads(res.read_text())
    assert 0.5 < r["failsafe_s"] < 5.0, r["failsafe_s"]          # ~1.5 s less the 0.3 s timeout
    line = next((ln for ln in base.log().splitlines() if "the failsafe was engaged for" in ln), "")
    assert f"the failsafe was engaged for {r['failsafe_s']:.2f} s of the run" in line, base.log()[-2000:]
    assert sim.poll() is None or sim.returncode == 0


def test_a_stalled_simulator_says_how_far_behind_wall_time_it_fell(realtime_loop):
    """An overrun's missed deadlines are skipped, not caught up: simulation time then lags
    wall time for good, which only a count of one overrun said."""
    L = realtime_loop
    time.sleep(1.1)                                  # (past the once-a-second limit of an earlier warning)
    before = len(L["sim"].log())
    os.killpg(L["sim"].pid, signal.SIGSTOP)
    time.sleep(0.3)
    os.killpg(L["sim"].pid, signal.SIGCONT)

    def lag_ms():
        got = re.findall(r"simulation time is now (\d+) ms behind wall time", L["sim"].log()[before:])
        return max(map(float, got)) if got else None
    assert wait_until(lambda: lag_ms() is not None, 10), L["sim"].log()[-2000:]
    assert 200 <= lag_ms() <= 5000, L["sim"].log()[-2000:]     # ~300 ms, plus whatever was behind before
    cfg = L["node"].query_config("simulator")
    assert cfg["behind_s"] >= 0.2, cfg
