"""Equations of motion (paper Eqs. 1-3, 9), kinematics and integration."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import eig

from services.simulator.model import (I_FIN, I_PROP, VehicleModel, euler_from_quat, make_env,
                                      quat_from_euler)
from services.simulator.vehicle import load_vehicle

from vehicle_util import variant

DT = 0.01


@pytest.fixture(scope="module")
def pirajuba():
    return VehicleModel(load_vehicle())


def kinetic_energy(model, x):
    nu = x[0:6]
    return 0.5 * nu @ model.mass_matrix @ nu


@pytest.mark.parametrize("products", [False, True])
def test_inertial_efforts_do_no_work(products):
    """Unforced, undamped: rigid-body + added-mass inertial efforts conserve T = 1/2 nu' M nu."""
    kw = {}
    if products:
        # CG offset in all three axes and products of inertia
        kw = dict(mass__cg=[0.80, 0.01, 0.02], mass__Ixy=0.05, mass__Ixz=-0.3, mass__Iyz=0.02)
    model = VehicleModel(variant(**kw), hydrodynamics=False, hydrostatics=False, propeller=False,
                         actuators=False)
    x = model.initial_state(depth=50.0)
    x[0:6] = [1.0, 0.3, -0.2, 0.4, 0.15, -0.25]
    T0 = kinetic_energy(model, x)
    env = make_env()
    for _ in range(2000):  # 20 s
        model.step(x, model.command(), DT, env)
    assert np.all(np.isfinite(x))
    assert abs(kinetic_energy(model, x) - T0) / T0 < 1e-6
    # the motion is not trivial: the velocities changed
    assert np.linalg.norm(x[0:6] - [1.0, 0.3, -0.2, 0.4, 0.15, -0.25]) > 0.05


def test_energy_changes_when_damped(pirajuba):
    """Control for the test above: with hydrodynamic damping, energy is dissipated."""
    model = VehicleModel(load_vehicle(), hydrostatics=False, propeller=False, actuators=False)
    x = model.initial_state(depth=50.0)
    x[0:6] = [1.0, 0.3, -0.2, 0.4, 0.15, -0.25]
    T0 = kinetic_energy(model, x)
    for _ in range(500):
        model.step(x, model.command(), DT, make_env())
    assert kinetic_energy(model, x) < 0.9 * T0


def test_neutral_vehicle_at_rest_stays_at_rest():
    model0 = VehicleModel(load_vehicle())
    rho_vol = model0.d.rho * model0.d.volume
    x_cb = model0.d.extra["x_cb_from_nose"]
    model = VehicleModel(variant(mass__mass=rho_vol, mass__cg=[x_cb, 0.0, 0.012]))
    x = model.initial_state(depth=20.0, north=3.0, east=-2.0, heading=1.0)
    x0 = x.copy()
    env = make_env(model.d.rho, g=model.d.extra.get("g", 9.80665))
    # buoyancy uses the same g and rho as the weight: exactly neutral
    for _ in range(6000):
        model.step(x, model.command(), DT, env)
    assert np.max(np.abs(x[0:6])) < 1e-9
    assert np.max(np.abs(x - x0)) < 1e-8


def test_buoyant_vehicle_rises_and_floats(pirajuba):
    """The free surface: a positively buoyant vehicle rises and floats with its
    top out of the water, it does not fly out."""
    x = pirajuba.initial_state(depth=3.0)
    env = make_env()
    zs = []
    for k in range(30000):  # 300 s
        pirajuba.step(x, pirajuba.command(), DT, env)
        if k % 100 == 0:
            zs.append(x[8])
    r = pirajuba.vehicle.hull.diameter / 2
    assert min(zs) > -r  # never above the surface by more than its radius
    assert abs(x[8]) < r and x[8] > 0  # floats with the axis below the surface
    assert np.max(np.abs(x[0:6])) < 0.05  # and comes (nearly) to rest


