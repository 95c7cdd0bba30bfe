"""What is derived from the dynamics outside the step takes the water and the free surface
on the dynamics' basis (model.surface_plane, model.water_motion):

- the analog node's fin hinge moments (sensors.Analog) take each fin's immersion against
  the local wave surface over the hull, as model.fin_efforts does, and the velocity
  relative to the water the dynamics use (the state's u_r, v_r, w_r);
- VehicleModel.propeller takes the water the dynamics take (near the surface the hull's
  average, deep the CB's);
- Environment(waves=...) puts a sea built beforehand on its own g (k = w^2 / g).

Deep and in still water the results are the former ones, bit for bit.

The vehicle is Pirajuba from the shipped TOML: fins on a + layout at x_f = -0.81 m,
span 0.054-0.169 m from the axis (fin 1 above it, fin 3 below), P_LHULL = 0.75 m.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from services.simulator import model as M
from services.simulator.environment import G0, Environment, Waves
from services.simulator.sensors import Context, SensorSuite
from services.simulator.vehicle import load_vehicle

DEG = math.pi / 180


@pytest.fixture(scope="module")
def vm():
    return M.VehicleModel(load_vehicle(None))


@pytest.fixture(scope="module")
def suite(vm):
    sc = {"sensors": {n: {"enabled": n == "analog"} for n in ("imu", "compass", "gps", "dvl", "depth", "analog")}}
    sc["sensors"]["analog"].update(adc_bits=24, latency_s=0.0)
    return SensorSuite(vm.vehicle, sc, 0, ideal=True)


def env_at(vm, envm, x, t=0.0):
    """The env the simulator role gives the dynamics for state ``x`` at ``t``: the hull
    declared as model.rk4_step does, then Environment.fill."""
    env = M.make_env()
    R = M.rotation_matrix(x[9:13])
    env[M.ENV.HULL_N], env[M.ENV.HULL_E], env[M.ENV.HULL_L] = R[0, 0], R[1, 0], vm.P[M.P_LHULL]
    return envm.fill(env, t, x[6:9])


def state(vm, x, env):
    return vm.state_dict(x, env)


def sensed(suite, s, envm, t=0.0):
    """The analog node's hinge moments (N m) at a state dict, straight from the model it
    turns into currents."""
    c = Context()
    c._r = None
    c.t, c.s, c.env = t, s, envm
    an = suite.by_name["analog"]
    return an.hinge_moments(c, np.array([s[f"delta_{i + 1}"] for i in range(4)])).copy()


def dynamics_hinge_moments(vm, suite, s, env, zpos, R):
    """M_h from model.fin_panel_normal_forces on a given immersion basis (zpos, R)."""
    an = suite.by_name["analog"]
    F, k_wb = an.fin_model
    n = np.zeros(4)
    fins = np.array([s[f"delta_{i + 1}"] for i in range(4)])
    M.fin_panel_normal_forces(s["u_r"], s["v_r"], s["w_r"], s["p"], s["q"], s["r"], zpos, R, fins, F, 4, k_wb,
                              env[M.ENV.RHO], n)
    return n * (an.arm * an.c_bar)  # as Analog.hinge_moments groups it


def surfaced(vm, depth, pitch=0.0, roll=0.0):
    x = vm.initial_state(depth=depth, speed=1.5, pitch=pitch, roll=roll)
    x[M.I_FIN:M.I_FIN + 4] = 10 * DEG
    return x


# -- 1. the analog node's hinge moments --------------------------------------
def test_a_fin_out_of_the_water_in_a_trough_carries_no_hinge_load(vm, suite):
    """0.3 m below the mean level fin 1 (0.05-0.17 m above the axis) is under water; in
    the trough of a 0.6 m, 8 s swell (100 m long: the plane is the local surface) the
    surface is at the CB and fin 1 is in the air: no load, as model.fin_force gives the
    dynamics; fin 3, below the axis, still loads.  (On the mean level fin 1 read 0.03 N m.)"""
    envm = Environment(waves=Waves.regular(0.6, 8.0, 0.0, phase=math.pi))  # eta = -0.3 m at t = 0, N = 0
    x = surfaced(vm, 0.3)
    env = env_at(vm, envm, x)
    assert env[M.ENV.ETA] == pytest.approx(-0.3, abs=2e-3)
    s = state(vm, x, env)
    m_h = sensed(suite, s, envm)
    assert m_h[0] == 0.0
    assert m_h[2] > 1e-2
    # the dynamics' own fin force on the local surface: fin 1 gives nothing
    R = M.rotation(*x[9:13])
    zs, Rs, _ = M.surface_plane(x[8], R, env, vm.P)
    assert M.fin_force(s["u_r"], s["v_r"], s["w_r"], s["p"], s["q"], s["r"], zs, Rs, x[M.I_FIN], vm.F, 0,
                       vm.F[0, M.FKINT], 0.0, env[M.ENV.RHO]) == (0.0, 0.0, 0.0, 0.0)
    assert m_h == pytest.approx(dynamics_hinge_moments(vm, suite, s, env, zs, Rs), rel=1e-12, abs=1e-15)
    # on the mean level (the former basis) fin 1 would carry a load
    assert dynamics_hinge_moments(vm, suite, s, env, x[8], R)[0] > 1e-2


def test_a_fin_under_a_crest_loads_its_servo(vm, suite):
    """Surfaced at the mean level fin 1 is in the air (test_fin_hinge); under the crest
    of the same swell the water covers it and it loads, as in the dynamics."""
    envm = Environment(waves=Waves.regular(0.6, 8.0, 0.0))  # eta = +0.3 m at t = 0, N = 0
    x = surfaced(vm, 0.0)
    env = env_at(vm, envm, x)
    s = state(vm, x, env)
    m_h = sensed(suite, s, envm)
    assert sensed(suite, s, Environment.from_config({}, 0))[0] == 0.0
    assert m_h[0] > 1e-2
    zs, Rs, _ = M.surface_plane(x[8], M.rotation(*x[9:13]), env, vm.P)
    assert m_h == pytest.approx(dynamics_hinge_moments(vm, suite, s, env, zs, Rs), rel=1e-12, abs=1e-15)


def test_pitched_in_a_slope_the_fins_take_the_plane_over_the_hull(vm, suite):
    """Awash, pitched 3 deg bow up and rolled 15 deg, in the slope of a 4 s wave (25 m long)
    travelling north at a quarter period (eta = 0 at the CB, slope -k a): the surface at the
    tail fins (0.81 m aft) is 6 cm off the mean level, and their immersion is the plane's,
    eta_h + slope . offset, the dynamics', not the mean level's."""
    envm = Environment(waves=Waves.regular(0.6, 4.0, 0.0, phase=-math.pi / 2))
    x = surfaced(vm, 0.02, pitch=3 * DEG, roll=15 * DEG)
    env = env_at(vm, envm, x)
    assert abs(env[M.ENV.ETA]) < 1e-9 and abs(env[M.ENV.ETA_N]) > 0.05
    s = state(vm, x, env)
    R = M.rotation(*x[9:13])
    zs, Rs, _ = M.surface_plane(x[8], R, env, vm.P)
    m_h = sensed(suite, s, envm)
    assert m_h == pytest.approx(dynamics_hinge_moments(vm, suite, s, env, zs, Rs), rel=1e-12, abs=1e-15)
    assert not np.allclose(m_h, dynamics_hinge_moments(vm, suite, s, env, x[8], R), rtol=1e-3)


def test_the_hinge_inflow_is_the_water_the_dynamics_take(vm, suite):
    """Near the surface in a wave shorter than the hull (2.2 m) the dynamics take the
    water's velocity averaged along the hull (model.water_motion), about 0.4 of the CB's:
    the hinge moments follow the state's relative velocity, that one."""
    envm = Environment(waves=Waves.regular(0.1, 1.2, 0.0, phase=0.3))
    x = surfaced(vm, 0.3)
    x[M.I_FIN:M.I_FIN + 4] = 0.0  # the load is the inflow's alone
    env = env_at(vm, envm, x)
    s = state(vm, x, env)
    R = M.rotation_matrix(x[9:13])
    ur, vr, wr = x[0:3] - R.T @ env[M.ENV.VN_H:M.ENV.VD_H + 1]
    assert (s["u_r"], s["v_r"], s["w_r"]) == pytest.approx((ur, vr, wr), rel=1e-12, abs=1e-15)
    assert abs(env[M.ENV.VD] - env[M.ENV.VD_H]) > 0.01
    zs, Rs, _ = M.surface_plane(x[8], M.rotation(*x[9:13]), env, vm.P)
    m_h = sensed(suite, s, envm)
    assert m_h[1] > 1e-4  # the wave's vertical velocity loads the elevator fins
    assert m_h == pytest.approx(dynamics_hinge_moments(vm, suite, s, env, zs, Rs), rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("depth, pitch, roll", [(0.0, 0.0, 0.0), (0.08, 12.0, -20.0), (0.3, -5.0, 30.0),
                                                (5.0, 3.0, 0.0)])
def test_still_water_hinge_moments_are_the_mean_level_ones_bit_for_bit(vm, suite, depth, pitch, roll):
    envm = Environment.from_config({"current": {"speed_m_s": 0.2, "direction_deg": 40.0}}, 0)
    x = surfaced(vm, depth, pitch * DEG, roll * DEG)
    env = env_at(vm, envm, x)
    s = state(vm, x, env)
    c = Context()
    c._r = None
    c.s = s
    R = c.r_nb.reshape(9)  # the former basis: the mean level, the sensor's R
    assert np.array_equal(sensed(suite, s, envm), dynamics_hinge_moments(vm, suite, s, env, s["z"], R))


def test_deep_in_waves_hinge_moments_are_the_still_water_ones_bit_for_bit(vm, suite):
    envm = Environment(waves=Waves.regular(2.0, 7.0, 0.4, phase=1.1))
    still = Environment.from_config({}, 0)
    for depth in (2.0, 20.0):
        x = surfaced(vm, depth, 8 * DEG, -10 * DEG)
        s = state(vm, x, env_at(vm, envm, x, 3.7))
        assert np.array_equal(sensed(suite, s, envm, 3.7), sensed(suite, s, still, 3.7))


# -- 2. VehicleModel.propeller -----------------------------------------------
def test_propeller_takes_the_water_the_dynamics_take(vm):
    """Near the surface in a wave shorter than the hull the thrust of ``propeller`` is the
    one of the dynamics and of the state topic (``outputs``): u_r against the hull's
    average water velocity, not the CB's."""
    envm = Environment(waves=Waves.regular(0.1, 1.2, 0.0, phase=2.0))
    x = vm.initial_state(depth=0.3, speed=1.2)
    env = env_at(vm, envm, x)
    assert abs(env[M.ENV.VN] - env[M.ENV.VN_H]) > 0.02
    Xp, Kp, T, Q = vm.propeller(x, env)
    out = vm.outputs(x, vm.command(prop_rps=x[M.I_PROP]), env)
    assert (T, Q) == pytest.approx((out[M.O_T], out[M.O_Q]), rel=1e-12)
    R = M.rotation_matrix(x[9:13])
    ur = x[0] - (R.T @ env[M.ENV.VN_H:M.ENV.VD_H + 1])[0]
    assert (Xp, Kp, T, Q) == pytest.approx(M.propeller_efforts(ur, x[M.I_PROP], vm.P, vm.kt, vm.kq, env[M.ENV.RHO]),
                                           rel=1e-12)
    ur_cb = x[0] - (R.T @ env[0:3])[0]
    assert abs(T - M.propeller_efforts(ur_cb, x[M.I_PROP], vm.P, vm.kt, vm.kq, env[M.ENV.RHO])[2]) > 1e-3 * abs(T)


def test_propeller_deep_is_the_cb_water_bit_for_bit(vm):
    envm = Environment(waves=Waves.regular(1.0, 3.0, 0.5), current_speed=0.3, current_dir=1.0)
    for depth in (3.0, 30.0):  # below P_REACH + the trough and the slope's reach
        x = vm.initial_state(depth=depth, speed=1.2, pitch=0.1)
        env = env_at(vm, envm, x, 1.3)
        R = M.rotation_matrix(x[9:13])
        ur = x[0] - (R.T @ env[0:3])[0]
        assert vm.propeller(x, env) == M.propeller_efforts(ur, x[M.I_PROP], vm.P, vm.kt, vm.kq, env[M.ENV.RHO])
    # an env of the 8-long layout: the CB's water, as before
    env8 = env[:8].copy()
    x = vm.initial_state(depth=0.2, speed=1.2)
    R = M.rotation_matrix(x[9:13])
    ur = x[0] - (R.T @ env8[0:3])[0]
    assert vm.propeller(x, env8) == M.propeller_efforts(ur, x[M.I_PROP], vm.P, vm.kt, vm.kq, env8[M.ENV.RHO])


# -- 3. a sea built beforehand takes the environment's g ----------------------
def test_a_regular_wave_takes_the_environments_g():
    """Waves.regular's default g is G0; the environment at -23.97 deg has gsw.grav,
    9.7889 m/s^2 (0.18 % less): in it the wave's k is w^2 / g of the environment, so the
    elevation 50 m down the wave's path is the environment's dispersion's."""
    w0 = Waves.regular(0.5, 6.0, 0.3, phase=0.2)
    e = Environment(waves=w0)
    assert e.g != G0 and abs(e.g / G0 - 1) > 1e-3
    om = 2 * math.pi / 6.0
    k = om**2 / e.g
    assert e.waves.g == e.g
    assert e.waves.k[0] == pytest.approx(k, rel=1e-15)
    assert (e.waves.kn[0], e.waves.ke[0]) == pytest.approx((k * math.cos(0.3), k * math.sin(0.3)), rel=1e-15)
    n, east, t = 50.0 * math.cos(0.3), 50.0 * math.sin(0.3), 1.7
    assert e.surface_elevation(t, n, east) == pytest.approx(0.25 * math.cos(om * t - k * 50.0 + 0.2), abs=1e-12)
    env = e.fill(M.make_env(), t, (n, east, 2.0))  # the kinematics too: u_h = a w e^(-k d) cos th
    th = om * t - k * 50.0 + 0.2
    assert math.hypot(env[0], env[1]) == pytest.approx(0.25 * om * math.exp(-2.0 * k) * abs(math.cos(th)), rel=1e-9)
    # the caller's wave is left as it was built
    assert w0.g == G0 and w0.k[0] == pytest.approx(om**2 / G0, rel=1e-15)


def test_a_sea_built_with_the_environments_g_is_used_as_given():
    e0 = Environment()
    w = Waves.regular(0.5, 6.0, 0.0, g=e0.g)
    e = Environment(waves=w)
    assert e.waves is w
    e1 = Environment(waves=Waves.regular(0.5, 6.0, 0.0, g=9.80665), g=9.80665)
    assert e1.waves.k[0] == (2 * math.pi / 6.0) ** 2 / 9.80665
