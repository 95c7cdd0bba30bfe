"""The dashboard without a bus: synthetic samples -> a real .rrd, checked with
Rerun's own tooling (``rerun rrd verify``) and read back with its reader."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb

from dashboards import blueprint as bp
from protocols.topics import ANALOG, ACTUATOR_STATE, COMMAND, COMPASS, DEPTH, DVL, HEALTH, PLATFORM_POSE, STATE
from services.interface.dashboard import Dashboard
from services.interface.readback import read_rrd

RERUN = str(Path(sys.executable).with_name("rerun"))


def blank(topic, **kw):
    s = {f.name: {"float": 0.0, "int": 0, "bool": False, "str": ""}[f.kind] for f in topic.fields}
    s.update(kw)
    return s


def state(k, dt=0.01, **kw):
    t = k * dt
    psi = -0.05 + 0.05 * t                     # crosses north at t = 1 s
    s = blank(STATE, t=t, seq=k, k=k, x=1.0 * t, y=0.2 * t, z=0.5 * t, psi=psi,
              qw=math.cos(psi / 2), qz=math.sin(psi / 2), speed=1.2, u=1.1, phi=0.01, theta=-0.05,
              delta_1=0.1, delta_2=-0.2, delta_3=0.05, delta_4=0.3, prop_rps=20.0)
    s.update(kw)
    return s


def new_dash(path: Path, **kw) -> tuple[Dashboard, rr.RecordingStream]:
    rec = rr.RecordingStream("hil_interface_test")
    rec.save(str(path), default_blueprint=bp.dashboard_blueprint())
    return Dashboard(rec, **kw), rec


def close(d: Dashboard, rec: rr.RecordingStream) -> None:
    d.close()
    rec.flush()
    rec.disconnect()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 2 s synthetic run at 100 Hz with every drawn topic, flushed as live."""
    path = tmp_path_factory.mktemp("dash") / "run.rrd"
    d, rec = new_dash(path)
    sent = {"state": [], "health": []}
    for k in range(200):
        s = state(k)
        assert d.log_sample("simulator/state", s)
        sent["state"].append(s)
        t = s["t"]
        if k % 10 == 0:
            d.log_sample("simulator/actuators", blank(ACTUATOR_STATE, t=t, seq=k, cmd_delta_r=0.1,
                                                      cmd_delta_e=-0.05, cmd_prop_rps=21.0))
            d.log_sample("simulator/sensors/depth", blank(DEPTH, t=t, seq=k, depth=0.5 * t + 0.01, valid=True))
            d.log_sample("simulator/sensors/compass", blank(COMPASS, t=t, seq=k, heading=1.0, valid=True))
            d.log_sample("platform/pose", blank(PLATFORM_POSE, t=t, seq=k, roll=0.1, pitch=-0.1))
        if k % 50 == 0:
            for i, role in enumerate(("simulator", "controller_proxy", "platform", "interface", "base")):
                h = blank(HEALTH[role], t=t, seq=k, period=0.01, tet_p50=1e-4 * (i + 1), tet_p99=2e-4 * (i + 1),
                          tet_max=5e-4 * (i + 1), cpu=0.01 * (i + 1), overruns=i)
                assert d.log_sample(f"{role}/health", h)
                sent["health"].append((role, h))
        if k == 100:
            d.log_sample("base/command", blank(COMMAND, t=t, seq=0, mode="auto", heading=math.radians(-90),
                                               depth=5.0, speed=1.0))
        if k % 4 == 3:
            d.flush(plots=(k % 20 == 19))
    close(d, rec)
    return path, sent, d


def test_rerun_verifies_the_recording(run):
    path, _, _ = run
    p = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "verified without error" in (p.stdout + p.stderr)


def test_expected_entities_and_blueprint(run):
    path, _, _ = run
    rb = read_rrd(path)
    assert rb.blueprints == 1                        # saved with the dashboard's blueprint
    want = {
        "world", "world/vehicle", "world/vehicle/hull", "world/vehicle/propeller", "world/trajectory",
        *(f"world/vehicle/fin_{i}" for i in range(1, 5)),
        "plots/depth/truth", "plots/depth/sensor", "plots/depth/setpoint",
        "plots/heading/truth", "plots/heading/compass", "plots/heading/setpoint",
        "plots/speed/water", "plots/speed/surge", "plots/speed/setpoint",
        "plots/attitude/roll", "plots/attitude/pitch", "plots/attitude/platform_roll",
        *(f"plots/fins/delta_{i}" for i in range(1, 5)), "plots/fins/cmd_rudder", "plots/fins/cmd_elevator",
        "plots/rpm/achieved", "plots/rpm/command",
        *(f"health/tet/{r}/{p}" for r in ("simulator", "base") for p in ("p50", "p99", "max")),
        "health/cpu/simulator", "health/cpu/platform", "health/overruns/base",
    }
    missing = want - rb.entity_paths
    assert not missing, missing
    assert {"world", "world/vehicle/hull"} <= rb.static_paths


