"""The ocean model (paper §4.2): equation of state, current, waves, free surface."""
from __future__ import annotations

import math

import numpy as np
import pytest

from services.simulator.environment import (ConfigError, Environment, jonswap, kinematic_viscosity,
                                            pierson_moskowitz, spreading)


def env_of(**kw):
    return Environment.from_config(kw, seed=kw.pop("seed", 0) if "seed" in kw else 0)


# --- equation of state against published check values -----------------------
@pytest.mark.parametrize("sp, t, p_dbar, rho_ref, tol", [
    # UNESCO (1981) EOS-80 check values, Millero & Poisson / Fofonoff & Millard (1983) Table:
    (0.0, 5.0, 0.0, 999.96675, 0.005),
    (35.0, 5.0, 0.0, 1027.67547, 0.005),
    (35.0, 25.0, 0.0, 1023.34306, 0.005),
    # at 10 000 dbar TEOS-10 and EOS-80 differ by ~0.02 kg/m^3 (IOC et al. 2010, Fig. A.5.1)
    (35.0, 25.0, 10000.0, 1062.53817, 0.05),
])
def test_density_matches_published_eos_values(sp, t, p_dbar, rho_ref, tol):
    e = Environment.from_config({"latitude_deg": 30.0, "seabed_depth_m": 9800.0,
                                 "water": {"temperature_c": t, "salinity_psu": sp}}, 0)
    depth = e.water_column.depth_from_pressure(p_dbar * 1e4 + e.water_column.p_atm)
    w = e.water(depth)
    assert w["pressure"] == pytest.approx(p_dbar * 1e4 + 101325.0, abs=50.0)
    assert w["rho"] == pytest.approx(rho_ref, abs=tol)


def test_pressure_depth_matches_unesco_check_value():
    """Fofonoff & Millard (1983), UNESCO tech. paper 44: 10 000 dbar at 30 deg latitude in the
    standard ocean (S = 35, T = 0 C) is 9712.653 m deep."""
    e = Environment.from_config({"latitude_deg": 30.0, "seabed_depth_m": 9800.0,
                                 "water": {"temperature_c": 0.0, "salinity_psu": 35.0}}, 0)
    d = e.water_column.depth_from_pressure(1e8 + 101325.0)
    assert d == pytest.approx(9712.653, abs=1.0)
    # and near the surface the pressure is the hydrostatic rho g z
    w = e.water(10.0)
    assert (w["pressure"] - 101325.0) == pytest.approx(1028.1 * e.g * 10.0, rel=1e-3)


@pytest.mark.parametrize("t, s, d", [(10.0, 35.0, 0.0), (25.0, 36.0, 100.0), (5.0, 34.0, 1000.0)])
def test_sound_speed_matches_mackenzie(t, s, d):
    """Mackenzie (1981) nine-term equation, standard error 0.07 m/s."""
    e = Environment.from_config({"water": {"temperature_c": t, "salinity_psu": s}, "seabed_depth_m": 1100.0}, 0)
    c_ref = (1448.96 + 4.591 * t - 5.304e-2 * t**2 + 2.374e-4 * t**3 + 1.340 * (s - 35) + 1.630e-2 * d
             + 1.675e-7 * d**2 - 1.025e-2 * t * (s - 35) - 7.139e-13 * t * d**3)
    assert e.water(d)["sound_speed"] == pytest.approx(c_ref, abs=0.5)


def test_kinematic_viscosity_matches_ittc_2011():
    """ITTC 7.5-02-01-03 (2011) tables at 15 C: fresh water 1.1386e-6, sea water
    (35.16 g/kg) 1.1892e-6 m^2/s."""
    assert kinematic_viscosity(15.0, 0.0, 999.10) == pytest.approx(1.1386e-6, rel=5e-3)
    assert kinematic_viscosity(15.0, 35.16504, 1026.02) == pytest.approx(1.1892e-6, rel=5e-3)
    e = Environment.from_config({"water": {"temperature_c": 15.0, "salinity_psu": 35.0}}, 0)
    assert e.water(0.0)["nu"] == pytest.approx(1.1892e-6, rel=5e-3)


