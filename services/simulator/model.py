"""Equations of motion of the vehicle (paper §4.1, Eqs. 1-9) and its actuators (§4.4).

    [m_ij + A_ij] [V_dot, w_dot] + F_I = F_H + F_G + F_B + F_T         (1)

with F_I the rigid-body inertial efforts of Eq. (3) plus the added-mass
(Munk/Kirchhoff) inertial efforts, F_H the hydrodynamic efforts of Eq. (4) built
as Eqs. (7)-(8): body + K_int * fins (K_int: the body-fin interference
factor, not the roll moment K), F_G + F_B the hydrostatics of Eq. (9) (with
the free surface: buoyancy follows the immersed part, taken against the local
wave surface, ``surface_plane``), F_T the propeller.
Every hydrodynamic effort uses the velocity relative to the water; the
current, the wave orbital velocity/acceleration (at the CB deep, averaged along
the hull near the surface, ``water_motion``) and the free surface over the hull
(elevation and slope) enter through ``env``.

Attitude is a unit quaternion, so the kinematics stay finite through
theta = +-90 deg.  Fixed-step RK4 is compiled with numba (the level of compiled
model code); ``derivatives`` is also exposed for the scipy reference.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .coefficients import FLAT_PLATE_CN, FIN_CROSSFLOW_CD, STALL_WIDTH, Derived, estimate
from .vehicle import Vehicle

# fastmath: fused multiply-add, reciprocal and approximate functions; no "nnan"/"ninf"
# (NaN checks stay valid) and no "reassoc" (sums keep their order)
FASTMATH = {"contract", "arcp", "afn", "nsz"}
# command vector: rudder, elevator, roll, propeller speed, then per-fin overrides
C_HOLD, C_ANGLE = 4, 4 + 4  # flags (0/1) and angles (rad) of fins 1..4
NCMD = 4 + 2 * 4
EPS_V = 1e-3  # m/s, smoothing of |cross-flow| at zero
EPS_A = 0.005  # rad, smoothing of a|a| in the fins' nonlinear lift at zero
NX = 22  # state length: nu(6) pos(3) quat(4) fin angles(4) fin rates(4) prop rps(1)
NF = 4  # fins in the state vector (vehicles with fewer fins leave the rest at zero)
I_NU, I_POS, I_QUAT, I_FIN, I_FINRATE, I_PROP = 0, 6, 9, 13, 17, 21


class ENV:
    """Indices of the environment vector (docs/CONTRACTS.md): water velocity and
    material acceleration Du/Dt at the CB (NED), rho, g; the free surface over the hull as a plane,
    elevation over the CB (m, up positive) and slope (d eta/dN, d eta/dE); the hull the
    model declares for the next ``Environment.fill`` (its horizontal axis (R e_x)_N,
    (R e_x)_E and half-length, written by ``rk4_step``); the water velocity and
    acceleration averaged along the hull (NED), which the model uses near the surface.
    An env of the older 8-long layout is still accepted (mean level, no hull average)."""
    VN, VE, VD, AN, AE, AD, RHO, G, ETA, ETA_N, ETA_E, HULL_N, HULL_E, HULL_L = range(14)
    VN_H, VE_H, VD_H, AN_H, AE_H, AD_H = range(14, 20)
    SIZE = 20


def make_env(rho=1025.0, current_ned=(0.0, 0.0, 0.0), accel_ned=(0.0, 0.0, 0.0), g=9.80665, eta=0.0,
             eta_slope=(0.0, 0.0)):
    """An env vector; the water's velocity and acceleration are uniform (the hull's
    average is the CB's value), the surface the plane eta + eta_slope . (N, E)."""
    e = np.zeros(ENV.SIZE)
    e[0:3] = current_ned
    e[3:6] = accel_ned
    e[ENV.RHO] = rho
    e[ENV.G] = g
    e[ENV.ETA] = eta
    e[ENV.ETA_N:ENV.ETA_E + 1] = eta_slope
    e[ENV.VN_H:ENV.VD_H + 1] = current_ned
    e[ENV.AN_H:ENV.AD_H + 1] = accel_ned
    return e


# fin table columns
FX, FGAM, FRCP, FAREA, FCLA, FKINT, FAST, FCD0, FAE, FOSW, FKD, FSIN, FCOS, FROOT, FTIP, FKWB_RATIO = range(16)
FIN_NCOL = 16


def fin_row(x, gamma, r_cp, area, cla, K_int, a_stall, cd0, ae, oswald, k_delta_ratio=1.0, r_root=None, r_tip=None,
            K_WB=None):
    """One fin's row of the fin table.  ``K_int``: the body-fin interference factor
    of incidence, K_W(B) + K_B(W); ``k_delta_ratio``: k_int / K_int, that of
    deflection, k_int = k_W(B) + k_B(W), over it (see ``fin_force``).  ``r_root``,
    ``r_tip``: radial extent of the fin (m from the hull axis; default r_cp for
    both, a fin with no span to pierce the surface gradually).  ``K_WB``: the fin
    panel's own share K_W(B) of K_int, the only part of the lift with a roll moment
    (``fin_efforts``); stored as K_W(B) / K_int (column FKWB_RATIO).  Default K_int
    (ratio 1: the whole lift rolls, the fin table of a caller that does not give it)."""
    r = np.zeros(FIN_NCOL)
    r_root = r_cp if r_root is None else r_root
    r_tip = r_cp if r_tip is None else r_tip
    if not r_root <= r_cp <= r_tip:
        raise ValueError(f"fin: centre of pressure r_cp = {r_cp} m is not between root {r_root} m and tip {r_tip} m")
    kwb_ratio = 1.0 if K_WB is None else K_WB / K_int
    r[[FX, FGAM, FRCP, FAREA, FCLA, FKINT, FAST, FCD0, FAE, FOSW, FKD, FROOT, FTIP, FKWB_RATIO]] = [
        x, gamma, r_cp, area, cla, K_int, a_stall, cd0, ae, oswald, k_delta_ratio, r_root, r_tip, kwb_ratio]
    r[FSIN], r[FCOS] = math.sin(gamma), math.cos(gamma)
    return r


# scalar parameter vector
(P_M, P_VOL, P_XG, P_YG, P_ZG, P_XB, P_YB, P_ZB, P_XUU, P_SB, P_XBASE, P_RADIUS,
 P_PD, P_PX, P_WAKE, P_TDED, P_J0, P_NMAX, P_TAU, P_PMAX,
 P_WN, P_ZETA, P_DMAX, P_RMAX, P_NFIN,
 P_HYDRO, P_STATIC, P_PROP, P_ADDED, P_ACT, P_REACH, P_LHULL) = range(32)
NP = 32
W_FRAC = 6 + NF  # work vector: efforts(6), commanded fins(NF), station immersion(n)


# ---------------------------------------------------------------------------
# Efforts, one function each.  All in body axes at the origin (the CB).
# ---------------------------------------------------------------------------
@njit(cache=True, fastmath=FASTMATH, inline="always")
def rigid_body_inertial_efforts(u, v, w, p, q, r, m, xg, yg, zg, I):
    """Paper Eq. (3): F_I of the rigid body, with the CG offset and products of
    inertia.  ``I`` is the inertia tensor about the origin (I[0,1] = -I_XY ...)."""
    X = m * (-v * r + w * q - xg * (q * q + r * r) + yg * p * q + zg * p * r)
    Y = m * (-w * p + u * r - yg * (r * r + p * p) + zg * q * r + xg * p * q)
    Z = m * (-u * q + v * p - zg * (p * p + q * q) + xg * p * r + yg * q * r)
    # omega x (I omega): equals Eq. (3)'s rotational terms written with the tensor
    h1 = I[0, 0] * p + I[0, 1] * q + I[0, 2] * r
    h2 = I[1, 0] * p + I[1, 1] * q + I[1, 2] * r
    h3 = I[2, 0] * p + I[2, 1] * q + I[2, 2] * r
    K = m * (yg * (-u * q + v * p) - zg * (-w * p + u * r)) + (q * h3 - r * h2)
    M = m * (zg * (-v * r + w * q) - xg * (-u * q + v * p)) + (r * h1 - p * h3)
    N = m * (xg * (-w * p + u * r) - yg * (-v * r + w * q)) + (p * h2 - q * h1)
    return X, Y, Z, K, M, N


@njit(cache=True, fastmath=FASTMATH, inline="always")
def added_mass_inertial_efforts(ur, vr, wr, p, q, r, MA):
    """Added-mass inertial efforts (Kirchhoff; Fossen 2021 Eq. 6.50): with the
    fluid momentum P = A11 v + A12 w and L = A21 v + A22 w,
    F = [w x P ; v x P + w x L].  They contain the Munk moment, i.e. the
    potential term of Jorgensen's body moment, (k2 - k1) V sin 2a."""
    # the added-mass matrix of a body of revolution with fins (strip theory) has
    # only these entries (Eq. 2, right matrix): A11 A22 A26 A33 A35 A44 A53 A55 A62 A66
    P1 = MA[0, 0] * ur
    P2 = MA[1, 1] * vr + MA[1, 5] * r
    P3 = MA[2, 2] * wr + MA[2, 4] * q
    L1 = MA[3, 3] * p
    L2 = MA[4, 2] * wr + MA[4, 4] * q
    L3 = MA[5, 1] * vr + MA[5, 5] * r
    X = q * P3 - r * P2
    Y = r * P1 - p * P3
    Z = p * P2 - q * P1
    K = (vr * P3 - wr * P2) + (q * L3 - r * L2)
    M = (wr * P1 - ur * P3) + (r * L1 - p * L3)
    N = (ur * P2 - vr * P1) + (p * L2 - q * L1)
    return X, Y, Z, K, M, N


