"""The platform role in lockstep, a real process: it takes the simulator's state from its
batches (KEY/@batch) and sends its poses in batches of its own, every one of them, the
last ones too while it idles (not only when it exits); with tilt coordination on, each
state is cued with the surge specific force of its own step's IMU sample, not the newest
of the batch (before, all of a batch's states took its newest), so the poses are exactly
what the cueing gives state by state."""
from __future__ import annotations

import math
import signal

import pytest

from tests.conftest import wait_until

pytestmark = pytest.mark.integration

N = 400                     # states at 100 Hz: 4 s of simulation, poses at the platform's 50 Hz


def _state(k: int) -> dict:
    from protocols import topics
    s = {f.name: {"float": 0.0, "int": 0, "bool": False, "str": ""}[f.kind] for f in topics.STATE.fields
         if f.name not in ("t", "seq")}
    # a vehicle pitching and rolling slowly, diving a little
    s.update(k=k, qw=1.0, phi=0.2 * math.sin(0.01 * k), theta=0.1 * math.sin(0.02 * k), psi=0.3, z=2.0 + 0.001 * k)
    return s


def _imu(k: int) -> dict:
    return dict(ax=(0.0 if k < N // 2 else 1.5) + 0.2 * math.sin(0.05 * k), ay=0.0, az=-9.81, gx=0.0, gy=0.0,
                gz=0.0, valid=True)


def _expected():
    """The poses the cueing gives for these states, each with its own step's fx."""
    from services.base.deploy import DEFAULT_CONFIG, load_deploy
    from services.platform.cueing import MotionCueing, Washout
    from services.platform.role import PoseSchedule, settings

    lim, wo, rate = settings(load_deploy(DEFAULT_CONFIG))
    cue = MotionCueing(lim, Washout(**{**wo.__dict__, "tilt": True}))
    sched = PoseSchedule(rate)
    out, last_t = [], None
    for k in range(N):
        t = 0.01 * k
        s = _state(k)
        pose = cue.step(0.0 if last_t is None else t - last_t, s["phi"], s["theta"], s["psi"], s["z"], _imu(k)["ax"])
        last_t = t
        if sched.due(t):
            out.append((t, pose))
    return out


def test_platform_in_lockstep_takes_and_sends_batches_and_cues_each_state_with_its_own_imu(spawn, mesh, tmp_path):
    from protocols import topics
    from services.runtime.node import Node

    m = mesh(["platform", "simulator"])
    plat = spawn.python(["-m", "services.platform", "--clock", "lockstep", "--tilt", "--log-level", "INFO"],
                        env=m.env("platform"))
    node = Node("simulator", zenoh=m.options("simulator"))
    try:
        assert node.wait_for(["platform"], 60), plat.log()
        poses = node.subscribe(topics.PLATFORM_POSE, maxlen=10000, batched=True)
        st = node.publisher(topics.STATE, block=True, batch=0.02)
        imu = node.publisher(topics.IMU, block=True)
        assert wait_until(lambda: st._batching and imu.matching, 30), "the platform's subscriptions never came"
        for k in range(N):
            # the IMU sample first: here each state's own sample is always there when its batch is
            # taken (behind the simulator, the sample of a batch's last state can still be on its way:
            # that state is cued with the one before)
            imu.put(_imu(k), 0.01 * k)
            st.put(_state(k), 0.01 * k)
        st.flush()
        want = _expected()
        # every pose, while the platform idles after the last state (its last batch is not held back)
        assert wait_until(lambda: poses.pending() >= len(want), 20), (poses.pending(), len(want), plat.log()[-2000:])
        got = poses.drain()
        assert plat.poll() is None, plat.log()
        assert [round(p["t"], 6) for p in got] == [round(t, 6) for t, _ in want]
        for p, (t, w) in zip(got, want):
            for f in ("roll", "pitch", "yaw", "heave"):
                assert p[f] == pytest.approx(w[f], abs=1e-12), (t, f, p[f], w[f])
        assert poses.gaps == poses.rejected == 0
    finally:
        node.close()
        plat.send_signal(signal.SIGTERM)
        plat.wait(20)