def test_profile_interpolates_and_density_increases_with_depth():
    e = Environment.from_config({"water": {"profile": [[0, 26.0, 35.0], [50, 14.0, 35.5]]},
                                 "seabed_depth_m": 60.0}, 0)
    w0, w25, w50 = e.water(0.0), e.water(25.0), e.water(50.0)
    assert w25["temperature"] == pytest.approx(20.0)
    assert w0["rho"] < w25["rho"] < w50["rho"]
    env = np.zeros(8)
    e.fill(env, 0.0, (0.0, 0.0, 25.0))
    assert env[6] == pytest.approx(w25["rho"], abs=1e-3)


def test_bad_environment_tables_name_the_field():
    with pytest.raises(ConfigError, match=r"environment.current.speed_m_s = -1"):
        Environment.from_config({"current": {"speed_m_s": -1.0}}, 0)
    with pytest.raises(ConfigError, match=r"environment.waves.spectrum = 'bretschneider'"):
        Environment.from_config({"waves": {"spectrum": "bretschneider"}}, 0)
    with pytest.raises(ConfigError, match=r"environment: unknown field\(s\) \['seabed'\]"):
        Environment.from_config({"seabed": 30}, 0)
    with pytest.raises(ConfigError, match=r"environment.water.profile"):
        Environment.from_config({"water": {"profile": [[10, 20, 35], [5, 20, 35]]}}, 0)
    with pytest.raises(ConfigError, match=r"environment.waves.hs_m = 'big'"):
        Environment.from_config({"waves": {"hs_m": "big"}}, 0)


# --- current ----------------------------------------------------------------
def test_current_direction_profile_and_env_layout():
    from services.simulator.model import ENV

    e = Environment.from_config({"current": {"speed_m_s": 0.4, "direction_deg": 90.0,
                                             "profile": [[0, 1.0], [40, 0.5]]}}, 0)
    env = np.zeros(ENV.SIZE)
    e.fill(env, 0.0, (0.0, 0.0, 0.0))
    assert env[ENV.VN] == pytest.approx(0.0, abs=1e-12)
    assert env[ENV.VE] == pytest.approx(0.4)
    assert env[ENV.G] == pytest.approx(9.788, abs=0.005)  # gsw.grav at 24 S
    e.fill(env, 0.0, (0.0, 0.0, 20.0))
    assert env[ENV.VE] == pytest.approx(0.3)  # factor 0.75 half-way down the profile
    assert env[ENV.RHO] > 1020


def test_current_gauss_markov_std_and_correlation_time():
    sigma, tau, dt = 0.05, 20.0, 0.5
    e = Environment.from_config({"current": {"gm_sigma_m_s": sigma, "gm_tau_s": tau}}, 3)
    n = 40000
    x = np.array([e.current(k * dt, 5.0)[:2] for k in range(n)])
    assert x.std(axis=0) == pytest.approx([sigma, sigma], rel=0.15)
    lag = int(tau / dt)
    r = np.mean([np.corrcoef(x[:-lag, i], x[lag:, i])[0, 1] for i in range(2)])
    assert r == pytest.approx(math.exp(-1), abs=0.08)


# --- waves ------------------------------------------------------------------
@pytest.mark.parametrize("fn, tol", [(pierson_moskowitz, 0.005), (jonswap, 0.03)])
def test_spectrum_area_is_hs2_over_16(fn, tol):
    hs, tp = 2.0, 8.0
    w = np.linspace(1e-3, 20.0, 400000)
    m0 = np.trapezoid(fn(w, hs, tp), w)
    assert m0 == pytest.approx(hs**2 / 16, rel=tol)