def _predicted_periods(model):
    """Small roll and pitch oscillation periods from the generalized mass matrix and the
    hydrostatic stiffness C44 = W z_G, C55 = W z_G (B = W, CB at the origin)."""
    W = model.d.m * 9.80665
    zg = model.d.r_g[2]
    C = np.zeros((6, 6))
    C[3, 3] = W * zg - 0.0
    C[4, 4] = W * zg
    # only roll-sway and pitch-surge-heave couple through M; solve the generalized problem
    idx = [0, 1, 2, 3, 4, 5]
    Mm = model.mass_matrix[np.ix_(idx, idx)]
    w2, _ = eig(C, Mm)
    w = np.sqrt(np.sort(np.real(w2[np.real(w2) > 1e-9])))
    return 2 * math.pi / w  # pitch and roll


def _zero_crossing_period(t, y):
    s = np.sign(y)
    idx = np.nonzero(np.diff(s) != 0)[0]
    tc = t[idx] - y[idx] * (t[idx + 1] - t[idx]) / (y[idx + 1] - y[idx])
    return 2 * np.mean(np.diff(tc))


@pytest.mark.parametrize("axis", ["roll", "pitch"])
def test_small_restoring_oscillation_period(axis):
    model0 = VehicleModel(load_vehicle())
    neutral = variant(mass__mass=model0.d.rho * model0.d.volume)
    model = VehicleModel(neutral, hydrodynamics=False, propeller=False, actuators=False)
    periods = _predicted_periods(model)
    x = model.initial_state(depth=50.0, roll=math.radians(3) if axis == "roll" else 0.0,
                            pitch=math.radians(3) if axis == "pitch" else 0.0)
    ts, ys = [], []
    for k in range(4000):
        phi, theta, _ = euler_from_quat(*x[9:13])
        ts.append(k * DT)
        ys.append(phi if axis == "roll" else theta)
        model.step(x, model.command(), DT, make_env(model.d.rho))
    T = _zero_crossing_period(np.array(ts), np.array(ys))
    # the roll period is the longer one here?  pick the prediction nearest each
    expected = min(periods, key=lambda p: abs(p - T))
    assert abs(T - expected) / expected < 0.01
    # the two predictions differ (roll and pitch inertias differ): the match is specific
    assert max(periods) / min(periods) > 2
    if axis == "roll":
        assert expected == pytest.approx(min(periods))
    else:
        assert expected == pytest.approx(max(periods))


def test_mirror_maneuvers_exact_without_propeller_torque():
    """+delta and -delta give mirror images (exactly, when nothing breaks the symmetry:
    here the propeller's residual torque is removed)."""
    v = variant(propeller__kind="polynomial", propeller__kt=[0.36, -0.25, -0.19, 0.064], propeller__kq=[0.0],
                propeller__pitch_ratio=None, propeller__area_ratio=None, propeller__blades=None)
    model = VehicleModel(v)
    env = make_env()
    out = []
    for s in (+1, -1):
        x = model.initial_state(depth=20.0, speed=1.0)
        cmd = model.command(delta_r=s * math.radians(12), prop_rps=x[I_PROP])
        traj, _ = model.simulate(x, np.tile(cmd, (3000, 1)), DT, env, every=10)
        out.append(traj)
    a, b = out
    assert np.max(np.abs(a[:, 6] - b[:, 6])) < 1e-9  # north equal
    assert np.max(np.abs(a[:, 7] + b[:, 7])) < 1e-9  # east mirrored
    assert np.max(np.abs(a[:, 8] - b[:, 8])) < 1e-9  # depth equal
    assert np.max(np.abs(a[:, 5] + b[:, 5])) < 1e-9  # yaw rate mirrored
    assert np.max(np.abs(a[:, 7])) > 3.0  # it did turn


