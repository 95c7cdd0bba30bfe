"""The runtime between real processes: Zenoh sessions over TCP on 127.0.0.1."""
import json
import signal
import sys
import time

import pytest

from protocols import topics
from services.runtime.clock import LockstepClock, LockstepTimeout
from services.runtime.node import Node
from services.runtime.probe import blank
from tests.conftest import wait_until

pytestmark = pytest.mark.integration


def probe(spawn, m, role, *args, config=None):
    argv = ["-m", "services.runtime.probe", "--role", role, *m.args(role), *args]
    if config is not None:
        argv += ["--config", json.dumps(config)]
    return spawn.python(argv)


def test_lockstep_exchange_with_another_process(spawn, mesh):
    """Publish step k, wait for the other process's answer to step k, 200 times."""
    m = mesh(["simulator", "controller_proxy"])
    proc = probe(spawn, m, "controller_proxy", "--echo", "simulator/state", "controller_proxy/actuators",
                 config={"gains": {"kp": 2.0}})
    with Node("simulator", zenoh=m.options("simulator"), config={"dt": 0.01}) as node:
        assert node.wait_for(["controller_proxy"], 30), proc.log()
        cmd = node.subscribe(topics.ACTUATOR_CMD)
        pub = node.publisher(topics.STATE, block=True)
        assert wait_until(lambda: pub.matching, 10)
        ls = LockstepClock(timeout=5.0)
        state = blank(topics.STATE)
        for k in range(200):
            state["k"] = k
            state["z"] = 0.01 * k
            pub.put(state, t=k * 0.01)
            ans = ls.wait(cmd, k, role="controller_proxy")
            assert ans["k"] == k and ans["t"] == pytest.approx(k * 0.01)
            assert ans["seq"] == k   # the other process's own counter
        assert cmd.gaps == 0 and cmd.rejected == 0 and ls.stale == 0
        # its config, served by its queryable
        assert node.query_config("controller_proxy") == {"gains": {"kp": 2.0}}
        # its health topic: content from the other process's meter
        hsub = node.subscribe(topics.HEALTH["controller_proxy"])
        h = hsub.get(timeout=5)
        assert h is not None, proc.log()
        assert h["samples_in"] >= 200 and h["samples_out"] >= 200
        assert h["steps"] >= 200 and 0 < h["tet_p50"] <= h["tet_p99"] <= h["tet_max"] < 1.0
        assert h["gaps"] == 0 and h["rejected"] == 0
        # a graceful stop publishes the final counters
        spawn.kill(proc, signal.SIGTERM)
        proc.wait(timeout=10)
        assert wait_until(lambda: "controller_proxy" not in node.alive(), 5)
        time.sleep(0.1)
        last = (hsub.drain() or [None])[-1]
        assert last is not None, proc.log()
        assert last["samples_in"] == 200 and last["steps"] == 200
        assert last["samples_out"] >= 200 + 1   # the answers and at least one earlier health sample
    report = json.loads(proc.log().strip().splitlines()[-1])
    assert report["received"] == 200 and report["sent"] == 200


def test_lockstep_timeout_names_a_killed_role(spawn, mesh):
    m = mesh(["simulator", "controller_proxy"])
    proc = probe(spawn, m, "controller_proxy", "--echo", "simulator/state", "controller_proxy/actuators")
    with Node("simulator", zenoh=m.options("simulator")) as node:
        assert node.wait_for(["controller_proxy"], 30), proc.log()
        cmd = node.subscribe(topics.ACTUATOR_CMD)
        pub = node.publisher(topics.STATE, block=True)
        assert wait_until(lambda: pub.matching, 10)
        ls = LockstepClock(timeout=1.0)
        state = blank(topics.STATE)
        pub.put(state, 0.0)
        ls.wait(cmd, 0, role="controller_proxy")
        spawn.kill(proc)
        proc.wait(timeout=10)
        state["k"] = 1
        pub.put(state, 0.01)
        with pytest.raises(LockstepTimeout, match="controller_proxy.*within 1 s"):
            ls.wait(cmd, 1, role="controller_proxy")