@njit(cache=True, fastmath=FASTMATH, inline="always")
def immersed_fraction(depth, radius):
    """Fraction of a circular section of ``radius`` below the free surface when its
    centre is at ``depth`` (positive down): the circular segment's area."""
    if depth >= radius:
        return 1.0
    if depth <= -radius:
        return 0.0
    h = depth + radius  # immersed height
    c = 1.0 - h / radius
    th = 2.0 * math.acos(c)
    return (th - math.sin(th)) / (2.0 * math.pi)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def surface_plane(zpos, R, env, P):
    """The free surface over the hull, a plane: eta(r) ~ eta_h + (d eta_h/dN, d eta_h/dE) .
    (horizontal NED offset of r from the CB), from ``env`` (ENV.ETA, ENV.ETA_N, ENV.ETA_E).
    A point r (body axes, about the CB) is then at the depth below the local surface
    (z down, eta up)

        d(r) = z + eta(r) = z_s + (R^T n) . r,   z_s = z + eta_h,   n = (eta_N, eta_E, 1),

    so the returned ``Rs`` is R with its third row (R^T e_z, which only the immersion
    uses in fins and stations) replaced by R^T n; the gravity and the buoyancy keep
    R^T e_z: the buoyancy of the volume under the local surface is vertical.  Still
    water (or an 8-long env): z_s = z and Rs = R exactly.

    Why a plane, not eta summed at each station: the exact sums are components x
    stations cosines per derivatives call, 120 x 24 on Pirajuba: measured in-process
    (timeit, best of 5-15 repeats, this 2-CPU machine at load ~2) 23 us a call, 92 us per RK4
    step, against 0.37 us for a whole derivatives call deep and 0.52-0.66 us at the
    surface (compiled loop; ~1.3 us called from Python), ~2 us for the whole step;
    and the kernel has only ``env``, no wave components.  ``Environment.fill`` sums
    the plane over the same components as the orbital kinematics, once per step
    (+2.3 us: 6.9 us instead of 4.6 us for 120 components): each component's
    least-squares line along the hull the model declared (half-length l =
    P_LHULL, environment.hull_sums).  For waves long against the hull (k l << 1)
    that is the elevation and slope at the CB, the first-order expansion about it,
    exact to O((k l)^2) (its error at the hull's ends, a (k L/2)^2 / 2: 0.0016 a in a
    100 m swell, 0.16 a at lambda = 10 m): the waves in which a surfaced hull heaves and pitches
    with the surface, where the effect matters.  A wave shorter than the hull is
    averaged out instead: the expansion about the CB would apply its eta_0 and its
    full slope (k a) to the whole hull, a spurious heave and pitch forcing that
    the hull does not feel.

    Also returns ``ztest``: a depth no station can be shallower than,
    z + min(eta_h, 0) - x_max (|eta_N| + |eta_E|) with x_max = P_REACH - P_RADIUS the
    stations' largest arm; deeper than P_REACH every station is immersed under the
    plane (|(R^T n)_x| <= 1 + |eta_N| + |eta_E|), so the closed-form buoyancy holds.
    It is never deeper than z, so every state the mean-level test called shallow
    stays shallow; in still water it is z itself (bit for bit the test before).
    min(eta_h, 0) rather than the sea's bound max|eta| (``Environment.wave_bound``):
    the local elevation is known here, and |eta_h| <= the bound: the results are the
    mean-level model's, bit for bit, wherever ztest >= P_REACH (deeper than
    P_REACH + |eta_h| + x_max |grad eta_h|, at most P_REACH + wave_bound + x_max
    sum a k), and in still water everywhere.  (Keeping the closed form also where a
    trough brings ztest < P_REACH <= z but no station pierces the surface cost the
    deep step 10-15 %, measured: a second test in the station loop; there the sums
    differ from the closed form by rounding, ~1e-16 relative.)"""
    if env.shape[0] > 10:  # ENV.ETA_E: the surface is given
        eta0, en, ee = env[8], env[9], env[10]
    else:
        eta0 = en = ee = 0.0
    zs = zpos + eta0
    Rs = (R[0], R[1], R[2], R[3], R[4], R[5],
          R[6] + en * R[0] + ee * R[3], R[7] + en * R[1] + ee * R[4], R[8] + en * R[2] + ee * R[5])
    ztest = zpos + min(eta0, 0.0) - (P[P_REACH] - P[P_RADIUS]) * (abs(en) + abs(ee))
    return zs, Rs, ztest


@njit(cache=True, fastmath=FASTMATH, inline="always")
def station_immersion(zs, s6, ztest, P, st, wrk):
    """Each hull station's immersed fraction against the local surface, into
    ``wrk[W_FRAC:]``: station i's centre (x_i, 0, 0) is at depth z_s + s6 x_i, s6 =
    (R^T n)_x (``surface_plane``: zs = z_s, s6 = Rs[6], ztest).  Returns ``shallow``:
    False (every fraction 1, the closed form of Eq. (9)) when ztest >= P_REACH, True
    near the surface."""
    shallow = ztest < P[P_REACH]
    for i in range(st.shape[0]):
        wrk[W_FRAC + i] = immersed_fraction(zs + s6 * st[i, 0], st[i, 1]) if shallow else 1.0
    return shallow


@njit(cache=True, fastmath=FASTMATH, inline="always")
def water_motion(env, shallow):
    """The water's velocity and acceleration (NED) the hull moves in: near the surface
    (``shallow``) their average along the hull (ENV.VN_H..AD_H: a wave shorter than the
    hull pushes it little, as it lifts it little, ``surface_plane``), deep the CB's
    (ENV.VN..AD, the kinematics at the CB, bit for bit as before the hull average).  At
    the depth where the choice switches (z >= P_REACH = 1.05 m on Pirajuba) the two
    differ by at most (1 - sin(k l)/(k l)) e^(-k P_REACH) <= 4 % of a component's
    surface value (at lambda = 3.6 m; long waves are not averaged, short ones have
    decayed).  An env without the hull average: the CB's."""
    if shallow and env.shape[0] > 19:
        return env[14], env[15], env[16], env[17], env[18], env[19]
    return env[0], env[1], env[2], env[3], env[4], env[5]


@njit(cache=True, fastmath=FASTMATH, inline="always")
def hydrostatic_efforts(zpos, R, P, st, rho, g, shallow, frac):
    """Paper Eq. (9): gravity and buoyancy, with the Euler-angle terms written as
    the third row of the rotation matrix: (-sin th, sin ph cos th, cos ph cos th)
    = R^T e_z.  Near the surface the buoyancy is integrated over the immersed
    part of each station (the free surface), so the vehicle floats.  The immersed
    fractions ``frac`` are each station's against the local wave surface
    (``surface_plane``): a station under a crest displaces more, under a trough
    less, which is the wave's own buoyancy, rho g A_wp eta to first order, and
    its moment along the hull; the buoyancy stays vertical (-rho g f_i V_i e_z)."""
    gx, gy, gz = R[6], R[7], R[8]  # R^T e_z
    m, xg, yg, zg = P[P_M], P[P_XG], P[P_YG], P[P_ZG]
    W = m * g
    Fx, Fy, Fz = W * gx, W * gy, W * gz
    Kx = yg * Fz - zg * Fy
    My = zg * Fx - xg * Fz
    Nz = xg * Fy - yg * Fx
    # buoyancy: closed form when every station is deep enough
    n = st.shape[0]
    if not shallow:
        B = rho * P[P_VOL] * g
        xb, yb, zb = P[P_XB], P[P_YB], P[P_ZB]
        Fx -= B * gx
        Fy -= B * gy
        Fz -= B * gz
        Kx -= yb * (B * gz) - zb * (B * gy)
        My -= zb * (B * gx) - xb * (B * gz)
        Nz -= xb * (B * gy) - yb * (B * gx)
    else:
        for i in range(n):
            xs = st[i, 5]                # the station's arm about the CB (coefficients: x_buoy)
            f = frac[W_FRAC + i]
            if f <= 0.0:
                continue
            B = rho * st[i, 3] * f * g
            Fx -= B * gx
            Fy -= B * gy
            Fz -= B * gz
            My -= -xs * (B * gz)
            Nz -= xs * (B * gy)
    return Fx, Fy, Fz, Kx, My, Nz