def test_mirror_maneuvers_pirajuba(pirajuba):
    from services.simulator.maneuvers import run_turning

    p, _ = run_turning(pirajuba, 10.0)
    s, _ = run_turning(pirajuba, -10.0)
    assert p["direction"] != s["direction"]
    for k in ("radius_m", "tactical_diameter_m", "advance_m", "transfer_m"):
        assert s[k] == pytest.approx(p[k], rel=0.03)


def test_rk4_converges_at_fourth_order(pirajuba):
    model = pirajuba
    env = make_env()
    x0 = model.initial_state(depth=20.0, speed=1.0)
    x0[0:6] += [0.0, 0.05, 0.03, 0.1, 0.02, -0.05]
    cmd = model.command(delta_r=math.radians(2), delta_e=math.radians(1), prop_rps=x0[I_PROP] * 1.2)
    T = 4.0

    def f(t, y):
        return model.deriv(y, cmd, env)

    ref = solve_ivp(f, (0, T), x0, method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    errs = []
    for dt in (0.02, 0.01, 0.005):
        x = x0.copy()
        for _ in range(int(round(T / dt))):
            model.step(x, cmd, dt, env)
        errs.append(np.max(np.abs(x[:9] - ref[:9])))
    r1, r2 = errs[0] / errs[1], errs[1] / errs[2]
    assert 12 < r1 < 20 and 12 < r2 < 20, errs
    assert errs[2] < 1e-9


def test_straight_run_settles_where_thrust_equals_drag():
    # neutrally buoyant, so that the run stays level and no weight component acts along x
    model0 = VehicleModel(load_vehicle())
    model = VehicleModel(variant(mass__mass=model0.d.rho * model0.d.volume,
                                 mass__cg=[model0.d.extra["x_cb_from_nose"], 0.0, 0.012]))
    env = make_env()
    n = model.cruise_rps(1.0)
    x = model.initial_state(depth=50.0, speed=0.4, prop_rps=n)
    cmd = model.command(prop_rps=n)
    for _ in range(6000):
        model.step(x, cmd, DT, env)
    assert x[0] == pytest.approx(1.0, rel=0.02)
    Xp, _, T, _ = model.propeller(x, env)
    # axial balance: effective thrust (1 - t) T against the hydrodynamic axial force
    from services.simulator import model as M

    R = M.rotation(*x[9:13])
    frac = np.ones(M.W_FRAC + model.st.shape[0])
    Xb = M.body_hydrodynamic_efforts(*x[0:6], model.P, model.st, model.d.rho, frac)[0]
    Xf = M.fin_efforts(*x[0:6], x[8], R, x, model.F, 4, model.d.rho)[0]
    assert Xp > 1.0
    assert Xp == pytest.approx(-(Xb + Xf), rel=0.01)
    assert abs(model.deriv(x, cmd, env)[0]) < 1e-4


def test_kinematics_finite_through_vertical():
    # CG at the origin, no added-mass coupling: a pure rotation about a principal axis is a free motion
    x_cb = VehicleModel(load_vehicle()).d.extra["x_cb_from_nose"]
    model = VehicleModel(variant(mass__cg=[x_cb, 0.0, 0.0]), hydrodynamics=False, hydrostatics=False,
                         propeller=False, actuators=False, added_mass=False)
    x = model.initial_state(depth=50.0, pitch=math.radians(80))
    x[4] = 0.5  # a pure pitch rate: theta(t) = 80 deg + 0.5 t, through +90 deg
    for _ in range(100):
        model.step(x, model.command(), DT, make_env())
    assert np.all(np.isfinite(x))
    expected = quat_from_euler(0.0, math.radians(80) + 0.5, 0.0)  # 108.6 deg, past the vertical
    assert min(np.max(np.abs(x[9:13] - expected)), np.max(np.abs(x[9:13] + expected))) < 1e-9
    assert abs(np.linalg.norm(x[9:13]) - 1) < 1e-12
    d = model.state_dict(x, make_env())
    assert all(math.isfinite(v) for v in d.values())


def test_uniform_current_is_galilean(pirajuba):
    """A constant current enters only through the relative velocity: the motion
    with it is the motion without it, carried along by the current."""
    model = pirajuba
    c = np.array([0.3, -0.2, 0.0])
    res = []
    for cur in (np.zeros(3), c):
        env = make_env(current_ned=cur)
        x = model.initial_state(depth=20.0, speed=1.0)
        x[0:3] += model.state_dict(x, env)["u"] * 0  # velocities are over ground
        # start with the same velocity relative to the water
        from services.simulator.model import rotation_matrix

        x[0:3] += rotation_matrix(x[9:13]).T @ cur
        cmd = model.command(delta_r=math.radians(8), prop_rps=x[I_PROP])
        traj, _ = model.simulate(x, np.tile(cmd, (2000, 1)), DT, env, every=100)
        res.append(traj)
    t = np.arange(res[0].shape[0]) * 100 * DT
    shift = res[1][:, 6:9] - res[0][:, 6:9]
    assert np.max(np.abs(shift - np.outer(t, c))) < 1e-6
    assert np.max(np.abs(res[1][:, 9:13] - res[0][:, 9:13])) < 1e-8


def test_actuators_saturate_and_mix(pirajuba):
    model = pirajuba
    env = make_env()
    x = model.initial_state(depth=20.0, speed=1.0)
    cmd = model.command(delta_r=math.radians(80), prop_rps=1e4)
    rates = []
    for _ in range(300):
        prev = x[I_FIN:I_FIN + 4].copy()
        model.step(x, cmd, DT, env)
        rates.append(np.max(np.abs(x[I_FIN:I_FIN + 4] - prev)) / DT)
    fins = model.vehicle.fins
    assert max(rates) <= fins.max_rate * 1.0001
    assert max(rates) > 0.9 * fins.max_rate  # the rate limit was reached
    # '+' layout: top and bottom fins carry the rudder with opposite signs, at the stop
    assert x[I_FIN + 0] == pytest.approx(fins.max_angle)
    assert x[I_FIN + 2] == pytest.approx(-fins.max_angle)
    assert abs(x[I_FIN + 1]) < 1e-9 and abs(x[I_FIN + 3]) < 1e-9
    # the motor: speed limit (or power limit, whichever is lower)
    assert x[I_PROP] <= model.vehicle.motor.max_rpm / 60 + 1e-9
    a = model.actuator_dict(x, cmd)
    assert a["motor_power"] <= model.vehicle.motor.max_power * 1.05


def test_the_power_limit_holds_the_shaft_at_its_rating_and_more_throttle_is_never_slower(pirajuba):
    """Past P_max the motor turns at the speed whose shaft power 2 pi n Q is P_max at the
    present u_r: at steady full throttle the shaft takes 150 W, and the steady speed rises
    with the command up to it.  (A single cube-root cut at the command's advance ratio
    gave 113.5 W and 2.97 m/s at full throttle, where 22.2 rev/s gave 3.26 m/s.)"""
    model, env = pirajuba, make_env()
    pmax = model.vehicle.motor.max_power
    steady = []
    for n_cmd in (21.0, 22.0, 23.0, 25.0):
        x = model.initial_state(depth=20.0, speed=2.5)
        cmd = model.command(prop_rps=n_cmd)
        _, x = model.simulate(x, np.tile(cmd, (6000, 1)), DT, env, every=6000)
        steady.append((x[0], model.actuator_dict(x, cmd, env)["motor_power"]))
    speeds = [u for u, _ in steady]
    assert all(b >= a - 1e-9 for a, b in zip(speeds, speeds[1:]))      # never slower for more
    assert steady[-1][1] == pytest.approx(pmax, rel=1e-3)               # at the rating, not below
    assert steady[-1][0] > 3.2
    assert steady[0][1] < pmax                                          # 21 rev/s: within it
    # the limited speed's shaft power is P_max, at rest (J = 0), under way, astern
    from services.simulator.model import motor_limit, shaft_power

    for ur, n_cmd in ((0.0, 25.0), (0.0, -25.0), (1.0, 25.0), (3.0, 25.0), (-1.0, -25.0)):
        n = motor_limit(n_cmd, ur, 0.0, model.P, model.kq, 1025.0)
        assert math.copysign(1.0, n) == math.copysign(1.0, n_cmd) and abs(n) < 25.0
        assert shaft_power(abs(n), ur, model.P, model.kq, 1025.0)[0] == pytest.approx(pmax, rel=1e-9)
    assert motor_limit(10.0, 1.0, 0.0, model.P, model.kq, 1025.0) == 10.0   # within it: as commanded


def test_cruise_speed_is_through_the_water(pirajuba):
    """cruise_rps(speed, env) is the propeller speed for ``speed`` through the water, whatever
    current the env holds (it took the speed over ground: 3.41 1/s, the still water's for
    0.5 m/s, in a 0.5 m/s current from astern)."""
    still = pirajuba.cruise_rps(1.0)
    assert pirajuba.cruise_rps(1.0, make_env(current_ned=(0.5, 0.0, 0.0))) == pytest.approx(still, rel=1e-5)
    assert pirajuba.cruise_rps(1.0, make_env(current_ned=(0.0, -0.4, 0.1))) == pytest.approx(still, rel=1e-5)


def test_motor_first_order(pirajuba):
    model = pirajuba
    x = model.initial_state(depth=20.0)
    n_cmd = 5.0
    tau = model.vehicle.motor.time_constant
    for _ in range(int(round(tau / DT))):
        model.step(x, model.command(prop_rps=n_cmd), DT, make_env())
    assert x[I_PROP] == pytest.approx(n_cmd * (1 - math.exp(-1)), rel=0.01)


def test_x_layout_mixing():
    model = VehicleModel(variant(fins__layout="x"))
    x = model.initial_state(depth=20.0, speed=1.0)
    cmd = model.command(delta_r=math.radians(10), prop_rps=x[I_PROP])
    for _ in range(200):
        model.step(x, cmd, DT, make_env())
    fins = x[I_FIN:I_FIN + 4]
    # every fin of an 'x' tail takes part in the rudder, and the de-mixing recovers it
    assert np.all(np.abs(fins) > math.radians(5))
    dr, de, da = model.demix(fins)
    assert dr == pytest.approx(math.radians(10), abs=1e-6)
    assert abs(de) < 1e-6 and abs(da) < 1e-6


def test_state_dict_matches_topic(pirajuba):
    from protocols.topics import STATE

    env = make_env()
    x = pirajuba.initial_state(depth=5.0, speed=1.0, heading=0.3)
    d = pirajuba.state_dict(x, env)
    d.update(t=0.0, seq=0, k=0, failsafe=False)
    STATE.validate(d)  # raises on a missing or extra field
    assert d["psi"] == pytest.approx(0.3)
    assert d["z"] == 5.0


def test_specific_force_at_rest_is_minus_gravity():
    model0 = VehicleModel(load_vehicle())
    model = VehicleModel(variant(mass__mass=model0.d.rho * model0.d.volume))
    x = model.initial_state(depth=30.0)
    f = model.specific_force(x, model.command(), make_env(model.d.rho))
    assert f == pytest.approx((0.0, 0.0, -9.80665), abs=1e-6)


def test_fin_immersed_fraction_is_the_share_of_the_span_below_the_surface():
    from services.simulator import model as M

    f = M.fin_immersed_fraction
    assert f(1.0, 1.0, 0.05, 0.17) == 1.0 and f(-1.0, 1.0, 0.05, 0.17) == 0.0
    # span pointing up (dz/ds = -1) with the axis 0.11 m deep: root at 0.06, tip at -0.06 m
    assert f(0.11, -1.0, 0.05, 0.17) == pytest.approx(0.5)
    assert f(0.08, -1.0, 0.05, 0.17) == pytest.approx(0.03 / 0.12)
    # a fin of no span is in or out at its centre (the former step)
    assert f(0.01, -1.0, 0.1, 0.1) == 0.0 and f(0.2, -1.0, 0.1, 0.1) == 1.0


def test_fin_forces_are_continuous_as_a_fin_pierces_the_surface(pirajuba):
    from services.simulator import model as M

    model = pirajuba
    x = model.initial_state(depth=5.0, speed=1.5, prop_rps=0.0)
    x[M.I_FIN:M.I_FIN + 4] = np.deg2rad(10.0)          # every fin deflected: forces from all four
    # rolled 20 deg, so that no fin's span is level (a level fin of no thickness is wholly
    # in or out: it enters at once, rightly)
    x[9:13] = quat_from_euler(np.deg2rad(20.0), 0.0, 0.0)
    R = M.rotation(*x[9:13])
    depths = np.arange(-0.30, 0.40, 0.001)
    E = np.array([M.fin_efforts(*x[0:6], z, R, x, model.F, 4, model.d.rho) for z in depths])
    size = np.linalg.norm(E, axis=1)
    assert size[0] == 0.0                                   # every fin out of the water
    assert np.allclose(E[depths > 0.2], E[-1]) and size[-1] > 1.0   # every fin under
    # no jump: within 1 mm the fin efforts change by at most a few % of their largest
    step = np.linalg.norm(np.diff(E, axis=0), axis=1)
    assert np.max(step) < 0.03 * np.max(size)
    # the fins enter one after another, the lowest first: at z = -0.12 m only the bottom
    # fin (gamma = 180 deg) is wetted, and it alone makes the efforts
    bottom = [i for i in range(4) if abs(model.F[i, M.FGAM] - math.pi) < 1e-9]
    top = [i for i in range(4) if abs(model.F[i, M.FGAM]) < 1e-9]
    assert len(bottom) == len(top) == 1

    def alone(i, z):
        return np.array(M.fin_efforts(*x[0:6], z, R, x, model.F[i:i + 1], 1, model.d.rho))
    e = np.array(M.fin_efforts(*x[0:6], -0.12, R, x, model.F, 4, model.d.rho))
    assert np.linalg.norm(alone(bottom[0], -0.12)) > 0.5
    assert np.allclose(e, alone(bottom[0], -0.12))
    assert not np.any(alone(top[0], -0.12))
    # its tip enters where it reaches the surface: z + r_tip cos(roll) = 0
    first_in = depths[np.argmax(size > 0)]
    assert first_in == pytest.approx(-model.F[bottom[0], M.FTIP] * math.cos(np.deg2rad(20.0)), abs=0.0015)


def test_a_pitched_vehicle_wets_its_fins_at_their_own_depth(pirajuba):
    from services.simulator import model as M

    model = pirajuba
    theta = np.deg2rad(10.0)                               # bow up: the fins, aft, sit deeper
    x = model.initial_state(depth=5.0, speed=1.5, prop_rps=0.0)
    x[M.I_FIN:M.I_FIN + 4] = np.deg2rad(10.0)
    x[9:13] = quat_from_euler(0.0, theta, 0.0)
    R = M.rotation(*x[9:13])
    depths = np.arange(-0.40, 0.30, 0.0005)
    size = np.array([np.linalg.norm(M.fin_efforts(*x[0:6], z, R, x, model.F, 4, model.d.rho)) for z in depths])
    i = int(np.argmin(np.abs(model.F[:, M.FGAM] - math.pi)))            # the bottom fin
    xf, r_tip = model.F[i, M.FX], model.F[i, M.FTIP]
    assert xf < 0
    # its tip at depth z - sin(theta) xf + cos(theta) r_tip: first wetted where that is 0
    expected = math.sin(theta) * xf - math.cos(theta) * r_tip
    assert depths[np.argmax(size > 0)] == pytest.approx(expected, abs=0.001)
