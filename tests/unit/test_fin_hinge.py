"""The analog node's fin-servo load (paper §2, §4.3-4.4): its hinge moment is the normal
force on the fin's panel from the dynamics' own fin model (model.fin_force) times the
arm hinge_arm_chords x c_bar, so stall, the effective angle of attack (the vehicle's
motion and the current) and immersion are the ones that move the vehicle."""
from __future__ import annotations

import math

import numpy as np
import pytest

from services.simulator import model as M
from services.simulator.coefficients import estimate, fin_drag_coefficient, fin_lift_coefficient
from services.simulator.environment import Environment
from services.simulator.sensors import Context, SensorSuite
from services.simulator.vehicle import load_vehicle

DEG = math.pi / 180


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(None)


@pytest.fixture(scope="module")
def derived(vehicle):
    return estimate(vehicle)


@pytest.fixture(scope="module")
def analog(vehicle):
    sc = {"sensors": {n: {"enabled": n == "analog"} for n in ("imu", "compass", "gps", "dvl", "depth", "analog")}}
    sc["sensors"]["analog"].update(adc_bits=24, latency_s=0.0)
    return SensorSuite(vehicle, sc, 0, ideal=True)


def truth(z=5.0, u=1.5, v=0.0, w=0.0, p=0.0, q=0.0, r=0.0, theta=0.0, fins=(0.0,) * 4, current_body=(0.0, 0.0, 0.0)):
    """A state dict as ``VehicleModel.state_dict`` gives it (level, heading north); the
    velocity relative to the water is the body velocity less ``current_body``."""
    qw, qy = math.cos(theta / 2), math.sin(theta / 2)
    ur, vr, wr = u - current_body[0], v - current_body[1], w - current_body[2]
    d = dict(k=0, x=0.0, y=0.0, z=z, phi=0.0, theta=theta, psi=0.0, qw=qw, qx=0.0, qy=qy, qz=0.0, u=u, v=v, w=w,
             p=p, q=q, r=r, u_r=ur, v_r=vr, w_r=wr, speed=math.sqrt(ur * ur + vr * vr + wr * wr),
             alpha=0.0, beta=0.0, delta_r=0.0, delta_e=0.0, prop_rps=0.0, thrust=0.0, prop_torque=0.0,
             failsafe=False)
    d.update({f"delta_{i + 1}": f for i, f in enumerate(fins)})
    return d


def sensed_hinge_moments(suite, s):
    """|M_h| (N m) of each fin from the analog node's currents, steady fins (no slewing)."""
    an = suite.by_name["analog"]
    an.prev = None
    c = Context()
    c.s, c.env = s, Environment.from_config({}, 0)
    i_fin, _ = an.truth(c, 0.1)
    i_fin, _ = an.truth(c, 0.1)  # second call: zero fin rate
    return (i_fin - an.i_idle) * an.k_servo


def panel_normal_force(d, s, i, rho):
    """Independent numpy account of fin i's panel normal force (coefficients' numpy fin
    coefficients, not the numba twins): local inflow with the rotation, a_eq, K_W(B) lift,
    drag, resolved normal to the deflected chord.  Level, fully immersed fins."""
    F = d.fins[i]
    xf, g, rc = F[M.FX], F[M.FGAM], F[M.FRCP]
    yf, zf = rc * math.sin(g), -rc * math.cos(g)
    ul = s["u_r"] + s["q"] * zf - s["r"] * yf
    vl = s["v_r"] + s["r"] * xf - s["p"] * zf
    wl = s["w_r"] + s["p"] * yf - s["q"] * xf
    vn = vl * math.cos(g) + wl * math.sin(g)
    V = math.hypot(ul, vn)
    delta = s[f"delta_{i + 1}"]
    a_eq = F[M.FKD] * delta - math.atan2(vn, ul)
    cl = float(fin_lift_coefficient(a_eq, F[M.FCLA], F[M.FAE], F[M.FAST]))
    cd = float(fin_drag_coefficient(a_eq, cl, F[M.FCD0], F[M.FOSW], F[M.FAE], F[M.FAST]))
    qS = 0.5 * rho * V * V * F[M.FAREA]
    L, D = d.fin_info["K_WB"] * qS * cl, qS * cd
    fx = (-D * ul - L * vn) / V
    fn = (-D * vn + L * ul) / V
    return fn * math.cos(delta) - fx * math.sin(delta)


def arm(vehicle, suite):
    f = vehicle.fins
    return suite.by_name["analog"].arm * (f.root_chord + f.tip_chord) / 2


@pytest.mark.parametrize("delta_deg", [5.0, 10.0, 20.0, 30.0])
def test_hinge_moment_is_the_panel_normal_force_times_the_arm(vehicle, derived, analog, delta_deg):
    """Straight run at 1.5 m/s, every fin at delta: M_h = N (arm c_bar), N the panel's
    K_W(B) C_L(a_eq) q S cos(delta) + C_D q S sin(delta).  (The former model, q S c_bar e
    C_La delta with its own lift slope, read 34.9 mN m at 10 deg; this one 31.7.)"""
    s = truth(u=1.5, fins=(delta_deg * DEG,) * 4)
    rho = Environment.from_config({}, 0).water_column.rho_at(5.0)
    m_h = sensed_hinge_moments(analog, s)
    for i in range(4):
        assert m_h[i] == pytest.approx(abs(panel_normal_force(derived, s, i, rho)) * arm(vehicle, analog), rel=1e-6)