@njit(cache=True, fastmath=FASTMATH, inline="always")
def body_hydrodynamic_efforts(ur, vr, wr, p, q, r, P, st, rho, frac):
    """The body's part of Eqs. (4), (7), (8).

    Axial: X = -1/2 rho S_wet Cf (1+k) u|u| (ITTC-57, Hoerner form factor).
    Normal: Jorgensen (1977), viscous cross-flow eta Cdc (S_p/S_ref) sin^2 a
    integrated station by station with the local cross-flow (v + x r, w - x q),
    which also gives the body's damping in q and r; plus the potential term of
    the truncated base, (S_b/S_ref) sin 2a cos(a/2) at x_base.  The potential
    moment of the closed body is in the added-mass inertial efforts."""
    X = -rho * P[P_XUU] * ur * abs(ur)
    Y = 0.0
    Z = 0.0
    M = 0.0
    N = 0.0
    n = st.shape[0]
    for i in range(n):
        xs = st[i, 0]
        vl = vr + xs * r
        wl = wr - xs * q
        # |cross-flow|, smoothed below EPS_V so that the right-hand side stays smooth
        # (RK4 keeps its order through zero cross-flow); the effect is < 1e-6 N
        c = math.sqrt(vl * vl + wl * wl + EPS_V * EPS_V)
        k = -rho * st[i, 2] * c * frac[W_FRAC + i]
        fy = k * vl
        fz = k * wl
        Y += fy
        Z += fz
        M += -xs * fz
        N += xs * fy
    # base potential term (Jorgensen): normal force 1/2 rho V^2 S_b sin 2a cos(a/2)
    V2 = ur * ur + vr * vr + wr * wr
    if V2 > 1e-12 and P[P_SB] > 0.0:
        cross = math.sqrt(vr * vr + wr * wr)
        a = math.atan2(cross, abs(ur))
        cn = math.sin(2 * a) * math.cos(a / 2)
        if cross > 1e-12:
            fn = 0.5 * rho * V2 * P[P_SB] * cn
            fy = -fn * vr / cross
            fz = -fn * wr / cross
            xb = P[P_XBASE]
            Y += fy
            Z += fz
            M += -xb * fz
            N += xb * fy
    return X, Y, Z, 0.0, M, N


@njit(cache=True, fastmath=FASTMATH, inline="always")
def fin_lift_coefficient_nb(a, cla, ae, a_st):
    """Numba twin of ``coefficients.fin_lift_coefficient`` (a|a| smoothed at 0)."""
    aa = abs(a)
    if aa <= a_st:
        return cla * a + FIN_CROSSFLOW_CD / ae * a * math.sqrt(a * a + EPS_A * EPS_A)
    else:
        at_st = cla * a_st + FIN_CROSSFLOW_CD / ae * a_st * a_st
        post_st = FLAT_PLATE_CN * math.sin(a_st) * math.cos(a_st)
        cl = FLAT_PLATE_CN * math.sin(aa) * math.cos(aa) + (at_st - post_st) * math.exp(-(aa - a_st) / STALL_WIDTH)
    return cl if a >= 0 else -cl


@njit(cache=True, fastmath=FASTMATH, inline="always")
def fin_drag_coefficient_nb(a, cl, cd0, osw, ae, a_st):
    """Numba twin of ``coefficients.fin_drag_coefficient``: profile + induced drag, and
    beyond stall at least the flat plate's CN90 sin^2 a (its normal force's drag part)."""
    cd = cl * cl / (math.pi * osw * ae)
    aa = abs(a)
    if aa > a_st:
        plate = FLAT_PLATE_CN * math.sin(aa) * math.sin(aa)
        if plate > cd:
            cd = plate
    return cd0 + cd


@njit(cache=True, fastmath=FASTMATH, inline="always")
def fin_immersed_fraction(z0, dzds, r_root, r_tip):
    """Immersed fraction of a fin's span.  A point at radius s along the span is at
    depth z0 + dzds * s (z0: depth of the fin's station on the hull axis; dzds:
    the span direction's vertical component, R e_span . e_z).  The depth is linear
    along the span, so the immersed part is the share of [r_root, r_tip] below the
    surface: continuous as the fin pierces it (for a constant chord, the share of
    the area; a fin of no span is in or out at its centre)."""
    d0 = z0 + dzds * r_root
    d1 = z0 + dzds * r_tip
    if d0 >= 0.0 and d1 >= 0.0:
        return 1.0 if d0 + d1 > 0.0 else 0.0
    if d0 <= 0.0 and d1 <= 0.0:
        return 0.0
    return max(d0, d1) / (abs(d0) + abs(d1))


@njit(cache=True, fastmath=FASTMATH, inline="always")
def fin_force(ur, vr, wr, p, q, r, zpos, R, delta, F, i, k_lift, k_carry, rho):
    """One fin's hydrodynamic force, the fins' part of Eqs. (7)-(8): the lift
    k_lift * C_L(a_eq) q S and the drag C_D(a_eq) q S of fin ``i`` at deflection
    ``delta`` (rad), resolved in the fin's (x, n) plane: returns (f_x, f_n, f_x,B,
    f_n,B), N: the force along body x and along the fin plane's normal
    n = (0, cos g, sin g) acting at the fin's centre of pressure
    r_f = (x_f, r_cp sin g, -r_cp cos g), and the lift it carries over onto the body,
    k_carry * C_L(a_eq) q S (V_B / V_f), acting on the hull's axis at x_f
    (``fin_efforts``).

    The carry-over is the fin's circulation Gamma ~ V_f C_L c loading the body where it
    meets it, in the body's flow there, v_B = v_r + w x (x_f, 0, 0) (no roll part): by
    Kutta-Joukowski, rho v_B x Gamma, normal to v_B and of size V_B / V_f times the
    fin's lift share.  Normal to the flow where it acts, it does no work, as the
    panel's lift does not; taken normal to the fin's flow but applied on the axis (its
    roll moment left out), it fed energy into a rolling vehicle (+0.37 W at p = 1 rad/s,
    u = 1 m/s: a roll decay without hull drag gained 37 % of its kinetic energy).

    The fin sees the local flow (v_r + w x r_f) at the inflow angle a_in = atan(v_n / u).
    Slender-body theory (Pitts, Nielsen & Kaattari 1957) gives different
    interference for incidence, K_int = K_W(B) + K_B(W) (column FKINT), and for
    deflection, k_int = k_W(B) + k_B(W); the fin's lift is K_int * C_L(a_eq) with
    the equivalent angle a_eq = (k_int/K_int) delta - a_in (stall on a_eq), shared as
    k_lift = K_W(B), the panel's, and k_carry = K_B(W), the body's (``fin_efforts``; the
    hinge load takes the panel's alone, k_carry = 0).  Lift normal to the local flow, profile and
    induced drag along it (past stall at least the flat plate's CN90 sin^2 a_eq:
    coefficients.fin_drag_coefficient).  In reversed flow (u < 0: going astern) the
    fin is the mirror image in x of a fin at -delta in forward flow:
    a_eq = -(k_int/K_int) delta - a_in, the normal force keeps its sign, the axial
    one changes it; lift still does no work and drag only takes it, so a fin never
    feeds energy into the motion, whichever way the water flows.  The fin's
    immersion (it pierces the surface when surfaced) scales q S."""
    xf, rc = F[i, FX], F[i, FRCP]
    sg, cg = F[i, FSIN], F[i, FCOS]
    yf, zf = rc * sg, -rc * cg  # fin centre of pressure
    # normal to the fin plane, (0, cos g, sin g)
    ny, nz = cg, sg
    # local water velocity relative to the fin (body axes): v_r + w x r_f
    ul = ur + q * zf - r * yf
    vl = vr + r * xf - p * zf
    wl = wr + p * yf - q * xf
    vn = vl * ny + wl * nz
    V2 = ul * ul + vn * vn
    if V2 < 1e-12:
        return 0.0, 0.0, 0.0, 0.0
    # immersion of the fin (it pierces the surface when surfaced)
    imm = fin_immersed_fraction(zpos + R[6] * xf, R[7] * sg - R[8] * cg, F[i, FROOT], F[i, FTIP])
    Vf = math.sqrt(V2)
    a_in = math.atan2(vn, abs(ul))
    sgn = 1.0 if ul >= 0 else -1.0  # reversed flow: the mirror image in x
    dk = F[i, FKD] * delta
    a_eff = sgn * dk - a_in
    cl = fin_lift_coefficient_nb(a_eff, F[i, FCLA], F[i, FAE], F[i, FAST])
    cd = fin_drag_coefficient_nb(a_eff, cl, F[i, FCD0], F[i, FOSW], F[i, FAE], F[i, FAST])
    qS = 0.5 * rho * V2 * F[i, FAREA] * imm
    Lf = k_lift * qS * cl
    Df = qS * cd
    # flow direction of the fin relative to the water in the (x, n) plane: (ul, vn)/Vf
    # lift is perpendicular to it, (-sgn vn, |ul|)/Vf: +n for positive a_eff
    fx = -Df * ul / Vf - sgn * Lf * vn / Vf
    fn = -Df * vn / Vf + Lf * abs(ul) / Vf
    # the carry-over, normal to the body's flow at (x_f, 0, 0): (u_B, v_B,n) = (ur, (vr + r x_f)
    # n_y + (wr - q x_f) n_z), the lift share k_carry C_L q S times sgn (-v_B,n, u_B) / V_f
    ub = ur
    vnb = (vr + r * xf) * ny + (wr - q * xf) * nz
    # with the panel's sense of circulation (sgn: the sign of the fin's own u_l, as cl and the
    # mirror image take it), so that the carry-over is continuous where u_B and u_l differ in sign
    Gb = sgn * k_carry * qS * cl / Vf
    return fx, fn, -Gb * vnb, Gb * ub


