"""The fins' roll moment (model.fin_efforts): only the fin panel's own force rolls the
vehicle.  The lift of a fin on a body is K_int C_L q S, K_int = K_W(B) + K_B(W); the
carry-over K_B(W) acts on the hull as pressure normal to a circular body, through its
axis, so it has no moment about it (slender-body theory, Pitts, Nielsen & Kaattari
1957).  The panel, drag + K_W(B) C_L q S normal to the fin's flow, acts at its centre of
pressure r_f; the carry-over acts on the axis at (x_f, 0, 0), normal to the body's flow
there (Kutta-Joukowski on the fin's circulation: K_B(W) C_L q S V_B / V_f), so that no
lift does work: taken normal to the fin's flow but without its roll moment, it fed
energy into a rolling vehicle."""
from __future__ import annotations

import math

import numpy as np
import pytest

from services.simulator import model as M
from services.simulator.coefficients import estimate, fin_drag_coefficient, fin_lift_coefficient
from services.simulator.vehicle import load_vehicle

DEG = math.pi / 180
RHO = 1025.0
LEVEL = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@pytest.fixture(scope="module")
def derived():
    return estimate(load_vehicle(None))


def fin_flow(F, ur, vr, wr, p, q, r, delta):
    """The fin's local flow, in numpy: (r_f, n, u_l, v_n, V_f, a_eq), the inflow with the
    rotation at r_f and a_eq = (k_int/K_int) delta - a_in."""
    xf, g, rc = F[M.FX], F[M.FGAM], F[M.FRCP]
    rf = np.array([xf, rc * math.sin(g), -rc * math.cos(g)])
    n = np.array([0.0, math.cos(g), math.sin(g)])
    vl = np.array([ur, vr, wr]) + np.cross([p, q, r], rf)
    ul, vn = vl[0], vl @ n
    return rf, n, ul, vn, math.hypot(ul, vn), F[M.FKD] * delta - math.atan2(vn, ul)


def fin_force_numpy(F, ur, vr, wr, p, q, r, delta, k_lift):
    """Independent numpy account of one fin's force in body axes and its point of action
    (coefficients' numpy fin coefficients, not the numba twins): local inflow with the
    rotation, a_eq = (k_int/K_int) delta - a_in, lift k_lift C_L q S normal to the local
    flow, drag C_D q S along it.  Forward flow, fully immersed fin."""
    rf, n, ul, vn, V, a_eq = fin_flow(F, ur, vr, wr, p, q, r, delta)
    cl = float(fin_lift_coefficient(a_eq, F[M.FCLA], F[M.FAE], F[M.FAST]))
    cd = float(fin_drag_coefficient(a_eq, cl, F[M.FCD0], F[M.FOSW], F[M.FAE], F[M.FAST]))
    qS = 0.5 * RHO * V * V * F[M.FAREA]
    L, D = k_lift * qS * cl, qS * cd
    fx = (-D * ul - L * vn) / V
    fn = (-D * vn + L * ul) / V
    return rf, np.array([fx, 0.0, 0.0]) + fn * n


def carry_over_numpy(F, ur, vr, wr, p, q, r, delta, k_carry):
    """Independent numpy account of the carry-over of one fin: K_B(W) C_L(a_eq) q S (the
    fin's a_eq and q S) times V_B / V_f, normal to the body's flow v_B = v_r + w x r_B at
    r_B = (x_f, 0, 0) in the fin's (x, n) plane.  Forward flow, fully immersed fin."""
    _, n, _, _, V, a_eq = fin_flow(F, ur, vr, wr, p, q, r, delta)
    cl = float(fin_lift_coefficient(a_eq, F[M.FCLA], F[M.FAE], F[M.FAST]))
    rb = np.array([F[M.FX], 0.0, 0.0])
    vb = np.array([ur, vr, wr]) + np.cross([p, q, r], rb)
    ub, vnb = vb[0], vb @ n
    L = k_carry * 0.5 * RHO * V * V * F[M.FAREA] * cl / V   # x V_B, normal to (u_B, v_B,n) / V_B
    return rb, np.array([-L * vnb, 0.0, 0.0]) + L * ub * n


def efforts_numpy(d, ur, vr, wr, p, q, r, deltas, k_lift, k_carry=0.0):
    """(X, Y, Z, K, M, N) = sum over the fins of (f, r x f): the panels' with lift
    k_lift C_L q S at r_f, and the carry-over k_carry on the axis."""
    e = np.zeros(6)
    for i, F in enumerate(d.fins):
        for rf, f in (fin_force_numpy(F, ur, vr, wr, p, q, r, deltas[i], k_lift),
                      carry_over_numpy(F, ur, vr, wr, p, q, r, deltas[i], k_carry)):
            e[:3] += f
            e[3:] += np.cross(rf, f)
    return e


def split(d):
    """(K_W(B), K_B(W)): the panel's and the body's shares of K_int."""
    return d.fin_info["K_WB"], d.fin_info["K"] - d.fin_info["K_WB"]