def test_jonswap_peak_enhancement():
    hs, tp, g = 1.0, 6.0, 3.3
    wp = 2 * math.pi / tp
    assert jonswap(wp, hs, tp, g) / pierson_moskowitz(wp, hs, tp) == pytest.approx((1 - 0.287 * math.log(g)) * g)


def test_spreading_integrates_to_one():
    th = np.linspace(-math.pi / 2, math.pi / 2, 20001)
    for n in (2, 4, 10):
        assert np.trapezoid(spreading(th, n), th) == pytest.approx(1.0, rel=1e-4)


@pytest.mark.parametrize("spectrum, seed", [("pm", 1), ("jonswap", 2)])
def test_sampled_surface_variance_is_hs2_over_16(spectrum, seed):
    hs = 1.5
    e = Environment.from_config({"waves": {"spectrum": spectrum, "hs_m": hs, "tp_s": 7.0, "spreading": 4}}, seed)
    t = np.arange(0.0, 6 * 3600.0, 0.3)
    eta = e.surface_elevation(t, 3.0, -2.0)
    assert eta.var() == pytest.approx(hs**2 / 16, rel=0.05)
    assert 4 * eta.std() == pytest.approx(hs, rel=0.03)


def test_orbital_velocity_decays_as_exp_minus_kz():
    e = Environment.from_config({"waves": {"spectrum": "pm", "hs_m": 1.0, "tp_s": 6.0, "components": 1}}, 5)
    w = e.waves.omega[0]
    k = w * w / e.g
    amp = []
    for z in (0.0, 2.0, 5.0, 10.0):
        ts = np.linspace(0, 2 * math.pi / w, 64, endpoint=False)
        v = np.array([e.waves.kinematics(t, 0.0, 0.0, z)[0] for t in ts])
        speed = np.sqrt((v**2).sum(axis=1))  # circular orbits in deep water: constant speed
        assert speed.std() < 1e-9 * max(speed.mean(), 1e-12)
        amp.append(speed.mean())
    amp = np.array(amp)
    assert amp[0] == pytest.approx(e.waves.amp[0] * w, rel=1e-12)
    assert amp / amp[0] == pytest.approx(np.exp(-k * np.array([0.0, 2.0, 5.0, 10.0])), rel=1e-9)


def test_wave_kinematics_are_consistent_with_the_surface():
    """Kinematic surface condition: the vertical velocity at z = 0 is -d(eta)/dt (down +),
    and the accelerations are the time derivatives of the velocities."""
    e = Environment.from_config({"waves": {"spectrum": "jonswap", "hs_m": 2.0, "tp_s": 8.0, "spreading": 2}}, 9)
    h = 1e-4
    for t in (3.0, 17.2, 41.9):
        v0, a0, _ = e.waves.kinematics(t, 4.0, -7.0, 0.0)
        deta = (e.surface_elevation(t + h, 4.0, -7.0) - e.surface_elevation(t - h, 4.0, -7.0)) / (2 * h)
        assert v0[2] == pytest.approx(-deta, abs=1e-6)
        vp, _, _ = e.waves.kinematics(t + h, 4.0, -7.0, 3.0)
        vm, _, _ = e.waves.kinematics(t - h, 4.0, -7.0, 3.0)
        _, a3, _ = e.waves.kinematics(t, 4.0, -7.0, 3.0)
        assert np.array(a3) == pytest.approx((np.array(vp) - np.array(vm)) / (2 * h), abs=1e-6)