@njit(cache=True, fastmath=FASTMATH, inline="always")
def fin_efforts(ur, vr, wr, p, q, r, zpos, R, x, F, nfin, rho):
    """The fins' part of Eqs. (7)-(8): K_int * C_FN_wing of each fin (K_int = K_W(B) +
    K_B(W), the lift of the fin and the lift it carries over onto the body), summed into
    (X, Y, Z, K, M, N) about the origin.

    ``fin_force`` with k_lift = K_W(B) (column FKINT x FKWB_RATIO) gives the fin panel's
    own force f_p, drag and lift, at its centre of pressure r_f: f_p and r_f x f_p.  With
    k_carry = K_B(W) it gives the carry-over f_B, lift on the hull, pressure normal to a
    circular body, whose line of action passes through its axis (slender-body theory,
    Pitts, Nielsen & Kaattari 1957, NACA Rep. 1307: the carry-over lift on a circular
    body has no roll moment about its axis): f_B at (x_f, 0, 0), normal to the body's
    flow there, adds (x_f, 0, 0) x f_B to M and N and nothing to K.

    ``zpos`` and the third row of ``R`` serve the fins' immersion only (``fin_force``):
    the dynamics pass the local surface's, z_s and R^T n of ``surface_plane``, so a fin
    pierces the wave surface, not the mean level."""
    X = Y = Z = K = M = N = 0.0
    for i in range(nfin):
        k_panel = F[i, FKINT] * F[i, FKWB_RATIO]
        fx, fn, fxb, fnb = fin_force(ur, vr, wr, p, q, r, zpos, R, x[I_FIN + i], F, i, k_panel,
                                     F[i, FKINT] - k_panel, rho)
        xf, rc = F[i, FX], F[i, FRCP]
        sg, cg = F[i, FSIN], F[i, FCOS]
        yf, zf = rc * sg, -rc * cg  # fin centre of pressure
        fy = fn * cg  # along n = (0, cos g, sin g)
        fz = fn * sg
        fyb = fnb * cg
        fzb = fnb * sg
        X += fx + fxb
        Y += fy + fyb
        Z += fz + fzb
        K += yf * fz - zf * fy  # the panel's alone (its axial force has no roll arm)
        M += zf * fx - xf * (fz + fzb)
        N += xf * (fy + fyb) - yf * fx
    return X, Y, Z, K, M, N


@njit(cache=True, fastmath=FASTMATH)
def fin_panel_normal_forces(ur, vr, wr, p, q, r, zpos, R, deltas, F, nfin, k_panel, rho, out):
    """Normal force on each fin's own panel, N (what loads its servo; sensors.Analog's
    hinge moment M_h = N_i * arm * c_bar).  The very ``fin_force`` of the dynamics
    (same local inflow with the vehicle's rotation and the current, equivalent
    angle, stall, flat plate past it, immersion), with the panel's lift
    k_lift = ``k_panel`` = K_W(B) (the body carry-over K_B(W) acts on the hull, not
    on the fin: Pitts, Nielsen & Kaattari 1957), resolved normal to the deflected
    chord, which lies at delta_i to body x in the fin's (x, n) plane:
    N_i = f_n cos(delta_i) - f_x sin(delta_i) (below stall ~ C_L cos a + C_D sin a;
    past it ~ CN90 sin a, the flat plate's).  Called outside the step (the
    simulator's step is ``fin_efforts``).  ``R``: the body -> NED rotation, row-major
    as ``rotation`` gives it (a 9-tuple or a 9-array); ``deltas``: the fin angles
    (rad); fills ``out[:nfin]`` (N)."""
    for i in range(nfin):
        d = deltas[i]
        fx, fn, _, _ = fin_force(ur, vr, wr, p, q, r, zpos, R, d, F, i, k_panel, 0.0, rho)
        out[i] = fn * math.cos(d) - fx * math.sin(d)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def kt_kq(J, kt, kq):
    a = 0.0
    b = 0.0
    for i in range(kt.shape[0] - 1, -1, -1):
        a = a * J + kt[i]
    for i in range(kq.shape[0] - 1, -1, -1):
        b = b * J + kq[i]
    return a, b


@njit(cache=True, fastmath=FASTMATH, inline="always")
def advance_ratio(ur, an, P):
    """(J, held): the advance ratio J = u_a / (|n| D), u_a = (1 - w) u_r, at |n| = ``an`` > 0,
    held inside [0, J0] (first-quadrant curves), and whether it was held."""
    J = (1.0 - P[P_WAKE]) * ur / (an * P[P_PD])
    if J < 0.0:
        return 0.0, True
    if J > P[P_J0]:
        return P[P_J0], True
    return J, False


@njit(cache=True, fastmath=FASTMATH, inline="always")
def propeller_efforts(ur, n, P, kt, kq, rho):
    """F_T (Lewis 1967): thrust (1 - t) rho n^2 D^4 KT(J) along x and the residual
    torque -rho n|n| D^5 KQ(J) about x, J = u_a / (n D), u_a = (1 - w) u_r.
    Returns (X, K, thrust, torque).  J is held inside [0, J0] (first quadrant
    curves; reversed rotation is mirrored)."""
    D = P[P_PD]
    if abs(n) < 1e-9:
        return 0.0, 0.0, 0.0, 0.0
    J, _ = advance_ratio(ur, abs(n), P)
    KT, KQ = kt_kq(J, kt, kq)
    D4 = D * D * D * D
    T = rho * n * abs(n) * D4 * KT
    Q = rho * n * abs(n) * D4 * D * KQ
    return (1.0 - P[P_TDED]) * T, -Q, T, Q


@njit(cache=True, fastmath=FASTMATH, inline="always")
def immersed_volume(P, st, shallow, frac):
    """Displaced volume V_sub (m^3) and its centroid's x about the centre of buoyancy,
    x_sub (m), near the free surface: V_sub = sum_i f_i V_i, x_sub = sum_i f_i V_i x_i / V_sub
    over the hull stations (V_i = pi R_i^2 w_i, f_i their immersed fraction, x_i their
    buoyancy arm x_buoy), the very sums of the buoyancy in ``hydrostatic_efforts``
    (Eq. 9).  Deep (not ``shallow``): the whole volume V at the CB, (V, 0)."""
    if not shallow:
        return P[P_VOL], 0.0
    v_sub = 0.0
    first = 0.0  # sum_i f_i V_i x_i
    for i in range(st.shape[0]):
        dv = st[i, 3] * frac[W_FRAC + i]
        v_sub += dv
        first += dv * st[i, 5]
    if v_sub <= 0.0:  # out of the water
        return 0.0, 0.0
    return v_sub, first / v_sub