def test_time_series_values_and_units(run):
    path, sent, _ = run
    rb = read_rrd(path)
    ts = np.array([s["t"] for s in sent["state"]])
    t, z = rb.scalars("plots/depth/truth")
    assert len(t) == 200                                       # every sample, none lost in batching
    assert np.allclose(t, ts, atol=1e-9)
    assert np.allclose(z, [s["z"] for s in sent["state"]])
    _, hdg = rb.scalars("plots/heading/truth")
    # degrees, starting in 0..360 (357.1) and running on through north (no 360 deg jump)
    assert np.allclose(hdg, [360.0 + math.degrees(s["psi"]) for s in sent["state"]])
    assert hdg[0] == pytest.approx(357.135, abs=1e-3) and hdg[-1] > 360.0
    _, cmp_ = rb.scalars("plots/heading/compass")
    assert np.allclose(cmp_, 360.0 + math.degrees(1.0))     # the same turn as the truth
    _, d4 = rb.scalars("plots/fins/delta_4")
    assert np.allclose(d4, math.degrees(0.3))
    _, rpm = rb.scalars("plots/rpm/achieved")
    assert np.allclose(rpm, 1200.0)
    _, cmd = rb.scalars("plots/rpm/command")
    assert np.allclose(cmd, 21.0 * 60) and len(cmd) == 20
    t_sp, sp = rb.scalars("plots/heading/setpoint")
    # drawn once when it came (t = 1 s, -90 deg as the turn nearest the heading), then held up to "now"
    assert np.allclose(sp, 270.0) and t_sp[0] == pytest.approx(1.0) and t_sp[-1] == pytest.approx(1.99)
    assert len(t_sp) >= 5
    # health: TET in ms, CPU in %
    t_h, p99 = rb.scalars("health/tet/platform/p99")
    assert np.allclose(p99, 2e-4 * 3 * 1e3) and len(p99) == 4
    _, cpu = rb.scalars("health/cpu/base")
    assert np.allclose(cpu, 5.0)


def test_vehicle_pose_and_fins(run):
    path, sent, d = run
    rb = read_rrd(path)
    t, tr, q = rb.transforms("world/vehicle")
    assert len(t) == 200
    assert np.allclose(tr, [[s["x"], s["y"], s["z"]] for s in sent["state"]], atol=1e-5)
    assert np.allclose(q, [[s["qx"], s["qy"], s["qz"], s["qw"]] for s in sent["state"]], atol=1e-6)
    # fin 2 (starboard, g = 90 deg) turned by delta_2 = -0.2 rad about its shaft
    t2, tr2, q2 = rb.transforms("world/vehicle/fin_2")
    half = -0.1
    axis = d.fins[1].axis
    assert np.allclose(q2[-1], [*(axis * math.sin(half)), math.cos(half)], atol=1e-6)
    assert np.allclose(tr2[-1], d.fins[1].origin, atol=1e-6)
    assert t2[0] == 0.0                                         # neutral from the start


def test_trajectory_is_one_continuous_path(run):
    path, sent, _ = run
    strips = read_rrd(path).strips("world/trajectory")
    assert len(strips) >= 40                                    # one segment per flush
    for (t_a, a), (t_b, b) in zip(strips, strips[1:]):
        assert np.allclose(a[-1], b[0])                         # each segment starts where the last ended
        assert t_b > t_a
    path_pts = np.concatenate([strips[0][1]] + [s[1][1:] for s in strips[1:]])
    assert np.allclose(path_pts, [[s["x"], s["y"], s["z"]] for s in sent["state"]], atol=1e-5)


