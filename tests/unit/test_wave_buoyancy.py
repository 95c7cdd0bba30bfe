"""Waves when surfaced: each hull station's immersion is taken against the local free
surface (model.surface_plane: the plane of eta over the hull that Environment.fill sums
from the wave components, environment.hull_sums), so the wave's own buoyancy,
rho g A_wp eta, and its moment along the hull act on a surfaced vehicle; near the
surface the water's motion is averaged along the hull (model.water_motion).

The vehicle is Pirajuba from the shipped TOML: it floats awash (0.3 kg of reserve
buoyancy, ~5 mm of freeboard), heave natural frequency ~2.5 rad/s, pitch ~1.8 rad/s.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import fsolve

from services.simulator import model as M
from services.simulator.environment import Environment, Waves, hull_sums
from services.simulator.vehicle import load_vehicle

DT = 0.01
G = 9.80665


@pytest.fixture(scope="module")
def vm():
    return M.VehicleModel(load_vehicle(None))


@pytest.fixture(scope="module")
def float_eq(vm):
    """(z, theta) of the vehicle floating at rest in still water: heave and pitch balanced."""
    still = M.make_env(1025.0, g=G)

    def residual(p):
        d = vm.deriv(vm.initial_state(depth=p[0], pitch=p[1]), vm.command(), still)
        return [d[2], d[4]]

    z, th = fsolve(residual, [0.11, 0.0], xtol=1e-13)
    assert abs(residual([z, th])[0]) < 1e-9 and 0.0 < z < vm.P[M.P_RADIUS]  # afloat, awash
    return float(z), float(th)


def ride(vm, float_eq, height, period, heading, periods, on_the_wave=True):
    """Drift at rest (no propeller, fins neutral) in a regular long-crested wave travelling
    north, the simulator role's loop: Environment.fill, then model.step, every 10 ms.
    ``on_the_wave``: start at the float draft below the local surface, pitched with its
    slope and moving with the water (no start transient); else level at the float draft
    of still water, at rest.  Returns t, heave (up, from the float draft), eta at the
    vehicle, pitch (from the float trim) and the surface slope along the heading (rad)."""
    z_eq, th_eq = float_eq
    envm = Environment(waves=Waves.regular(height, period, 0.0, g=G), g=G)
    waves = envm.waves
    env = M.make_env()
    assert env.shape[0] == M.ENV.SIZE
    along = np.array([math.cos(heading), math.sin(heading)])

    def slope(t, n, e):
        return math.atan(float(np.dot(waves.surface(t, n, e)[1:], along)))

    x = vm.initial_state(depth=z_eq, pitch=th_eq, heading=heading)
    if on_the_wave:
        x = vm.initial_state(depth=z_eq - waves.surface(0.0, 0.0, 0.0)[0], pitch=th_eq + slope(0.0, 0.0, 0.0),
                             heading=heading)
        envm.fill(env, 0.0, x[6:9])
        x[0:3] = M.rotation_matrix(x[9:13]).T @ env[0:3]
        x[4] = (slope(1e-4, 0.0, 0.0) - slope(0.0, 0.0, 0.0)) / 1e-4
    cmd = vm.command()
    rows = []
    for k in range(int(round(periods * period / DT))):
        t = k * DT
        envm.fill(env, t, x[6:9])
        theta = M.euler_from_quat(*x[9:13])[1]
        rows.append((t, z_eq - x[8], waves.surface(t, x[6], x[7])[0], theta - th_eq, slope(t, x[6], x[7])))
        vm.step(x, cmd, DT, env)
    assert vm.divergence(x) is None
    return np.array(rows).T


def harmonic(t, y, omega):
    """Complex amplitude of y at omega (least squares with a mean): y ~ Re(c e^(i w t)) + y0,
    and the rms of what that leaves."""
    A = np.column_stack([np.cos(omega * t), np.sin(omega * t), np.ones_like(t)])
    c, *_ = np.linalg.lstsq(A, y, rcond=None)
    return complex(c[0], -c[1]), float(np.std(y - A @ c))


# --- (a) still water and deep: the mean-level model, bit for bit --------------------
@pytest.mark.parametrize("depth, pitch, roll, speed", [(0.0, 0.0, 0.0, 0.0), (0.03, 0.12, 0.3, 0.8),
                                                        (-0.05, -0.2, 0.0, 1.2), (0.6, 0.05, 0.1, 1.0)])
def test_still_water_at_the_surface_is_the_mean_level_model_bit_for_bit(vm, depth, pitch, roll, speed):
    """Still water, surfaced or awash (stations and fins piercing the surface): the full
    env (surface plane zero, hull averages = the CB's) gives the very trajectory of the
    8-long env, which carries no surface at all (the mean level, z = 0, as before the
    surface was added), and of an env Environment.fill writes each step."""
    x0 = vm.initial_state(depth=depth, pitch=pitch, roll=roll, speed=speed, heading=0.4)
    cmd = vm.command(delta_r=0.1, delta_e=-0.05, prop_rps=vm.cruise_rps(speed) if speed else 0.0)
    full = M.make_env(1025.0)
    legacy = full[:8].copy()
    ref, _ = vm.simulate(x0, np.tile(cmd, (2000, 1)), DT, legacy, every=20)
    got, _ = vm.simulate(x0, np.tile(cmd, (2000, 1)), DT, full, every=20)
    assert np.array_equal(ref, got)
    assert np.ptp(ref[:, 8]) > 1e-3  # it moved
    # the role's loop, the env filled from a still sea every step
    envm = Environment.from_config({}, 0)
    env = np.zeros(M.ENV.SIZE)
    xa, xb = x0.copy(), x0.copy()
    for k in range(500):
        envm.fill(env, k * DT, xa[6:9])
        legacy[:] = env[:8]
        vm.step(xa, cmd, DT, env)
        vm.step(xb, cmd, DT, legacy)
        assert np.array_equal(xa, xb)
    assert np.array_equal(vm.deriv(xa, cmd, env), vm.deriv(xa, cmd, legacy))
    assert vm.sample(xa, cmd, env) == vm.sample(xa, cmd, legacy)


def test_deep_in_waves_is_the_mean_level_model_bit_for_bit(vm):
    """Under way at 4 m in a 1 m, 8 s sea (JONSWAP, spread): no station comes near the
    surface, so the surface plane and the hull averages, though filled and nonzero, leave
    every step bit for bit that of the 8-long env (kinematics at the CB, mean level).
    The same run at the surface does differ: the comparison sees the surface."""
    cfg = {"waves": {"spectrum": "jonswap", "hs_m": 1.0, "tp_s": 8.0, "spreading": 4}}
    runs = {}
    for depth in (4.0, 0.1):
        for size in (8, M.ENV.SIZE):
            envm = Environment.from_config(cfg, 5)
            env = np.zeros(size)
            x = vm.initial_state(depth=depth, speed=1.0)
            cmd = vm.command(prop_rps=vm.cruise_rps(1.0))
            seen = []
            for k in range(3000):  # 30 s
                envm.fill(env, k * DT, x[6:9])
                seen.append(env[8:11].copy() if size > 8 else np.zeros(3))
                vm.step(x, cmd, DT, env)
            runs[depth, size] = x.copy(), np.array(seen)
    deep, deep_legacy = runs[4.0, M.ENV.SIZE], runs[4.0, 8]
    assert np.abs(deep[1][:, 0]).max() > 0.2 and np.abs(deep[1][:, 1:]).max() > 0.01  # the surface was there
    assert 3.0 < deep[0][8] < 5.0
    assert np.array_equal(deep[0], deep_legacy[0])
    assert not np.array_equal(runs[0.1, M.ENV.SIZE][0], runs[0.1, 8][0])


# --- the surface over the hull (environment side) -------------------------------------
def test_the_surface_plane_is_the_expansion_about_the_cb_in_long_waves_and_averages_short_ones():
    """hull_sums, for a hull along (ux, uy) reaching +-l: each component's least-squares
    line along it, eta_h = F0 eta, slope along the hull F1 x (the CB's), across it the
    CB's, and the kinematics' mean F0 x (the CB's), F0 = sin(x)/x, F1 = 3 (sin x - x cos x)/x^3,
    x = k l cos(beta); the CB's values themselves are those of Waves.kinematics.  A wave
    long against the hull: F0, F1 = 1 to O(x^2), the first-order expansion about the CB;
    one shorter than the hull, along it, averages out; across it, it does not."""
    lh = 0.75
    for period, along in ((10.0, True), (0.8, True), (0.8, False)):
        w = Waves.regular(0.2, period, 0.0, g=G, phase=0.7)
        ux, uy = (1.0, 0.0) if along else (0.0, 1.0)
        r = hull_sums(3.0, 1.0, 0.0, 0.1, w.omega, w.kn, w.ke, w.eps, w.amp, w.k, w.cb, w.sb, ux, uy, lh)
        vel, acc, head = w.kinematics(3.0, 1.0, 0.0, 0.1)
        assert r[0:7] == vel + acc + (head,)
        point, plane = np.array(r[7:10]), np.array(r[10:13])
        x = w.k[0] * lh if along else 0.0
        f0, f1 = (math.sin(x) / x, 3 * (math.sin(x) - x * math.cos(x)) / x**3) if x else (1.0, 1.0)
        np.testing.assert_allclose(plane, [f0 * point[0], f1 * point[1], point[2]], rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(r[13:19], f0 * np.array(r[0:6]), rtol=1e-9, atol=1e-15)
        if period > 5:
            assert x < 0.05 and abs(f0 - 1) < 1e-3 and abs(f1 - 1) < 1e-3
        elif along:
            assert x > math.pi and abs(f0) < 0.22 and abs(f1) < 0.3
    # no hull declared: the point's values
    r = hull_sums(3.0, 1.0, 0.0, 0.1, w.omega, w.kn, w.ke, w.eps, w.amp, w.k, w.cb, w.sb, 0.0, 0.0, 0.0)
    assert r[10:13] == r[7:10] and r[13:19] == r[0:6]


# --- (b) heave with a long wave ---------------------------------------------------------
@pytest.mark.parametrize("period, height", [(10.0, 1.0), (8.0, 0.5)])
def test_floating_vehicle_heaves_with_a_long_wave(vm, float_eq, period, height):
    """Floating at rest in a long head wave (lambda = 156 m, 100 m >> L = 1.78 m), the
    vehicle heaves with the surface: amplitude within 5 % of the wave's, phase within
    3 deg of eta at its position, and the heave is that harmonic (what the fit leaves,
    < 10 % of the wave amplitude).

    Why these tolerances: in the long-wave limit a floating hull (m = rho V_sub) follows
    the surface exactly, heave/eta = 1: the waterplane term rho g A_wp eta (the immersion
    against eta) and the pressure-gradient and added-mass forces on the water's
    acceleration move it as the water there moves.  What is left: the orbital kinematics
    are taken at the CB's depth below the mean level, not below the local surface, off by
    up to k a (0.02 at 10 s, 1 m; 0.016 at 8 s, 0.5 m) over a period; the awash hull's
    immersion is strongly nonlinear (5 mm of freeboard; measured here 1.001 / 0.99-1.004,
    phase -0.2 / -1 deg, residual 1 % / 4 %).  The mean-level model (before the surface)
    fails: phase +7 deg, residual 80-120 % (the hull falls out of the mean level at
    every crest and is thrown about), and drifts 7-11 m."""
    t, heave, eta, _, _ = ride(vm, float_eq, height, period, math.pi, periods=12)
    omega = 2 * math.pi / period
    last = t > 7 * period
    h, h_rest = harmonic(t[last], heave[last], omega)
    e, _ = harmonic(t[last], eta[last], omega)
    assert abs(e) == pytest.approx(height / 2, rel=1e-3)
    assert abs(h) / abs(e) == pytest.approx(1.0, abs=0.05)
    assert abs(math.degrees(np.angle(h / e))) < 3.0
    assert h_rest < 0.1 * abs(e)


# --- (c) a short wave does not heave it --------------------------------------------------
def test_a_wave_shorter_than_the_hull_hardly_heaves_or_pitches_it(vm, float_eq):
    """A head wave of lambda = 1.0 m (T = 0.8 s, H = 2 cm) on the 1.78 m hull: its
    elevation and its orbital motion average out along the hull (the hull's mean of the
    wave is sin(k l)/(k l) = -0.21 of the CB's, l = 0.75 m), so the heave stays well
    under the wave's: rms < 0.3 of eta's rms (measured 0.18), and the pitch < 0.2 of the
    slope's (measured 0.04).  Both the mean-level model (heave 0.50: the orbital motion
    at the CB moves the whole hull) and the first-order expansion of eta about the CB
    without the hull's average (0.88) fail."""
    period, height = 0.8, 0.02
    t, heave, eta, pitch, slope = ride(vm, float_eq, height, period, math.pi, periods=50, on_the_wave=False)
    last = t > 30 * period
    assert 2 * math.pi * G / (2 * math.pi / period) ** 2 < 1.78  # shorter than the hull
    assert np.std(eta[last]) == pytest.approx(height / 2 / math.sqrt(2), rel=0.02)
    assert np.std(heave[last]) < 0.3 * np.std(eta[last])
    assert np.std(pitch[last]) < 0.2 * np.std(slope[last])


# --- (d) pitch with the slope of a long head wave -----------------------------------------
def test_pitch_follows_the_slope_of_a_long_head_wave(vm, float_eq):
    """In a long head wave (T = 10 s, lambda = 156 m, H = 1 m) the floating hull pitches
    with the surface slope along it: in phase (within 10 deg; measured +2 deg) and with the
    amplitude a single-degree-of-freedom pitch gives, slope / (1 - (w / w_n)^2): the
    restoring (waterplane and the CG below the CB) aligns the hull with the local
    surface, w_n^2 = C55 / (I_yy + A_55) from the model's own still-water pitch stiffness
    at the float draft (~1.8 rad/s: 1.15 x the slope; measured 1.15), within 15 %.  The
    mean-level model pitches against the slope (-175 deg)."""
    z_eq, th_eq = float_eq
    still = M.make_env(1025.0, g=G)
    dth = 0.002
    tau = [vm.mass_matrix @ vm.deriv(vm.initial_state(depth=z_eq, pitch=th_eq + s), vm.command(), still)[:6]
           for s in (-dth, dth)]
    c55 = -(tau[1][4] - tau[0][4]) / (2 * dth)
    omega = 2 * math.pi / 10.0
    predicted = 1.0 / (1.0 - omega**2 * vm.mass_matrix[4, 4] / c55)
    assert 1.05 < predicted < 1.3
    t, _, _, pitch, slope = ride(vm, float_eq, 1.0, 10.0, math.pi, periods=12)
    last = t > 70.0
    p, _ = harmonic(t[last], pitch[last], omega)
    s, _ = harmonic(t[last], slope[last], omega)
    assert abs(s) == pytest.approx(math.atan(0.5 * omega**2 / G), rel=0.01)  # k a
    assert abs(math.degrees(np.angle(p / s))) < 10.0
    assert abs(p) / abs(s) == pytest.approx(predicted, rel=0.15)
    assert np.corrcoef(pitch[last], slope[last])[0, 1] > 0.95