@njit(cache=True, fastmath=FASTMATH, inline="always")
def fluid_acceleration_efforts(R, ax, ay, az, vcx, vcy, vcz, p, q, r, MA, vsub, xsub, rho):
    """Efforts of an accelerating water mass (waves; Fossen 2021 §10.3), body axes:

    Froude-Krylov, F_FK = rho V_sub a_f (a_f = R^T a, a the water's material acceleration
    Du/Dt = du/dt + (v . grad) u, at the CB deep, du/dt averaged along the hull near the
    surface: ``water_motion``, ``environment.convective_acceleration``), acting at the
    centroid x_sub of the displaced volume:
    the pressure gradient that accelerates the water acts on the immersed part only,
    so ``vsub`` = V_sub (m^3) and ``xsub`` = x_sub (m) come from the hull stations as
    the buoyancy of Eq. (9) does (``immersed_volume``, once per ``derivatives`` call).
    Its moment about the CB, M_FK = -rho V_sub x_sub a_f,z and N_FK = rho V_sub x_sub
    a_f,y, is zero deep, where V_sub = V at the CB.

    This is the pressure-gradient part of the Froude-Krylov force only, and with the
    stations' immersion taken against the local surface it must be.  The incident
    wave's dynamic pressure p_d on the wetted hull S_w (n out of the body), by Gauss
    with S_w closed by the waterplane A_wp (its outward normal e_up):
        F_FK = -int_S_w p_d n dS = -int_V_sub grad p_d dV + int_A_wp p_d dA e_up
             = rho V_sub a_f + rho g eta A_wp e_up
    (Euler, -grad p_d = rho Du/Dt = rho a, whose convective part is the gradient of the
    second-order set-down -rho |u|^2 / 2; p_d = rho g eta at z = 0, linear)
    (Faltinsen 1990, "Sea loads on ships and offshore structures", ch. 3, the
    Froude-Kriloff force; Fossen 2021 §10.3 for the fluid-acceleration form).  The
    waterplane term is the buoyancy change that the immersion against eta gives
    (``hydrostatic_efforts``, ``surface_plane``: rho g A_wp eta to first order); adding
    it here as well would count it twice.  In a long wave the two together make a
    floating hull with m = rho V_sub follow the surface: heave/eta -> 1.

    Added mass on the relative acceleration, M_A nu_c_dot with
    nu_c_dot = R^T a - w x v_c, a = Du/Dt as in the Froude-Krylov force (Auton, Hunt &
    Prud'homme 1988: a body in an unsteady non-uniform flow, rho V Du/Dt + C_M rho V
    (Du/Dt - dV/dt); a neutral body started with the water then moves as its particles do,
    orbit and Stokes drift).  Its limit: M_A is the deep-water added mass of the
    whole hull with its fins (coefficients.strip_added_mass), kept as it is when the
    hull pierces the surface: neither reduced with the immersed part nor given the
    free surface's (frequency-dependent) correction.

    Returns (X, Y, Z, K, M, N) of both, the Froude-Krylov moment left out, and
    apart (M_FK, N_FK): added to the sum after the rest, so that deep the sum is the
    closed form's, rounding included."""
    # fluid acceleration in body axes
    abx = R[0] * ax + R[3] * ay + R[6] * az
    aby = R[1] * ax + R[4] * ay + R[7] * az
    abz = R[2] * ax + R[5] * ay + R[8] * az
    dcx = abx - (q * vcz - r * vcy)
    dcy = aby - (r * vcx - p * vcz)
    dcz = abz - (p * vcy - q * vcx)
    mv = rho * vsub  # displaced mass
    mx = rho * vsub * xsub  # its first moment about the CB (kept apart from mv * a_f, which the
    #                     compiler then still fuses into the sums: deep, bit for bit the closed form)
    return (mv * abx + MA[0, 0] * dcx, mv * aby + MA[1, 1] * dcy, mv * abz + MA[2, 2] * dcz,
            0.0, MA[4, 2] * dcz, MA[5, 1] * dcy, -mx * abz, mx * aby)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def position_rate(R, u, v, w):
    """The kinematics of the position, d(N, E, D)/dt = R v (R row-major, ``rotation``)."""
    return (R[0] * u + R[1] * v + R[2] * w, R[3] * u + R[4] * v + R[5] * w, R[6] * u + R[7] * v + R[8] * w)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def rotation(q0, q1, q2, q3):
    """Body -> NED rotation matrix of a unit quaternion (Fossen 2021 Eq. 2.72),
    row-major as a flat 9-tuple (no allocation in the step)."""
    return (1 - 2 * (q2 * q2 + q3 * q3), 2 * (q1 * q2 - q3 * q0), 2 * (q1 * q3 + q2 * q0),
            2 * (q1 * q2 + q3 * q0), 1 - 2 * (q1 * q1 + q3 * q3), 2 * (q2 * q3 - q1 * q0),
            2 * (q1 * q3 - q2 * q0), 2 * (q2 * q3 + q1 * q0), 1 - 2 * (q1 * q1 + q2 * q2))


def rotation_matrix(quat):
    """3x3 body -> NED rotation matrix (numpy), for code outside the step."""
    return np.array(rotation(*(float(e) for e in quat))).reshape(3, 3)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def commanded_fins(cmd, F, nfin, dmax, out):
    """Mixing (§4.4): rudder, elevator and roll commands to each fin at roll
    position g: delta_i = dr cos g - de sin g + da, clipped to +-delta_max.
    A fin whose override flag cmd[C_HOLD + i] is set follows cmd[C_ANGLE + i]
    instead (a jammed or unpowered fin)."""
    for i in range(NF):
        out[6 + i] = 0.0
    for i in range(nfin):
        if cmd[C_HOLD + i] != 0.0:
            d = cmd[C_ANGLE + i]
        else:
            d = cmd[0] * F[i, FCOS] - cmd[1] * F[i, FSIN] + cmd[2]
        if d > dmax:
            d = dmax
        elif d < -dmax:
            d = -dmax
        out[6 + i] = d


@njit(cache=True, fastmath=FASTMATH, inline="always")
def derivatives(x, cmd, env, P, Minv, MA, I, st, F, kt, kq, dx, wrk):
    """dx/dt of the full state (Eq. 1 solved for the accelerations, kinematics,
    actuators)."""
    u, v, w, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5]
    q0, q1, q2, q3 = x[9], x[10], x[11], x[12]
    R = rotation(q0, q1, q2, q3)
    rho, g = env[6], env[7]  # ENV.RHO, ENV.G
    zpos = x[8]
    # immersed fraction of each hull station against the local free surface (waves), once
    # per call; zs, Rs: the CB's depth below it and the depth gradient along the body axes
    # (Rs[6:9] = R^T n); still water: zpos and R themselves
    zs, Rs, ztest = surface_plane(zpos, R, env, P)
    shallow = station_immersion(zs, Rs[6], ztest, P, st, wrk)
    vsub, xsub = immersed_volume(P, st, shallow, wrk)  # the displaced volume and its centroid
    # water velocity in body axes and the velocity relative to the water
    wn, we, wd, an, ae, ad = water_motion(env, shallow)
    vcx = R[0] * wn + R[3] * we + R[6] * wd
    vcy = R[1] * wn + R[4] * we + R[7] * wd
    vcz = R[2] * wn + R[5] * we + R[8] * wd
    ur, vr, wr = u - vcx, v - vcy, w - vcz
    nfin = int(P[P_NFIN])
    tau = wrk
    for i in range(6):
        tau[i] = 0.0

    # left side of Eq. (1): F_I
    fi = rigid_body_inertial_efforts(u, v, w, p, q, r, P[P_M], P[P_XG], P[P_YG], P[P_ZG], I)
    for i in range(6):
        tau[i] -= fi[i]
    if P[P_ADDED] != 0.0:
        fa = added_mass_inertial_efforts(ur, vr, wr, p, q, r, MA)
        for i in range(6):
            tau[i] -= fa[i]
        fw = fluid_acceleration_efforts(R, an, ae, ad, vcx, vcy, vcz, p, q, r, MA, vsub, xsub, rho)
        for i in range(6):
            tau[i] += fw[i]
        tau[4] += fw[6]  # the Froude-Krylov force's moment about the CB (zero deep)
        tau[5] += fw[7]
    # right side: F_H, F_G + F_B, F_T
    if P[P_HYDRO] != 0.0:
        fb = body_hydrodynamic_efforts(ur, vr, wr, p, q, r, P, st, rho, wrk)
        for i in range(6):
            tau[i] += fb[i]
        ff = fin_efforts(ur, vr, wr, p, q, r, zs, Rs, x, F, nfin, rho)  # fins pierce the local surface
        for i in range(6):
            tau[i] += ff[i]
    if P[P_STATIC] != 0.0:
        fs = hydrostatic_efforts(zpos, R, P, st, rho, g, shallow, wrk)
        for i in range(6):
            tau[i] += fs[i]
    n = x[I_PROP]
    if P[P_PROP] != 0.0:
        Xp, Kp, T, Q = propeller_efforts(ur, n, P, kt, kq, rho)
        tau[0] += Xp
        tau[3] += Kp
    # accelerations: [m + A]^-1 (sum of efforts)
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += Minv[i, j] * tau[j]
        dx[i] = s
    # kinematics: position rate R v, quaternion rate 1/2 q (x) (0, w)
    dx[6], dx[7], dx[8] = position_rate(R, u, v, w)
    dx[9] = 0.5 * (-q1 * p - q2 * q - q3 * r)
    dx[10] = 0.5 * (q0 * p + q2 * r - q3 * q)
    dx[11] = 0.5 * (q0 * q + q3 * p - q1 * r)
    dx[12] = 0.5 * (q0 * r + q1 * q - q2 * p)
    # actuators (§4.4): second-order servos with rate limit, first-order motor
    commanded_fins(cmd, F, nfin, P[P_DMAX], wrk)  # into wrk[6:6+NF]
    wn, ze, rmax = P[P_WN], P[P_ZETA], P[P_RMAX]
    for i in range(NF):
        if P[P_ACT] == 0.0 or i >= nfin:
            dx[I_FIN + i] = 0.0
            dx[I_FINRATE + i] = 0.0
            continue
        rate = x[I_FINRATE + i]
        if rate > rmax:
            rate = rmax
        elif rate < -rmax:
            rate = -rmax
        dx[I_FIN + i] = rate
        dx[I_FINRATE + i] = wn * wn * (wrk[6 + i] - x[I_FIN + i]) - 2.0 * ze * wn * x[I_FINRATE + i]
    if P[P_ACT] == 0.0:
        dx[I_PROP] = 0.0
    else:
        nc = motor_limit(cmd[3], ur, n, P, kq, rho)
        dx[I_PROP] = (nc - n) / P[P_TAU]