def test_hinge_load_follows_the_flow_the_fins_see(vehicle, derived, analog):
    """Fins at zero: a yaw rate, a sideslip or a current across the hull load the rudder
    fins (1 and 3, normal along y) through their inflow angle, not the elevator fins."""
    rho = Environment.from_config({}, 0).water_column.rho_at(5.0)
    for s in (truth(u=1.5, r=0.2), truth(u=1.5, v=0.1), truth(u=1.5, current_body=(0.0, 0.15, 0.0))):
        m_h = sensed_hinge_moments(analog, s)
        assert m_h[0] > 1e-3 and m_h[2] > 1e-3
        assert m_h[1] == pytest.approx(0.0, abs=1e-9) and m_h[3] == pytest.approx(0.0, abs=1e-9)
        for i in (0, 2):
            assert m_h[i] == pytest.approx(abs(panel_normal_force(derived, s, i, rho)) * arm(vehicle, analog),
                                           rel=1e-6)
    # a deflection that the turn's inflow cancels carries (nearly) no load: the
    # effective angle, not the geometric one, loads the servo
    s = truth(u=1.5, r=0.2)
    a_in = math.atan2(0.2 * derived.fins[0, M.FX], 1.5)  # fin 1: v_n = r x_f
    s["delta_1"] = a_in / derived.fins[0, M.FKD]
    assert sensed_hinge_moments(analog, s)[0] < 0.02 * sensed_hinge_moments(analog, truth(u=1.5, r=0.2))[0]


def test_hinge_load_stalls_with_the_fin(vehicle, derived, analog):
    """Past the fins' stall the hinge moment follows the flat plate (CN90 sin a) of the
    dynamics, not a straight line in delta."""
    a_st = derived.fin_info["stall_angle"]
    kd = derived.fins[0, M.FKD]
    d_lo = 0.5 * a_st / kd
    d_hi = a_st / kd  # the deflection that alone reaches stall (Pirajuba: just the 30 deg stop)
    s_hi = truth(u=1.0, w=math.tan(0.6 * a_st), fins=(0.0, -d_hi, 0.0, d_hi))  # a_eq = -+1.6 a_st
    rho = Environment.from_config({}, 0).water_column.rho_at(5.0)
    m_hi = sensed_hinge_moments(analog, s_hi)
    for i in (1, 3):
        F = derived.fins[i]
        a_eq = abs(F[M.FKD] * s_hi[f"delta_{i + 1}"] - math.atan2(s_hi["w_r"] * math.sin(F[M.FGAM]), 1.0))
        assert a_eq > a_st
        assert m_hi[i] == pytest.approx(abs(panel_normal_force(derived, s_hi, i, rho)) * arm(vehicle, analog),
                                        rel=1e-6)
    # past stall the load grows far more slowly than the angle: a_eq 1.6 a_st against 0.5 a_st
    # (a straight line in a_eq would give 3.2 times the load, and more with the higher speed)
    m_lo = sensed_hinge_moments(analog, truth(u=1.0, fins=(0.0, d_lo, 0.0, d_lo)))[1]
    assert m_hi[1] < 0.8 * 3.2 * m_lo


def test_a_fin_out_of_the_water_carries_no_load(analog):
    """Surfaced, the upper rudder fin (fin 1, above the axis) is in the air: no hinge
    moment; the lower one (fin 3) still loads."""
    s = truth(z=0.0, u=1.5, fins=(10 * DEG,) * 4)
    m_h = sensed_hinge_moments(analog, s)
    assert m_h[0] == 0.0
    assert m_h[2] > 1e-3


def test_the_sensor_uses_the_dynamics_fin_table_and_force(vehicle, derived, analog):
    """The sensor's fin table is the model's; with k_lift = K_int and no deflection the
    panel normal forces, along each fin's normal, add up to fin_efforts' side and normal
    forces: one fin model for both.  (Without rotation: with it, fin_efforts takes the
    carry-over K_B(W) in the body's flow on its axis, the panel in the fin's.)"""
    vm = M.VehicleModel(vehicle)
    F, k_wb = analog.by_name["analog"].fin_model
    assert np.array_equal(F, vm.F) and k_wb == derived.fin_info["K_WB"]
    ur, vr, wr, p, q, r = 1.4, 0.12, -0.08, 0.0, 0.0, 0.0
    R = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    n = np.zeros(4)
    M.fin_panel_normal_forces(ur, vr, wr, p, q, r, 10.0, R, np.zeros(4), vm.F, 4, vm.F[0, M.FKINT], 1025.0, n)
    x = np.zeros(M.NX)
    X, Y, Z, K, Mm, N = M.fin_efforts(ur, vr, wr, p, q, r, 10.0, R, x, vm.F, 4, 1025.0)
    assert Y == pytest.approx(float(np.sum(n * vm.F[:, M.FCOS])), rel=1e-12, abs=1e-12)
    assert Z == pytest.approx(float(np.sum(n * vm.F[:, M.FSIN])), rel=1e-12, abs=1e-12)