def test_fill_adds_waves_to_current_and_seeds_repeat():
    cfg = {"current": {"speed_m_s": 0.2, "direction_deg": 0.0},
           "waves": {"spectrum": "jonswap", "hs_m": 1.0, "tp_s": 6.0}}
    a, b, c = (Environment.from_config(cfg, s) for s in (7, 7, 8))
    ea, eb, ec = np.zeros(8), np.zeros(8), np.zeros(8)
    for t in (0.0, 1.0, 2.5):
        a.fill(ea, t, (1.0, 2.0, 1.5))
        b.fill(eb, t, (1.0, 2.0, 1.5))
        c.fill(ec, t, (1.0, 2.0, 1.5))
        assert np.array_equal(ea, eb)
        assert not np.array_equal(ea, ec)
        vel, acc, _ = a.waves.kinematics(t, 1.0, 2.0, 1.5)
        assert ea[0] == pytest.approx(0.2 + vel[0])
        # the material acceleration: the local du/dt and (v . grad) u, v = current + waves
        conv = _velocity_gradient(a.waves, t, (1.0, 2.0, 1.5)) @ ea[0:3]
        assert ea[3:6] == pytest.approx(np.array(acc) + conv, abs=1e-7)
        assert np.max(np.abs(conv)) > 1e-3               # (a term that matters here)


def _velocity_gradient(waves, t, pos, h=1e-4):
    """G_ab = d u_a / d x_b of the waves' velocity (Waves.kinematics) by central differences."""
    g = np.zeros((3, 3))
    for b in range(3):
        p, m = np.array(pos, dtype=float), np.array(pos, dtype=float)
        p[b] += h
        m[b] -= h
        g[:, b] = (np.array(waves.kinematics(t, *p)[0]) - np.array(waves.kinematics(t, *m)[0])) / (2 * h)
    return g


def test_the_waters_acceleration_is_its_material_one():
    """env[3:6] is Du/Dt = du/dt + (v . grad) u: the gradient hull_sums sums is the
    kinematics' own (central differences, spread sea with a current across it), and in a
    deep regular wave its mean over a period is k U^2 upward (U = a w e^(-kd)), none of it
    horizontal: the gradient of the mean set-down -rho |u|^2 / 2, which a hull integrating
    du/dt alone lacked (a neutral one sank)."""
    from services.simulator.environment import Waves

    e = Environment.from_config({"current": {"speed_m_s": 0.5, "direction_deg": 90.0},
                                 "waves": {"spectrum": "jonswap", "hs_m": 2.0, "tp_s": 7.0,
                                           "spreading": 2.0}}, 3)
    env = np.zeros(20)
    for t, pos in ((0.0, (0.0, 0.0, 2.0)), (3.3, (5.0, -4.0, 0.7)), (11.0, (-2.0, 9.0, 6.0))):
        e.fill(env, t, pos)
        _, acc, _ = e.waves.kinematics(t, *pos)
        G = _velocity_gradient(e.waves, t, pos)
        assert np.trace(G) == pytest.approx(0.0, abs=1e-6)                  # incompressible
        assert G == pytest.approx(G.T, abs=1e-6)                            # irrotational
        assert env[3:6] == pytest.approx(np.array(acc) + G @ env[0:3], abs=1e-7)
        # along the hull (none declared here: the point's) the same convective part
        assert env[17:20] == pytest.approx(env[3:6], abs=1e-12)
    a, T, d = 0.5, 10.0, 8.0
    r = Environment(waves=Waves.regular(2 * a, T))
    w = 2 * math.pi / T
    k = w * w / r.g
    U = a * w * math.exp(-k * d)
    conv = []
    for t in np.arange(0.0, T, T / 64):
        r.fill(env, t, (0.0, 0.0, d))
        conv.append(env[3:6] - np.array(r.waves.kinematics(t, 0.0, 0.0, d)[1]))
    mean = np.mean(conv, axis=0)
    assert mean[2] == pytest.approx(-k * U * U, rel=1e-6)                 # up (NED: negative)
    assert abs(mean[0]) < 1e-9 and abs(mean[1]) < 1e-12
    assert np.ptp(np.array(conv)[:, 2]) < 1e-9                            # steady: phase-free
    still = Environment()
    still.fill(env, 1.0, (0.0, 0.0, d))
    assert np.all(env[3:6] == 0.0) and np.all(env[17:20] == 0.0)           # no waves: none