def fin_efforts(F, ur, vr, wr, p, q, r, deltas, z=10.0):
    x = np.zeros(M.NX)
    x[M.I_FIN:M.I_FIN + len(deltas)] = deltas
    return np.array(M.fin_efforts(ur, vr, wr, p, q, r, z, LEVEL, x, F, F.shape[0], RHO))


def test_the_fin_table_holds_the_panels_share(derived):
    kwb, K_int = derived.fin_info["K_WB"], derived.fin_info["K"]
    assert 0.0 < kwb < K_int
    np.testing.assert_array_equal(derived.fins[:, M.FKWB_RATIO], kwb / K_int)
    # a caller of fin_row that does not give K_W(B): ratio 1, the whole lift rolls
    row = M.fin_row(x=-0.7, gamma=0.0, r_cp=0.1, area=0.01, cla=3.0, K_int=1.5, a_stall=0.4, cd0=0.01,
                    ae=2.0, oswald=0.9)
    assert row[M.FKWB_RATIO] == 1.0
    assert M.fin_row(x=-0.7, gamma=0.0, r_cp=0.1, area=0.01, cla=3.0, K_int=1.5, a_stall=0.4, cd0=0.01,
                     ae=2.0, oswald=0.9, K_WB=1.2)[M.FKWB_RATIO] == pytest.approx(0.8, rel=1e-15)


@pytest.mark.parametrize("delta_deg", [2.0, 5.0, 10.0, 20.0, 30.0])
def test_pure_roll_deflection_rolls_with_the_panel_lift_only(derived, delta_deg):
    """Straight run at 1.5 m/s, every fin at +delta_a: the roll moment is the sum of
    r_f x f with the fin's own lift K_W(B) C_L q S, i.e. K_W(B)/K_int of what the whole
    lift K_int C_L q S gives (the former model's); the drag is along x, it has no roll arm."""
    d = derived
    deltas = np.full(4, delta_deg * DEG)
    e = fin_efforts(d.fins, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, deltas)
    panel = efforts_numpy(d, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, deltas, d.fin_info["K_WB"])
    whole = efforts_numpy(d, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, deltas, d.fin_info["K"])
    assert abs(whole[3]) > 1e-3  # a real roll moment
    assert e[3] == pytest.approx(panel[3], rel=1e-7)
    assert e[3] == pytest.approx(d.fin_info["K_WB"] / d.fin_info["K"] * whole[3], rel=1e-7)
    assert abs(e[3]) < abs(whole[3]) / 1.3  # not the former, ~1.37x too large
    # the forces (the whole lift): X the drag, no side or normal force, no M, N
    np.testing.assert_allclose(e[[0, 1, 2, 4, 5]], whole[[0, 1, 2, 4, 5]], rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize("state", [
    (1.4, 0.12, -0.08, 0.05, 0.1, -0.15, (5.0, -3.0, 8.0, 1.0)),
    (1.0, -0.3, 0.2, 0.4, -0.2, 0.3, (10.0, 10.0, -10.0, 20.0)),
    (0.8, 0.0, 0.0, 0.6, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0)),  # roll damping alone
    (1.2, 0.5, 0.6, 0.0, 0.0, 0.0, (30.0, -30.0, 30.0, -30.0)),  # past stall
])
def test_general_state_panel_at_the_fin_carry_over_on_the_axis(derived, state):
    """Any motion: the six efforts are the panel's (drag + K_W(B) lift at r_f, in the fin's
    flow) and the carry-over's (K_B(W), on the axis, normal to the body's flow) summed;
    K is the panel's alone."""
    *nu, deltas = state
    deltas = np.array(deltas) * DEG
    e = fin_efforts(derived.fins, *nu, deltas)
    kwb, kbw = split(derived)
    both = efforts_numpy(derived, *nu, deltas, kwb, kbw)
    panel = efforts_numpy(derived, *nu, deltas, kwb)
    np.testing.assert_allclose(e, both, rtol=1e-7, atol=1e-10)
    assert e[3] == pytest.approx(panel[3], rel=1e-7, abs=1e-10)
    whole = efforts_numpy(derived, *nu, deltas, derived.fin_info["K"])
    assert abs(panel[3] - whole[3]) > 1e-4  # the whole lift would roll otherwise


