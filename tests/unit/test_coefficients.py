"""Pieces of the coefficient estimator against textbook values (paper Eqs. 4-8)."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from services.simulator import coefficients as C
from services.simulator.model import VehicleModel
from services.simulator.vehicle import load_vehicle

RHO = 1025.0


def test_ittc57_line():
    assert C.ittc57_cf(1e6) == pytest.approx(0.075 / 16)
    assert C.ittc57_cf(1e7) == pytest.approx(0.075 / 25)


def test_hoerner_form_factors():
    assert C.hoerner_body_form_factor(0.1) == pytest.approx(1 + 1.5 * 0.1**1.5 + 7e-3)
    assert C.hoerner_section_form_factor(0.12) == pytest.approx(1 + 0.24 + 60 * 0.12**4)


@pytest.mark.parametrize("ratio,k1,k2,kp", [
    # Lamb (1932), Art. 373; Newman (1977) Table 4.1: prolate spheroids, a/b
    (1.0, 0.500, 0.500, 0.000),
    (2.0, 0.210, 0.704, 0.240),
    (3.99, 0.082, 0.860, 0.608),
    (4.99, 0.059, 0.895, 0.701),
    (9.97, 0.021, 0.960, 0.883),
])
def test_lamb_k_factors(ratio, k1, k2, kp):
    got = C.lamb_k_factors(2.0 * ratio, 2.0)
    assert got == pytest.approx((k1, k2, kp), abs=2e-3)


def _spheroid_strips(a, b, n=400):
    x, w = np.polynomial.legendre.leggauss(n)
    x, w = a * x, a * w
    r = b * np.sqrt(np.clip(1 - (x / a) ** 2, 0, None))
    return x, w, r


def test_sphere_added_mass():
    R = 0.3
    x, w, r = _spheroid_strips(R, R)
    k1, k2, kp = C.lamb_k_factors(2 * R, 2 * R)
    am = C.strip_added_mass(x, w, r, RHO, k1, k2, kp)
    vol = 4 / 3 * math.pi * R**3
    # a sphere's added mass is half the displaced mass, in every direction
    assert am["Xudot"] == pytest.approx(-0.5 * RHO * vol, rel=1e-6)
    assert am["Yvdot"] == pytest.approx(-0.5 * RHO * vol, rel=1e-6)
    assert am["Nrdot"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("ratio", [3.0, 7.6])
def test_prolate_spheroid_added_mass(ratio):
    """Strip theory with Lamb's correction is exact for a spheroid: compare with the
    closed form (k rho V, k' I_fluid)."""
    b = 0.117
    a = ratio * b
    x, w, r = _spheroid_strips(a, b)
    k1, k2, kp = C.lamb_k_factors(2 * a, 2 * b)
    am = C.strip_added_mass(x, w, r, RHO, k1, k2, kp)
    X, Y, N = C.spheroid_added_mass(2 * a, 2 * b, RHO)
    assert am["Xudot"] == pytest.approx(X, rel=1e-6)
    assert am["Yvdot"] == pytest.approx(Y, rel=1e-6)
    assert am["Nrdot"] == pytest.approx(N, rel=1e-6)
    assert abs(am["Yrdot"]) < 1e-9 * abs(Y)  # fore-aft symmetric body: no cross term


def test_lift_slope_limits():
    # slender-wing theory at small aspect ratio: CLa -> pi A / 2
    assert C.lift_slope(0.05, 0.0, 1.0) == pytest.approx(math.pi * 0.05 / 2, rel=0.01)
    # high aspect ratio: -> 2 pi kappa... bounded by the section slope
    assert C.lift_slope(1000.0, 0.0, 1.0) == pytest.approx(2 * math.pi, rel=0.01)
    # DATCOM at A = 2, kappa = 0.9, unswept: 2 pi 2 / (2 + sqrt(4/0.81 + 4))
    assert C.lift_slope(2.0, 0.0, 0.9) == pytest.approx(4 * math.pi / (2 + math.sqrt(4 / 0.81 + 4)))
    # sweep lowers it
    assert C.lift_slope(2.0, math.radians(40), 0.9) < C.lift_slope(2.0, 0.0, 0.9)


def test_interference_factors():
    kwb, kbw, kd = C.interference_factors(0.0, 1.0)
    assert (kwb, kbw, kd) == (1.0, 0.0, 1.0)
    # Pitts, Nielsen & Kaattari (1957), Fig. 4: r/s = 0.5 -> K_W(B) ~ 1.45, K_B(W) ~ 0.80
    kwb, kbw, kd = C.interference_factors(0.5, 1.0)
    assert kwb == pytest.approx(1.45, abs=0.01)
    assert kbw == pytest.approx(0.80, abs=0.01)
    assert kwb + kbw == pytest.approx(2.25)
    # monotone in r/s
    ks = [C.interference_factors(lam, 1.0)[0] for lam in (0.1, 0.3, 0.5, 0.7)]
    assert ks == sorted(ks)


def test_jorgensen_normal_force():
    # at 90 deg only the viscous cross-flow term remains: eta Cdc Sp/Sref
    cn = C.jorgensen_body_normal_force(math.pi / 2, 0.01, 0.4, 0.04, 0.66, 1.2)
    assert cn == pytest.approx(0.66 * 1.2 * 0.4 / 0.04, rel=1e-9)
    # at small alpha the base term dominates: ~ 2 a Sb/Sref
    a = 1e-4
    assert C.jorgensen_body_normal_force(a, 0.01, 0.4, 0.04, 0.66, 1.2) == pytest.approx(2 * a * 0.25, rel=5e-3)
    assert C.jorgensen_eta(7.6) == pytest.approx(0.63 + (0.68 - 0.63) * 2.6 / 5)


def test_fin_lift_stalls():
    cla, A = 2.7, 2.2
    a_st = C.stall_angle(A, 1e5)
    a = np.radians(np.linspace(0, 40, 401))
    cl = C.fin_lift_coefficient(a, cla, A, a_st)
    i = int(np.argmax(cl))
    assert a[i] == pytest.approx(a_st, abs=math.radians(0.2))  # maximum lift at stall
    assert cl[-1] < cl[i]  # lift falls after stall
    assert np.all(np.diff(cl[: i + 1]) > 0)
    # odd in alpha
    assert C.fin_lift_coefficient(-0.1, cla, A, a_st) == pytest.approx(-C.fin_lift_coefficient(0.1, cla, A, a_st))
    # and the model's compiled twin agrees
    from services.simulator.model import fin_lift_coefficient_nb

    for ai in (0.05, 0.2, 0.5, -0.3):
        assert fin_lift_coefficient_nb(ai, cla, A, a_st) == pytest.approx(float(C.fin_lift_coefficient(ai, cla, A, a_st)), rel=1e-9)
    # stall comes later for lower aspect ratio and higher Reynolds number (Whicker & Fehlner)
    assert C.stall_angle(1.0, 1e6) > C.stall_angle(3.0, 1e6)
    assert C.stall_angle(2.0, 1e6) > C.stall_angle(2.0, 1e5)


def test_a_fin_past_stall_keeps_the_flat_plates_normal_force():
    """Past stall the lift falls toward CN90 sin a cos a; without the matching drag the fin's
    normal force fell with it (0.02 at 90 deg instead of ~1.2: a fin in cross flow held
    nothing, the vehicle drifting in a current or starting from rest had no fin damping)."""
    from services.simulator.model import fin_drag_coefficient_nb

    cla, A, cd0, e = 2.7, 2.2, 0.015, 0.9
    a_st = C.stall_angle(A, 1e5)
    a = np.radians(np.linspace(0.5, 89.5, 179))
    cl = C.fin_lift_coefficient(a, cla, A, a_st)
    cd = C.fin_drag_coefficient(a, cl, cd0, e, A, a_st)
    cn = cl * np.cos(a) + cd * np.sin(a)                      # normal to the fin's plane
    assert cn[-1] == pytest.approx(C.FLAT_PLATE_CN + cd0, rel=0.01)   # broadside: a flat plate
    post = a > a_st + math.radians(10)
    assert np.all(cn[post] >= 0.9 * C.FLAT_PLATE_CN * np.sin(a[post]))
    below = a <= a_st                                          # below stall: profile + induced, as before
    assert cd[below] == pytest.approx(cd0 + cl[below] ** 2 / (math.pi * e * A))
    for ai in (0.1, a_st + 0.01, 1.2, -1.0):                  # the model's compiled twin agrees
        cli = float(C.fin_lift_coefficient(ai, cla, A, a_st))
        assert fin_drag_coefficient_nb(ai, cli, cd0, e, A, a_st) == pytest.approx(
            float(C.fin_drag_coefficient(ai, cli, cd0, e, A, a_st)), rel=1e-12)


@pytest.fixture(scope="module")
def pirajuba():
    return VehicleModel(load_vehicle())


def test_quasi_linear_signs_follow_prestero(pirajuba):
    """Prestero (2001) REMUS signs: damping negative, rudder force positive at the stern."""
    q = C.quasi_linear(pirajuba)
    for k in ("Xudot", "Yvdot", "Zwdot", "Kpdot", "Mqdot", "Nrdot", "Xuu", "Yuv", "Zuw", "Muq", "Nur",
              "Nuudr", "Muuds", "Zuuds", "Yvv", "Zww", "Kpp", "Kup", "Nuva"):
        assert q[k] < 0, k
    for k in ("Yur", "Yuudr", "Yrdot", "Muwa"):
        assert q[k] > 0, k
    # symmetries of a body of revolution with a '+' tail: C_Y = C_Z = -C_FN, C_M = -C_N (Eqs. 5-6)
    assert q["Yuv"] == pytest.approx(q["Zuw"])
    assert q["Nuv"] == pytest.approx(-q["Muw"])
    assert q["Yur"] == pytest.approx(-q["Zuq"])
    assert q["Nur"] == pytest.approx(q["Muq"])
    assert q["Yuudr"] == pytest.approx(-q["Zuuds"])
    assert q["Nuudr"] == pytest.approx(q["Muuds"])
    # the Munk moment is the added masses' difference (Prestero Eq. 3.33)
    assert q["Muwa"] == pytest.approx(-(q["Zwdot"] - q["Xudot"]), rel=1e-6)
    assert q["Nuva"] == pytest.approx(-(q["Xudot"] - q["Yvdot"]), rel=1e-6)


def test_axial_drag_from_friction(pirajuba):
    d = pirajuba.d
    q = C.quasi_linear(pirajuba)
    hull = 0.5 * d.rho * d.extra["wetted_area"] * d.extra["cf"] * d.extra["form_factor"]
    # total = hull friction and form + the fins' profile drag (4 fins, both faces)
    fins = 0.5 * d.rho * 4 * d.fin_info["area"] * d.fin_info["cd0"]
    assert -q["Xuu"] == pytest.approx(hull + fins, rel=0.01)


def test_coefficients_cli_json():
    out = subprocess.run([sys.executable, "-m", "services.cli", "vehicle", "coefficients", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    co = rep["coefficients"]
    for k in ("Xuu", "Xudot", "Yvdot", "Zwdot", "Kpdot", "Mqdot", "Nrdot", "Yrdot", "Zqdot", "Yuv", "Zuw",
              "Muw", "Nuv", "Yur", "Zuq", "Muq", "Nur", "Yuudr", "Zuuds", "Muuds", "Nuudr", "Kpp"):
        assert isinstance(co[k], float) and math.isfinite(co[k]), k
    assert rep["fins"]["K"] > 1.0


def test_buoyancy_has_no_step_where_the_station_sum_takes_over_near_the_surface(tmp_path):
    """With [buoyancy] cb away from the hull's centroid, deep down buoyancy acted at the CB
    and, within the stations' reach of the surface, at the hull's centroid: a pitch-moment
    step of ~11 N m at 1 m depth for a CB 17 mm aft."""
    import re as _re

    from services.simulator import model as M
    from services.simulator.geometry import hull_properties
    from services.simulator.vehicle import DEFAULT_VEHICLE, load_vehicle

    base = load_vehicle(None)
    x_c = float(hull_properties(base.hull).x_cb)
    text = DEFAULT_VEHICLE.read_text()
    text, n = _re.subn(r"(?m)^\[buoyancy\]\n", f"[buoyancy]\ncb = [{x_c + 0.017}, 0.0, 0.0]\n", text)
    assert n == 1
    f = tmp_path / "aft_cb.toml"
    f.write_text(text)
    mod = M.VehicleModel(load_vehicle(f))
    P, st, rho = mod.P, mod.st, mod.d.rho
    R = np.array([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0])
    reach = P[M.P_REACH]
    ones = np.ones(M.W_FRAC + st.shape[0])
    deep = M.hydrostatic_efforts(reach + 0.01, R, P, st, rho, 9.81, False, ones)
    shallow = M.hydrostatic_efforts(reach - 0.01, R, P, st, rho, 9.81, True, ones)   # every station immersed
    assert shallow[4] == pytest.approx(deep[4], abs=0.05), (shallow[4], deep[4])     # M, N m
    assert shallow[2] == pytest.approx(deep[2], rel=1e-6)