def test_bad_samples_are_rejected_whole(tmp_path):
    d, rec = new_dash(tmp_path / "bad.rrd")
    good = state(1)
    assert d.log_sample("simulator/state", good)
    bad = dict(state(2), z="deep")
    assert not d.log_sample("simulator/state", bad)
    assert "'z'" in d.stats.last_error and "simulator/state" in d.stats.last_error
    missing = state(3)
    del missing["psi"]
    assert not d.log_sample("simulator/state", missing)
    assert "missing field 'psi'" in d.stats.last_error
    assert not d.log_sample("simulator/state", dict(state(4), t=float("inf")))
    assert not d.log_sample("simulator/state", dict(state(5), y=float("-inf")))
    assert "'y' = -inf is not finite" in d.stats.last_error
    assert not d.log_sample("simulator/state", dict(state(6), qw=0.0, qz=0.0))
    assert "quaternion" in d.stats.last_error
    assert not d.log_sample("simulator/state", "not a map")
    assert not d.log_sample("nobody/topic", {"t": 0.0})
    assert not d.log_sample("simulator/sensors/imu", {"t": 0.0})   # a declared topic with nothing to draw
    assert d.stats.rejected == 6 and d.stats.ignored == 2 and d.stats.samples == 1
    close(d, rec)
    rb = read_rrd(tmp_path / "bad.rrd")
    t, z = rb.scalars("plots/depth/truth")
    assert list(t) == [good["t"]] and list(z) == [good["z"]]   # nothing of the bad ones was drawn
    assert len(rb.transforms("world/vehicle")[0]) == 1


def test_a_resent_plan_is_drawn_once(tmp_path):
    d, rec = new_dash(tmp_path / "plan.rrd")
    plan = [blank(COMMAND, t=0.0, seq=0, mode="auto", depth=2.0, heading=0.0, speed=1.0),
            blank(COMMAND, t=30.0, seq=1, mode="auto", depth=5.0, heading=0.0, speed=1.0)]
    for _ in range(3):                                          # the base re-sends until delivered
        for c in plan:
            d.log_sample("base/command", c)
    d.flush()
    for k in range(5):
        d.log_sample("simulator/state", state(k, dt=10.0))    # t = 0, 10, 20, 30, 40
        d.flush()
    close(d, rec)
    t, v = read_rrd(tmp_path / "plan.rrd").scalars("plots/depth/setpoint")
    assert list(t) == [0.0, 0.0, 10.0, 20.0, 30.0, 30.0, 40.0]
    assert list(v) == [2.0, 2.0, 2.0, 2.0, 5.0, 5.0, 5.0]


def test_full_keys_and_max_rate(tmp_path):
    d, rec = new_dash(tmp_path / "rate.rrd", max_rate=10.0)
    for k in range(300):                                        # 3 s at 100 Hz
        d.log_sample("hil/pirajuba/simulator/state", state(k))
    close(d, rec)
    t, _ = read_rrd(tmp_path / "rate.rrd").scalars("plots/depth/truth")
    # 10 per second, and the run's last sample (drawn at the flush: the picture ends on the final state)
    assert len(t) == 31 and np.allclose(np.diff(t[:30]), 0.1) and t[-1] == pytest.approx(2.99)
    assert d.stats.decimated == 269


def test_events_failsafe_and_new_run(tmp_path):
    d, rec = new_dash(tmp_path / "ev.rrd")
    for k in range(30):
        d.log_sample("simulator/state", state(k, failsafe=10 <= k < 20))
        d.log_sample("simulator/sensors/analog", blank(ANALOG, t=k * 0.01, seq=k, leak=k >= 25))
        d.log_sample("simulator/sensors/dvl", blank(DVL, t=k * 0.01, seq=k, lock=k >= 5, vx=1.01))
    d.flush()
    for k in range(5):                                          # a second run: time starts again
        d.log_sample("simulator/state", state(k))
    close(d, rec)
    rb = read_rrd(tmp_path / "ev.rrd")
    ev = {text.split(":")[0]: t for t, text in rb.texts("events")}
    assert ev["failsafe engaged"] == pytest.approx(0.10)
    assert ev["failsafe released"] == pytest.approx(0.20)
    assert ev["simulation time went back from 0.290 s to 0.000 s"] == 0.0
    assert ev["LEAK ALARM"] == pytest.approx(0.25)
    assert len(ev) == 4
    t_dvl, vx = rb.scalars("plots/speed/dvl_vx")
    assert len(t_dvl) == 25 and t_dvl[0] == pytest.approx(0.05) and np.allclose(vx, 1.01)
    strips = rb.strips("world/trajectory")
    # the second run's strip starts at its own first point, not where the first run ended
    # sorted by time: the second run's (t = 0.04) first, then the first run's two 0.2 s segments
    assert [round(t, 2) for t, _ in strips] == [0.04, 0.19, 0.29]
    second = strips[0][1]
    assert len(second) == 5 and np.allclose(second[0], [0.0, 0.0, 0.0])
    first = np.vstack([strips[1][1], strips[2][1][1:]])
    assert len(first) == 30 and np.allclose(strips[1][1][-1], strips[2][1][0])