@njit(cache=True, fastmath=FASTMATH, inline="always")
def shaft_power(n, ur, P, kq, rho):
    """(P_s, d ln P_s / d ln n) of the propeller at |n| (rev/s) and u_r: the shaft power
    2 pi n Q = 2 pi rho |n|^3 D^5 KQ(J), J = (1 - w) u_r / (|n| D) held in [0, J0] as
    ``propeller_efforts`` holds it, and its log slope 3 - J KQ'(J) / KQ (dJ/d ln n = -J;
    3 where J is held)."""
    D = P[P_PD]
    J, held = advance_ratio(ur, n, P)
    KQ = 0.0
    dKQ = 0.0
    for i in range(kq.shape[0] - 1, -1, -1):
        dKQ = dKQ * J + KQ
        KQ = KQ * J + kq[i]
    D5 = D * D * D * D * D
    power = 2.0 * math.pi * rho * D5 * KQ * n * n * n
    slope = 3.0
    if not held and KQ > 0.0:
        slope = 3.0 - J * dKQ / KQ
    return power, slope


@njit(cache=True, fastmath=FASTMATH)
def power_limited_speed(an, ur, P, kq, rho):
    """The propeller speed n <= an (rev/s) whose shaft power is P_max at u_r, for a command
    an past it (``motor_limit``).  Not inlined: the step pays for it only at the limit."""
    power, slope = shaft_power(an, ur, P, kq, rho)
    # safeguarded Newton on f = ln P_s - ln P_max: [lo, hi] brackets the root (f(hi) > 0 at the
    # command; at lo, a thousandth of it, J is held at J0 or the power is a millionth: f < 0);
    # a step that leaves the bracket, or a point where KQ <= 0, bisects instead
    ln_target = math.log(P[P_PMAX])
    hi = x = math.log(an)
    lo = hi - 6.9
    f = math.log(power) - ln_target
    for _ in range(60):
        nxt = x - f / slope
        if not (lo < nxt < hi):
            nxt = 0.5 * (lo + hi)
        x = nxt
        power, slope = shaft_power(math.exp(x), ur, P, kq, rho)
        if power > 0.0:
            f = math.log(power) - ln_target
        else:                    # KQ <= 0 here: the root is above; the next step bisects
            f, slope = -1e300, 1.0
        if f > 0.0:
            hi = x
        else:
            lo = x
        if abs(f) < 1e-12 or hi - lo < 1e-13:
            break
    return math.exp(x if f < 1e-12 else lo)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def motor_limit(nc, ur, n, P, kq, rho):
    """Motor limits: |n| <= n_max and shaft power 2 pi n Q <= P_max, with
    Q = rho n^2 D^5 KQ(J) at the advance ratio J = (1 - w) u_r / (n D) of the speed it
    allows.  Past P_max the command becomes the speed whose shaft power is P_max, at the
    present u_r: P_s(n) rises with n (KQ rises as J falls), solved by Newton's method on
    ln P_s(ln n) (``shaft_power``'s slope, at least 3), from the command down.  (A single
    cube-root scaling at the command's J, before, cut too deep under way, where J rises as
    n falls: 113.5 W at full command, a top speed of 2.97 m/s where 22.2 rev/s gave
    3.26 m/s at 150 W.)"""
    nmax = P[P_NMAX]
    if nc > nmax:
        nc = nmax
    elif nc < -nmax:
        nc = -nmax
    an = abs(nc)
    if an < 1e-3:
        return nc
    # within the limit at the command (the common case): its power alone, no slope
    D = P[P_PD]
    J, _ = advance_ratio(ur, an, P)
    KQ = 0.0
    for i in range(kq.shape[0] - 1, -1, -1):
        KQ = KQ * J + kq[i]
    if 2.0 * math.pi * rho * (D * D * D * D * D) * KQ * an * an * an <= P[P_PMAX]:
        return nc
    n_lim = power_limited_speed(an, ur, P, kq, rho)
    return n_lim if nc > 0.0 else -n_lim


@njit(cache=True, fastmath=FASTMATH, inline="always")
def _post_step(x, P):
    # flush values that decay toward zero (servo rates, small angles) before they
    # become subnormal: subnormal arithmetic is ~100x slower
    for i in range(NX):
        if abs(x[i]) < 1e-150:
            x[i] = 0.0
    # unit quaternion
    s = math.sqrt(x[9] ** 2 + x[10] ** 2 + x[11] ** 2 + x[12] ** 2)
    for i in range(9, 13):
        x[i] /= s
    # fin angle and rate saturation
    dmax, rmax = P[P_DMAX], P[P_RMAX]
    for i in range(NF):
        d = x[I_FIN + i]
        if d > dmax:
            x[I_FIN + i] = dmax
            if x[I_FINRATE + i] > 0:
                x[I_FINRATE + i] = 0.0
        elif d < -dmax:
            x[I_FIN + i] = -dmax
            if x[I_FINRATE + i] < 0:
                x[I_FINRATE + i] = 0.0
        if x[I_FINRATE + i] > rmax:
            x[I_FINRATE + i] = rmax
        elif x[I_FINRATE + i] < -rmax:
            x[I_FINRATE + i] = -rmax


@njit(cache=True, fastmath=FASTMATH, inline="always")
def rk4_step(x, cmd, dt, env, P, Minv, MA, I, st, F, kt, kq, buf):
    """One classical Runge-Kutta step, in place; ``buf`` is (6, NX) scratch:
    k1..k4, the stage state, the work vector.  One call site of ``derivatives``
    (inlined), so the compiled step holds no calls.  ``env`` is held through the
    step; after it the step declares the hull for the next ``Environment.fill`` in an
    env of the full layout (ENV.HULL_N, HULL_E: the horizontal components of the body
    x axis, R e_x; ENV.HULL_L = P_LHULL), the only fields of ``env`` the model writes."""
    xt, wrk = buf[4], buf[5]
    for i in range(NX):
        xt[i] = x[i]
    for s in range(4):
        ks = buf[s]
        derivatives(xt, cmd, env, P, Minv, MA, I, st, F, kt, kq, ks, wrk)
        if s < 3:
            h = 0.5 * dt if s < 2 else dt
            for i in range(NX):
                xt[i] = x[i] + h * ks[i]
    k1, k2, k3, k4 = buf[0], buf[1], buf[2], buf[3]
    for i in range(NX):
        x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    _post_step(x, P)
    declare_hull(x, env, P)


@njit(cache=True, fastmath=FASTMATH, inline="always")
def declare_hull(x, env, P):
    """Declare the hull of state ``x`` to the next Environment.fill, in an env of the full
    layout: ENV.HULL_N, HULL_E = (R e_x)_N, (R e_x)_E, ENV.HULL_L = P_LHULL."""
    if env.shape[0] > 13:
        env[11] = 1.0 - 2.0 * (x[11] * x[11] + x[12] * x[12])
        env[12] = 2.0 * (x[10] * x[11] + x[12] * x[9])
        env[13] = P[P_LHULL]


@njit(cache=True)
def declare_hull_nb(x, env, P):
    declare_hull(x, env, P)


@njit(cache=True, fastmath=FASTMATH)
def position_rate_nb(x):
    """The position's rate, R v (NED, m/s, a tuple: nothing allocated), of state ``x``."""
    return position_rate(rotation(x[9], x[10], x[11], x[12]), x[0], x[1], x[2])


@njit(cache=True, fastmath=FASTMATH)
def rk4_step_nb(x, cmd, dt, env, P, Minv, MA, I, st, F, kt, kq, buf):
    rk4_step(x, cmd, dt, env, P, Minv, MA, I, st, F, kt, kq, buf)


@njit(cache=True, fastmath=FASTMATH)
def derivatives_nb(x, cmd, env, P, Minv, MA, I, st, F, kt, kq, dx, wrk):
    derivatives(x, cmd, env, P, Minv, MA, I, st, F, kt, kq, dx, wrk)


@njit(cache=True, fastmath=FASTMATH)
def simulate(x, cmds, dt, env, P, Minv, MA, I, st, F, kt, kq, every, out):
    """Integrate ``len(cmds)`` steps (command row k held over step k); store the
    state every ``every`` steps into ``out`` (rows).  Returns rows written."""
    buf = np.zeros((6, max(NX, W_FRAC + st.shape[0])))
    j = 0
    for k in range(cmds.shape[0]):
        if k % every == 0 and j < out.shape[0]:
            out[j, :] = x
            j += 1
        rk4_step(x, cmds[k], dt, env, P, Minv, MA, I, st, F, kt, kq, buf)
    if j < out.shape[0]:
        out[j, :] = x
        j += 1
    return j


# ---------------------------------------------------------------------------
# derived outputs (what the state topic and the sensors need), one compiled call
(O_PHI, O_THETA, O_PSI, O_UR, O_VR, O_WR, O_V, O_ALPHA, O_BETA, O_DR, O_DE, O_DA,
 O_T, O_Q, O_FX, O_FY, O_FZ) = range(17)