def test_a_killed_process_is_noticed_within_a_second(spawn, mesh):
    m = mesh(["base", "platform", "simulator"])
    procs = {r: probe(spawn, m, r) for r in ("platform", "simulator")}
    with Node("base", zenoh=m.options("base")) as node:
        gone = []
        node.on_presence(lambda role, up: (not up) and gone.append((role, time.perf_counter())))
        assert node.wait_for(["platform", "simulator"], 30), [p.log() for p in procs.values()]
        time.sleep(0.2)
        t_kill = time.perf_counter()
        spawn.kill(procs["platform"])          # SIGKILL: no goodbye
        assert node.wait_gone(["platform"], 5.0)
        dt = time.perf_counter() - t_kill
        assert dt < 1.0, f"noticed after {dt:.3f} s"
        assert gone and gone[0][0] == "platform"
        assert node.alive() == {"base", "simulator"}


def test_a_frozen_process_is_noticed_within_the_lease(spawn, mesh):
    """SIGSTOP: the TCP link stays open, only the transport lease (2 s) can tell."""
    m = mesh(["base", "platform"])
    proc = probe(spawn, m, "platform")
    with Node("base", zenoh=m.options("base")) as node:
        assert node.wait_for(["platform"], 30), proc.log()
        time.sleep(0.2)
        t0 = time.perf_counter()
        spawn.kill(proc, signal.SIGSTOP)
        try:
            assert node.wait_gone(["platform"], 10.0)
            dt = time.perf_counter() - t0
            assert 0.5 < dt < 4.0, f"noticed after {dt:.2f} s"   # lease 2 s; wide margins
        finally:
            spawn.kill(proc, signal.SIGKILL)
            spawn.kill(proc, signal.SIGCONT)


def test_topic_echo_and_hz_against_a_publisher(spawn, mesh):
    m = mesh(["simulator", "echo", "hz"])
    probe(spawn, m, "simulator", "--publish", "controller_proxy/actuators", "--rate", "100")
    echo = spawn([sys.executable, "-m", "services.cli", "topic", "echo", "controller_proxy/actuators",
                  "--count", "3", "--timeout", "30", *m.args("echo")])
    hz = spawn([sys.executable, "-m", "services.cli", "topic", "hz", "controller_proxy/actuators",
                "--count", "3", "--window", "0.5", *m.args("hz")])
    assert echo.wait(timeout=60) == 0, echo.log()
    lines = [ln for ln in echo.log().splitlines() if ln.startswith("hil/pirajuba/controller_proxy/actuators")]
    assert len(lines) == 3, echo.log()
    assert "delta_r=0(0.00°)" in lines[0] and "seq=" in lines[0]
    ks = [int(ln.split(" k=")[1].split()[0]) for ln in lines]
    assert ks == sorted(ks) and len(set(ks)) == 3
    assert hz.wait(timeout=60) == 0, hz.log()
    rates = [float(ln.split(":")[1].split("Hz")[0]) for ln in hz.log().splitlines() if "Hz" in ln]
    assert rates and 50 < rates[-1] < 150, hz.log()   # 100 Hz, wide margin
    assert "gaps 0" in hz.log().splitlines()[-1]
    # nothing on a key: hz says so each window and exits 1, as echo does
    quiet = spawn([sys.executable, "-m", "services.cli", "topic", "hz", "controller_proxy/nothing",
                   "--count", "2", "--window", "0.3", *m.args("hz")])
    assert quiet.wait(timeout=60) == 1, quiet.log()
    assert quiet.log().count("hil/pirajuba/controller_proxy/nothing: no samples in 0.3 s") == 2