def test_export_writes_segments_by_time(tmp_path):
    """save_rrd (the recorder's export): few flushes, yet the trajectory comes in
    0.2 s segments so that a replay grows it smoothly; bad samples skipped."""
    from services.interface.dashboard import save_rrd

    items = [("simulator/state", state(k)) for k in range(500)]
    items.insert(10, ("simulator/state", {"t": 1.0}))
    st = save_rrd(items, tmp_path / "x.rrd", batch=1000)
    assert st.samples == 500 and st.rejected == 1 and st.flushes == 1
    rb = read_rrd(tmp_path / "x.rrd")
    strips = rb.strips("world/trajectory")
    assert len(strips) == 25
    assert np.allclose(np.diff([t for t, _ in strips]), 0.2, atol=1e-6)   # at 0.19, 0.39, ...
    assert len(rb.scalars("plots/depth/truth")[0]) == 500 and rb.blueprints == 1


def test_blueprint_has_the_views():
    b = bp.dashboard_blueprint(window_s=60)
    assert isinstance(b, rrb.Blueprint)

    def views(node):
        out = []
        for c in getattr(node, "contents", None) or []:
            out += views(c)
        if isinstance(node, rrb.View):
            out.append(node)
        return out

    vs = [v for part in b.root_container.contents for v in views(part)] if hasattr(b, "root_container") else []
    names = {str(v.name) for v in vs}
    origins = {str(v.origin) for v in vs}
    for o in (bp.WORLD, bp.VEHICLE, bp.DEPTH, bp.HEADING, bp.SPEED, bp.FINS, bp.RPM, bp.TET, bp.CPU):
        assert o in origins, (o, origins)
    assert any("TET" in n for n in names) and any("CPU" in n for n in names)


def _quat_matrix(x, y, z, w):
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_euler_quaternion_is_the_zyx_rotation():
    from services.interface.dashboard import euler_to_quaternion

    rng = np.random.default_rng(3)
    for phi, th, psi in rng.uniform(-1.5, 1.5, size=(20, 3)):
        Rx = np.array([[1, 0, 0], [0, math.cos(phi), -math.sin(phi)], [0, math.sin(phi), math.cos(phi)]])
        Ry = np.array([[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0, math.cos(th)]])
        Rz = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0], [0, 0, 1]])
        assert np.allclose(_quat_matrix(*euler_to_quaternion(phi, th, psi)), Rz @ Ry @ Rx)   # Fossen Eq. 2.18


def test_platform_plate_follows_the_pose(run):
    from services.interface.dashboard import euler_to_quaternion

    path, _, _ = run
    rb = read_rrd(path)
    t, tr, q = rb.transforms("platform/plate")
    assert len(t) == 20                                          # the pose samples, 10 Hz for 2 s
    assert np.allclose(q, euler_to_quaternion(0.1, -0.1, 0.0), atol=1e-6)
    assert {"platform", "platform/plate", "platform/plate/forward"} <= rb.entity_paths


def test_the_compass_series_is_named_magnetic(run):
    """The compass reads magnetic heading (declination, hard iron): its legend said
    "compass" beside the truth, as if the two measured the same thing."""
    path, _, _ = run
    _, names = read_rrd(path)._rows("plots/heading/compass", "SeriesLines:names")
    assert names == [["compass (magnetic)"]], names


def test_health_published_while_holding_after_the_run_is_not_drawn(tmp_path):
    """The simulator publishes health while it holds the final state after its run
    (holding = true): an idle loop's timing, drawn as if it were the run's."""
    d, rec = new_dash(tmp_path / "hold.rrd")
    for k, (cpu, hold) in enumerate([(0.30, None), (0.40, False), (0.01, True), (0.02, True)]):
        h = blank(HEALTH["simulator"], t=0.5 * k, seq=k, period=0.01, tet_p50=1e-4, tet_p99=2e-4,
                  tet_max=5e-4, cpu=cpu)
        h.pop("holding", None)
        if hold is not None:
            h["holding"] = hold
        assert d.log_sample("simulator/health", h) is (hold is not True)
    d.flush()
    close(d, rec)
    assert d.stats.holding == 2 and d.stats.rejected == 0
    t, cpu = read_rrd(tmp_path / "hold.rrd").scalars("health/cpu/simulator")
    assert np.allclose(t, [0.0, 0.5]) and np.allclose(cpu, [30.0, 40.0])