def test_fin_lift_does_no_work(derived):
    """Without drag (no profile or induced drag, stall out of reach) the fins' efforts do no
    work on the motion through the water, P = X u_r + Y v_r + Z w_r + K p + M q + N r = 0,
    over many random states (reversed flow, surfaced and piercing fins, any attitude, any
    rates).  The carry-over taken normal to the fin's flow without its roll moment gave
    +0.37 W at p = 1 rad/s, u = 1 m/s; with drag the fins only take energy."""
    F = np.ascontiguousarray(derived.fins).copy()
    Fd = F.copy()
    F[:, M.FCD0] = 0.0
    F[:, M.FOSW] = 1e300
    F[:, M.FAST] = 10.0
    rng = np.random.default_rng(11)
    x = np.zeros(M.NX)
    worst = 0.0
    for k in range(3000):
        ur = rng.uniform(-2.0, 2.0)
        vr, wr, p, q, r = rng.normal(0.0, 0.5, 5)
        z = rng.choice([10.0, 0.05, 0.0, -0.1])
        quat = rng.normal(size=4)
        R = M.rotation(*(quat / np.linalg.norm(quat)))
        x[M.I_FIN:M.I_FIN + 4] = rng.uniform(-0.5, 0.5, 4)
        nu = np.array([ur, vr, wr, p, q, r])
        e = np.array(M.fin_efforts(ur, vr, wr, p, q, r, z, R, x, F, 4, RHO))
        scale = np.abs(e) @ np.abs(nu) + 1e-12
        worst = max(worst, abs(e @ nu) / scale)
        ed = np.array(M.fin_efforts(ur, vr, wr, p, q, r, z, R, x, Fd, 4, RHO))
        assert ed @ nu <= 1e-12 * (np.abs(ed) @ np.abs(nu) + 1e-12)   # drag takes, never gives
    assert worst < 1e-12
    e = np.array(M.fin_efforts(1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 10.0, LEVEL, np.zeros(M.NX), F, 4, RHO))
    assert abs(e[0] * 1.0 + e[3] * 1.0) < 1e-12      # the reviewer's case: rolling at 1 rad/s


def test_reversed_flow_and_surfaced_fins_roll_with_the_panel_share(derived):
    """Astern and with fins piercing the surface the same split holds: the lift part of
    K scales by K_W(B)/K_int, the drag part stays (pure roll deflection: lift only
    rolls; the roll rate's inflow adds drag along n, which rolls too)."""
    F = np.ascontiguousarray(derived.fins)
    F1 = F.copy()
    F1[:, M.FKWB_RATIO] = 1.0
    F0 = F.copy()
    F0[:, M.FKWB_RATIO] = 0.0  # drag alone rolls
    s = F[0, M.FKWB_RATIO]
    for ur, z, p in ((-1.2, 10.0, 0.0), (-1.2, 10.0, 0.3), (1.3, 0.02, 0.0), (1.3, 0.02, -0.4)):
        deltas = np.full(4, 12.0 * DEG)
        k = fin_efforts(F, ur, 0.0, 0.0, p, 0.0, 0.0, deltas, z=z)[3]
        k1 = fin_efforts(F1, ur, 0.0, 0.0, p, 0.0, 0.0, deltas, z=z)[3]
        k0 = fin_efforts(F0, ur, 0.0, 0.0, p, 0.0, 0.0, deltas, z=z)[3]
        assert abs(k1 - k0) > 1e-3
        assert k == pytest.approx(k0 + s * (k1 - k0), rel=1e-12, abs=1e-14)
        if p == 0.0:
            assert k0 == pytest.approx(0.0, abs=1e-14)  # a pure deflection: no drag roll


def test_roll_damping_drops_by_about_the_panel_share(derived):
    """The fins' roll damping dK/dp at 1 m/s, deflections zero: the roll rate's inflow
    loads the panels (lift; the drag's part along n is small); with the panel share
    the lift part is K_W(B)/K_int of the former."""
    F = np.ascontiguousarray(derived.fins)
    F1 = F.copy()
    F1[:, M.FKWB_RATIO] = 1.0
    h = 1e-4
    z4 = np.zeros(4)

    def kp(T):
        return (fin_efforts(T, 1.0, 0.0, 0.0, h, 0.0, 0.0, z4)[3] - fin_efforts(T, 1.0, 0.0, 0.0, -h, 0.0, 0.0, z4)[3]) / (2 * h)

    F0 = F.copy()
    F0[:, M.FKWB_RATIO] = 0.0  # the drag's part alone
    new, old, drag = kp(F), kp(F1), kp(F0)
    s = derived.fin_info["K_WB"] / derived.fin_info["K"]
    assert new < 0.0 and old < 0.0 and abs(drag) < 0.01 * abs(old)
    assert new == pytest.approx(drag + s * (old - drag), rel=1e-6)
    assert new / old == pytest.approx(s, rel=5e-3)


def test_the_carry_over_is_continuous_where_the_body_and_the_fin_see_opposite_flows(derived):
    """u_r through 0 while the fin's own u_l = u_r + q z_f - r y_f is not (a fast roll or
    yaw): the carry-over takes the panel's sense of circulation, so X does not jump (it
    jumped by 17.5 N at p = 1.7 rad/s when its sign followed u_r)."""
    F = np.ascontiguousarray(derived.fins)
    x = np.zeros(M.NX)
    x[M.I_FIN:M.I_FIN + 4] = np.radians([10.0, -5.0, 8.0, 3.0])
    for p, q, r in ((1.7, 0.4, -0.6), (0.2, -0.3, 0.5), (0.0, 1.2, 0.0)):
        a = np.array(M.fin_efforts(1e-9, 0.1, -0.05, p, q, r, 10.0, LEVEL, x, F, 4, RHO))
        b = np.array(M.fin_efforts(-1e-9, 0.1, -0.05, p, q, r, 10.0, LEVEL, x, F, 4, RHO))
        assert np.max(np.abs(a - b)) < 1e-3, (p, q, r, a - b)    # (a jump was 0.07 N at 0.2 rad/s)