def test_a_tool_given_a_lab_manifest_connects_to_its_roles(spawn, mesh, tmp_path):
    """--lab FILE: a tool in a lab reaches the roles of the file's [hosts] (before, it had
    only --connect by hand, or the well-known ports)."""
    m = mesh(["simulator", "x"])
    probe(spawn, m, "simulator", "--publish", "controller_proxy/actuators", "--rate", "100")
    lab = tmp_path / "lab.toml"
    lab.write_text(f"[hosts.sim]\naddress = '127.0.0.1'\nport = {m.ports['simulator']}\nroles = ['simulator']\n")
    echo = spawn([sys.executable, "-m", "services.cli", "topic", "echo", "controller_proxy/actuators",
                  "--count", "2", "--timeout", "30", "--lab", str(lab)])
    assert echo.wait(timeout=60) == 0, echo.log()
    assert len([ln for ln in echo.log().splitlines() if ln.startswith("hil/pirajuba/controller_proxy/actuators")]) == 2
    bad = spawn([sys.executable, "-m", "services.cli", "topic", "echo", "controller_proxy/actuators",
                 "--lab", str(tmp_path / "nope.toml")])
    assert bad.wait(timeout=60) == 2, bad.log()
    assert f"--lab {tmp_path / 'nope.toml'}: cannot read it" in bad.log()


def test_topic_config_reads_another_process(spawn, mesh):
    m = mesh(["platform", "cfg", "cfg2"])
    probe(spawn, m, "platform", config={"rate": 50.0, "limits": {"roll_deg": 25.0}})
    cfg = spawn([sys.executable, "-m", "services.cli", "topic", "config", "platform", "--timeout", "20",
                 *m.args("cfg")])
    assert cfg.wait(timeout=60) == 0, cfg.log()
    assert json.loads(cfg.log()) == {"rate": 50.0, "limits": {"roll_deg": 25.0}}
    nobody = spawn([sys.executable, "-m", "services.cli", "topic", "config", "base", "--timeout", "0.5",
                    *m.args("cfg2")])
    assert nobody.wait(timeout=60) == 1 and "no reply from role 'base'" in nobody.log()


def test_bench_bus_on_one_cpu_gives_every_thread_its_cpus_back():
    import os

    from benchmarks import bench_bus

    def masks():
        out = {}
        for tid in os.listdir("/proc/self/task"):
            try:
                out[tid] = os.sched_getaffinity(int(tid))
            except OSError:
                pass
        return out
    before = os.sched_getaffinity(0)
    r = bench_bus.run(n=50, rate=500.0, cpus="same")
    assert r["cpus"] == "same" and r["state"]["runtime"]["n"] >= 45
    assert r["state"]["modes"] is None or "threshold_us" in r["state"]["modes"]
    left = {tid: m for tid, m in masks().items() if m != before}
    assert not left, left            # no thread (Zenoh's outlive the session) stays pinned


def test_bench_bus_measures_both_paths():
    from benchmarks import bench_bus
    r = bench_bus.run(n=100, rate=500.0)
    for name in bench_bus.PATHS:
        for path in bench_bus.RESULTS:
            s = r[name][path]
            assert s["n"] >= 90, r          # DROP may lose a few raw samples on a loaded machine
            assert 0 < s["p50_us"] <= s["p99_us"] <= s["max_us"]
        # runtime_cb is read on the loop's thread before the loop has the sample
        assert r[name]["runtime_cb"]["p50_us"] <= r[name]["runtime"]["p50_us"]
        assert r[name]["vs_raw_loop"]["p50"] > 0
        # the verdict is the worst comparable figure printed (each mode's p50 when bimodal), against 1.2x
        v = bench_bus.verdict(r, name)
        c = r[name]["vs_raw_loop"]
        figs = [c[f"{m}_mode"]["ratio"] for m in ("fast", "slow") if f"{m}_mode" in c] if r[name]["modes"] else []
        worst = max(figs or [c["p50"]])
        assert f"(worst {worst:.2f}x, goal <= 1.2x)" in v, v
        assert v.startswith("met") == (worst <= bench_bus.GOAL), v
    assert r["rejected"] == 0 and r["gaps"] == 0
    assert "goal, runtime within 1.2x of raw_loop" in bench_bus.format_result(r)