O_SIZE = 17
_STATE_X_KEYS = ("x", "y", "z", "qw", "qx", "qy", "qz", "u", "v", "w", "p", "q", "r")
_FIN_KEYS = tuple(f"delta_{i + 1}" for i in range(NF))
# the state vector's elements by index (the STATE topic's names where it has them) and units
X_NAMES = ("u", "v", "w", "p", "q", "r", "x", "y", "z", "qw", "qx", "qy", "qz",
           *_FIN_KEYS, *(f"{k}_rate" for k in _FIN_KEYS), "prop_rps")
X_UNITS = ("m/s",) * 3 + ("rad/s",) * 3 + ("m",) * 3 + ("",) * 4 + ("rad",) * NF + ("rad/s",) * NF + ("1/s",)
assert len(X_NAMES) == len(X_UNITS) == NX

# A body velocity (u, v, w in m/s; p, q, r in rad/s) beyond this is a numerical blow-up
# under way, not a manoeuvre: the vehicle's envelope is ~3 m/s and ~1 rad/s, and the
# fixed-step RK4 does not resolve the damping of a state far beyond it (at 100 Hz, a
# 300 m/s start diverges within 7 steps), so the next steps are overflow and NaN.
NU_DIVERGED = 100.0


@njit(cache=True)
def state_fault(x, nu_max):
    """Index of the first element of the state vector that is not finite, else of the
    first body velocity (u v w p q r) beyond ``nu_max`` in magnitude; -1 when neither:
    the per-step check that the integration has not diverged (22 compares)."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return i
    for i in range(6):
        if abs(x[i]) > nu_max:
            return i
    return -1


@njit(cache=True)
def outputs(x, cmd, env, P, Minv, MA, I, st, F, kt, kq, Dm, out, dx, wrk):
    q0, q1, q2, q3 = x[9], x[10], x[11], x[12]
    out[O_PHI] = math.atan2(2 * (q0 * q1 + q2 * q3), 1 - 2 * (q1 * q1 + q2 * q2))
    s = 2 * (q0 * q2 - q3 * q1)
    out[O_THETA] = math.asin(max(-1.0, min(1.0, s)))
    out[O_PSI] = math.atan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2 * q2 + q3 * q3))
    R = rotation(q0, q1, q2, q3)
    # the water the dynamics take the relative velocity to (near the surface: the hull's average)
    zs, Rs, ztest = surface_plane(x[8], R, env, P)
    shallow = station_immersion(zs, Rs[6], ztest, P, st, wrk)
    wn, we, wd = water_motion(env, shallow)[0:3]
    vcx = R[0] * wn + R[3] * we + R[6] * wd
    vcy = R[1] * wn + R[4] * we + R[7] * wd
    vcz = R[2] * wn + R[5] * we + R[8] * wd
    ur, vr, wr = x[0] - vcx, x[1] - vcy, x[2] - vcz
    V = math.sqrt(ur * ur + vr * vr + wr * wr)
    out[O_UR], out[O_VR], out[O_WR], out[O_V] = ur, vr, wr, V
    out[O_ALPHA] = math.atan2(wr, ur) if V > 1e-9 else 0.0
    out[O_BETA] = math.asin(max(-1.0, min(1.0, vr / V))) if V > 1e-9 else 0.0
    for i in range(3):
        a = 0.0
        for j in range(Dm.shape[1]):
            a += Dm[i, j] * x[I_FIN + j]
        out[O_DR + i] = a
    Xp, Kp, T, Q = propeller_efforts(ur, x[I_PROP], P, kt, kq, env[6])
    out[O_T], out[O_Q] = T, Q
    # specific force at the origin: dv/dt + w x v - R^T g e_z
    derivatives(x, cmd, env, P, Minv, MA, I, st, F, kt, kq, dx, wrk)
    u, v, w, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5]
    g = env[7]
    out[O_FX] = dx[0] + q * w - r * v - g * R[6]
    out[O_FY] = dx[1] + r * u - p * w - g * R[7]
    out[O_FZ] = dx[2] + p * v - q * u - g * R[8]


# ---------------------------------------------------------------------------
def work_width(st):
    """Width of the RK4 scratch rows: the state, or the derivative's work vector."""
    return max(NX, W_FRAC + st.shape[0])


def quat_from_euler(phi, theta, psi):
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def euler_from_quat(q0, q1, q2, q3):
    phi = math.atan2(2 * (q0 * q1 + q2 * q3), 1 - 2 * (q1 * q1 + q2 * q2))
    s = max(-1.0, min(1.0, 2 * (q0 * q2 - q3 * q1)))
    theta = math.asin(s)
    psi = math.atan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2 * q2 + q3 * q3))
    return phi, theta, psi