def test_a_sheared_current_is_carried_by_the_waves_vertical_motion():
    """With a current that changes with depth, Du/Dt has (u . grad) c = w_down dc/d depth too
    (first order in the wave: 6 % of the acceleration in a 1 m, 10 s wave at 5 m under a
    current falling from 0.5 to 0.1 m/s over 10 m); checked against central differences of
    the whole velocity field, current and waves."""
    from services.simulator.environment import Waves

    e = Environment(waves=Waves.regular(1.0, 10.0, 0.3), current_speed=0.5, current_dir=0.0,
                    current_profile=[[0.0, 1.0], [10.0, 0.2]])
    env = np.zeros(20)
    h = 1e-4

    def velocity(t, p):
        return np.array(e.waves.kinematics(t, *p)[0]) + e.current(t, p[2])

    worst = 0.0
    for t, pos in ((0.0, (0.0, 0.0, 5.0)), (2.2, (3.0, -1.0, 3.0)), (6.1, (0.0, 4.0, 8.5))):
        e.fill(env, t, pos)
        G = np.zeros((3, 3))
        for b in range(3):
            pp, pm = np.array(pos, dtype=float), np.array(pos, dtype=float)
            pp[b] += h
            pm[b] -= h
            G[:, b] = (velocity(t, pp) - velocity(t, pm)) / (2 * h)
        acc = (velocity(t + h, pos) - velocity(t - h, pos)) / (2 * h) + G @ env[0:3]
        assert env[3:6] == pytest.approx(acc, abs=1e-7)
        worst = max(worst, abs(env[2] * e.current_shear(pos[2])[0]))
    assert worst > 5e-3                          # (the shear's part is there, and matters)
    assert e.current_shear(12.0) == (0.0, 0.0) and e.current_shear(-1.0) == (0.0, 0.0)


def test_pressure_follows_the_free_surface():
    e = Environment.from_config({"waves": {"spectrum": "pm", "hs_m": 2.0, "tp_s": 8.0}}, 4)
    t = np.arange(0, 200, 0.5)
    eta = e.surface_elevation(t)
    i = int(np.argmax(eta))  # under a crest: more water above a point at the mean level
    p_crest = e.pressure(t[i], (0.0, 0.0, 0.0))
    assert p_crest - 101325.0 == pytest.approx(e.water(0)["rho"] * e.g * eta[i], rel=1e-6)
    assert e.pressure(t[i], (0.0, 0.0, -eta[i] - 0.1)) == 101325.0  # above the crest: the air
    # deep down the wave's dynamic pressure has decayed
    dyn80 = e.pressure(t[i], (0.0, 0.0, 80.0)) - e.water(80.0)["pressure"]
    assert 0 < abs(dyn80) < 0.2 * (p_crest - 101325.0)


# --- current through the vehicle model -------------------------------------
def test_current_shifts_a_straight_run_by_current_times_time():
    from services.simulator import model as model_mod   # always present: a missing module is a failure, not a skip
    from services.simulator.vehicle import load_vehicle

    model = model_mod.VehicleModel(load_vehicle(None))
    dt, T = 0.02, 40.0
    ends = []
    for cur in (0.0, 0.3):
        e = Environment.from_config({"current": {"speed_m_s": cur, "direction_deg": 90.0}}, 0)
        x = model.initial_state(depth=20.0, heading=0.0, speed=1.0)
        x[1] += cur  # same motion through the water: over ground it starts with the current (heading north)
        cmd = model.command(prop_rps=model.cruise_rps(1.0))
        env = np.zeros(8)
        for k in range(int(round(T / dt))):
            e.fill(env, k * dt, x[6:9])
            model.step(x, cmd, dt, env)
        ends.append(x[6:9].copy())
    shift = ends[1] - ends[0]
    assert shift[1] == pytest.approx(0.3 * T, rel=0.02)  # east: current x time
    assert abs(shift[0]) < 0.02 * 0.3 * T