class VehicleModel:
    """The vehicle's 6-DOF model with its actuators, ready to step."""

    NX = NX

    def __init__(self, vehicle: Vehicle, derived: Derived | None = None, *, hydrodynamics=True,
                 hydrostatics=True, propeller=True, added_mass=True, actuators=True):
        self.vehicle = vehicle
        self.d = d = derived if derived is not None else estimate(vehicle)
        if vehicle.fins.count > NF:
            raise ValueError(f"{vehicle.source}: at most {NF} fins are modelled, got {vehicle.fins.count}")
        self.mass_matrix = d.m_rb + (d.m_a if added_mass else 0.0)
        self.Minv = np.linalg.inv(self.mass_matrix)
        self.MA = np.ascontiguousarray(d.m_a if added_mass else np.zeros((6, 6)))
        self.I = np.ascontiguousarray(d.m_rb[3:, 3:])
        P = np.zeros(NP)
        P[P_M] = d.m
        P[P_VOL] = d.volume
        P[P_XG:P_ZG + 1] = d.r_g
        P[P_XB:P_ZB + 1] = d.r_b
        P[P_XUU] = d.xuu_coef
        P[P_SB] = d.base_area
        P[P_XBASE] = d.x_base
        P[P_RADIUS] = vehicle.hull.diameter / 2
        # deeper than this the whole hull is under water, whatever the attitude
        P[P_REACH] = P[P_RADIUS] + float(np.max(np.abs(d.stations[:, 0])))
        # the hull's half-length for the waves' average along it: the uniform segment with the
        # stations' second moment of volume about the CB, l = sqrt(3 sum V_i x_i^2 / sum V_i)
        # (0.75 m on Pirajuba: the volume-weighted average of a wave e^(i k x) over the stations
        # is the segment's sin(k l)/(k l) within 0.04 for lambda > 1 m, 0.06 for every k)
        vw, xb = d.stations[:, 3], d.stations[:, 5]
        P[P_LHULL] = math.sqrt(3.0 * float(np.sum(vw * xb * xb)) / float(np.sum(vw)))
        pr, mo, fi = vehicle.propeller, vehicle.motor, vehicle.fins
        P[P_PD], P[P_PX], P[P_WAKE], P[P_TDED], P[P_J0] = pr.diameter, d.prop_x, pr.wake_fraction, pr.thrust_deduction, d.j_zero
        P[P_NMAX], P[P_TAU], P[P_PMAX] = mo.max_rpm / 60.0, mo.time_constant, mo.max_power
        P[P_WN], P[P_ZETA], P[P_DMAX], P[P_RMAX] = fi.servo_frequency, fi.servo_damping, fi.max_angle, fi.max_rate
        P[P_NFIN] = fi.count
        P[P_HYDRO], P[P_STATIC], P[P_PROP], P[P_ADDED], P[P_ACT] = (
            float(hydrodynamics), float(hydrostatics), float(propeller), float(added_mass), float(actuators))
        self.P = P
        self.st = np.ascontiguousarray(d.stations)
        self.F = np.ascontiguousarray(d.fins)
        self.kt = np.ascontiguousarray(d.kt)
        self.kq = np.ascontiguousarray(d.kq)
        self._buf = np.zeros((6, work_width(self.st)))
        self._dx = np.zeros(NX)
        self._gam = self.F[:, FGAM].copy()
        g = self._gam
        # fin i about its own outward shaft: delta_i = cos(g_i) delta_r - sin(g_i) delta_e + delta_a
        self._mix = np.column_stack([np.cos(g), -np.sin(g), np.ones(len(g))])
        self._demix = np.linalg.pinv(self._mix)
        self._out = np.zeros(O_SIZE)
        self._dx = np.zeros(NX)
        self._wrk = np.zeros(work_width(self.st))
        self._zero_cmd = np.zeros(NCMD)
        self._still = make_env(d.rho)

    # -- state and commands --------------------------------------------------
    def initial_state(self, depth=0.0, heading=0.0, speed=0.0, north=0.0, east=0.0, pitch=0.0, roll=0.0,
                      prop_rps=None):
        x = np.zeros(NX)
        x[0] = speed
        x[6:9] = (north, east, depth)
        x[9:13] = quat_from_euler(roll, pitch, heading)
        x[I_PROP] = self.cruise_rps(speed) if prop_rps is None and speed > 0 else (prop_rps or 0.0)
        return x

    def floating_depth(self, env=None) -> float | None:
        """The depth of the CB (m) at which the vehicle floats at rest, level, in still
        water (``env``: its rho and g; None: the vehicle file's rho): where the heave
        acceleration of the state at rest is zero, by bisection between the hull just out
        of the water and wholly under it.  None when it has no such depth: not buoyant
        (it sinks, or hovers, wholly under).  Pirajuba (0.3 kg of reserve buoyancy): 0.11 m,
        5 mm of freeboard."""
        env = self._still if env is None else env
        cmd = self._zero_cmd

        def heave(z):
            return self.deriv(self.initial_state(depth=z), cmd, env)[2]

        lo, hi = -self.P[P_RADIUS], self.P[P_REACH]
        if not heave(hi) < 0.0:
            return None
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if heave(mid) > 0.0 else (lo, mid)
            if hi - lo < 1e-9:
                break
        return 0.5 * (lo + hi)

    @staticmethod
    def command(delta_r=0.0, delta_e=0.0, delta_a=0.0, prop_rps=0.0, fin_overrides=None):
        """The command vector; ``fin_overrides`` maps a fin index (0..3) to the angle
        (rad) it holds regardless of the mixing (a jammed fin, a fin without power)."""
        c = np.zeros(NCMD)
        c[0:4] = (delta_r, delta_e, delta_a, prop_rps)
        for i, a in (fin_overrides or {}).items():
            c[C_HOLD + i] = 1.0
            c[C_ANGLE + i] = a
        return c

    def neutral_command(self):
        return self.command()

    def args(self):
        return (self.P, self.Minv, self.MA, self.I, self.st, self.F, self.kt, self.kq)

    def step(self, x, cmd, dt, env):
        rk4_step_nb(x, cmd, dt, env, self.P, self.Minv, self.MA, self.I, self.st, self.F, self.kt, self.kq, self._buf)
        return x

    @staticmethod
    def divergence(x, nu_max=NU_DIVERGED) -> str | None:
        """None while the state is sane; else what is wrong with it, naming the first
        non-finite element (or, all finite, the first absurd body velocity)."""
        i = state_fault(x, nu_max)
        if i < 0:
            return None
        v = float(x[i])
        unit = f" {X_UNITS[i]}" if X_UNITS[i] else ""
        if not math.isfinite(v):
            return f"state field {X_NAMES[i]!r} = {v!r} is not finite"
        return (f"state field {X_NAMES[i]!r} = {v:.4g}{unit}: beyond +-{nu_max:g}{unit}, "
                f"a numerical blow-up (every state element still finite)")

    def deriv(self, x, cmd, env):
        dx = np.zeros(NX)
        derivatives_nb(x, cmd, env, *self.args(), dx, np.zeros(work_width(self.st)))
        return dx

    def simulate(self, x0, cmds, dt, env, every=1):
        cmds = np.atleast_2d(np.asarray(cmds, dtype=float))
        if cmds.shape[1] < NCMD:  # rudder, elevator, roll, propeller only: no fin overrides
            cmds = np.hstack([cmds, np.zeros((cmds.shape[0], NCMD - cmds.shape[1]))])
        cmds = np.ascontiguousarray(cmds)
        out = np.zeros((cmds.shape[0] // every + 2, NX))
        x = np.array(x0, dtype=float)
        n = simulate(x, cmds, dt, env, *self.args(), every, out)
        return out[:n], x

    # -- derived outputs -----------------------------------------------------
    def water_velocity(self, x, env) -> np.ndarray:
        """v_c = R^T v_w, the water's velocity in body axes (m/s) as the dynamics take it
        for state ``x``: v_w the water of ``water_motion`` under ``station_immersion``'s
        shallow test (near the surface the hull's average, deep the CB's, env[0:3]), as
        ``derivatives`` and ``outputs``."""
        Rt = rotation(*(float(e) for e in x[9:13]))
        R = np.array(Rt).reshape(3, 3)  # rotation_matrix(x[9:13])
        zs, Rs, ztest = surface_plane(float(x[8]), Rt, env, self.P)
        shallow = station_immersion(zs, Rs[6], ztest, self.P, self.st, self._wrk)
        return R.T @ np.array(water_motion(env, shallow)[0:3])

    def move_with_water(self, x, env, start=None) -> np.ndarray:
        """Make the body velocity of an initial state ``x`` (in place) its speed through the
        water plus the water's own velocity there, v = v_r + v_c: the vehicle was moving with
        the water (current, wave orbits) before t = 0, as a vehicle released in it is.

        ``env`` is filled for the state's position by ``start(env)`` (e.g. an Environment's
        fill at t = 0) after the hull of ``x`` is declared in it, so that near the surface
        the hull's average is taken, as in the first step; ``start`` None: ``env`` as it is.
        Started at rest over ground in a wave, a hull keeps the orbital velocity it lacked as
        a steady relative velocity that only the drag wears down: a neutral Pirajuba at 8 m
        under a 1 m, 10 s wave drifted 0.14 m/s against the waves for minutes.  Still water
        and no current: x unchanged, bit for bit."""
        if start is not None:
            declare_hull_nb(x, env, self.P)
            start(env)
        x[0:3] += self.water_velocity(x, env)
        return x

    def propeller(self, x, env):
        """F_T of a state, ``propeller_efforts`` (X, K, thrust, torque), at the velocity
        relative to the water the dynamics take: u_r = u - (R^T v_w)_x (``water_velocity``),
        as ``derivatives`` and ``outputs`` (the thrust of the state topic)."""
        ur = x[0] - self.water_velocity(x, env)[0]
        return propeller_efforts(ur, x[I_PROP], self.P, self.kt, self.kq, env[ENV.RHO])

    def outputs(self, x, cmd, env):
        """Derived outputs of a state, in one compiled call: see ``O_*``."""
        out = self._out
        outputs(x, cmd, env, self.P, self.Minv, self.MA, self.I, self.st, self.F, self.kt, self.kq,
                self._demix, out, self._dx, self._wrk)
        return out

    def sample(self, x, cmd, env):
        """(state dict, actuator dict, specific force) of one step, for the simulator role:
        the fields of ``protocols.topics`` STATE and ACTUATOR_STATE less t, seq, k, failsafe."""
        o = self.outputs(x, cmd, env).tolist()
        xs = x.tolist()
        fins = xs[I_FIN:I_FIN + NF]
        st = dict(zip(_STATE_X_KEYS, xs[6:13] + xs[0:6]))
        st.update(phi=o[O_PHI], theta=o[O_THETA], psi=o[O_PSI], u_r=o[O_UR], v_r=o[O_VR], w_r=o[O_WR],
                  speed=o[O_V], alpha=o[O_ALPHA], beta=o[O_BETA], delta_r=o[O_DR], delta_e=o[O_DE],
                  prop_rps=xs[I_PROP], thrust=o[O_T], prop_torque=o[O_Q])
        st.update(zip(_FIN_KEYS, fins))
        c = cmd.tolist()
        ac = dict(zip(_FIN_KEYS, fins))
        ac.update(delta_r=o[O_DR], delta_e=o[O_DE], delta_a=o[O_DA], prop_rps=xs[I_PROP],
                  cmd_delta_r=c[0], cmd_delta_e=c[1], cmd_delta_a=c[2], cmd_prop_rps=c[3],
                  motor_power=2 * math.pi * xs[I_PROP] * o[O_Q])
        return st, ac, (o[O_FX], o[O_FY], o[O_FZ])

    def state_dict(self, x, env) -> dict:
        return self.sample(x, self._zero_cmd, env)[0]

    def actuator_dict(self, x, cmd, env=None) -> dict:
        return self.sample(x, cmd, self._still if env is None else env)[1]

    def mix(self, delta_r: float, delta_e: float, delta_a: float) -> np.ndarray:
        """(rudder, elevator, roll) -> each fin's angle about its own outward shaft (rad),
        as the servos are commanded (the dynamics mix alike; demix is its inverse)."""
        return self._mix @ np.array([delta_r, delta_e, delta_a], dtype=float)

    def demix(self, fins):
        """Achieved fin angles -> (rudder, elevator, roll): the least-squares inverse
        of the mixing, a constant pseudo-inverse (no solve per call)."""
        r = self._demix @ np.asarray(fins[:self._demix.shape[1]], dtype=float)
        return float(r[0]), float(r[1]), float(r[2])

    def specific_force(self, x, cmd, env):
        """What an accelerometer at the origin reads, body axes (m/s^2):
        f = dv/dt + w x v - R^T g e_z."""
        return self.sample(x, cmd, env)[2]

    def cruise_rps(self, speed, env=None):
        """Propeller speed of a straight, level run at ``speed`` (thrust = drag),
        found by simulating to steady state in batch and bisecting."""
        if speed <= 0:
            return 0.0
        from scipy.optimize import brentq

        env = make_env(self.d.rho) if env is None else env

        def surge_accel(n):
            x = np.zeros(NX)
            x[0] = speed        # through the water: the water's own velocity added (move_with_water)
            x[9] = 1.0
            x[8] = 50.0
            x[I_PROP] = n
            self.move_with_water(x, env)
            return self.deriv(x, self.command(prop_rps=n), env)[0]

        nmax = self.P[P_NMAX]
        try:
            return float(brentq(surge_accel, 1e-3, nmax, xtol=1e-6))
        except ValueError:
            return float(nmax)
