"""The ocean around the vehicle (paper §4.2, and the waves it left for future work).

``Environment.from_config(table, seed)`` reads a scenario's ``[environment]`` table;
``fill(env, t, pos_ned)`` writes, once per simulator step, the water velocity and
acceleration at the vehicle (current + wave orbital motion), the density and g,
the free surface over the hull as a plane (elevation and slope) and the wave
kinematics averaged along the hull into the model's ``env`` array (layout in
docs/CONTRACTS.md; ``hull_sums`` says how); ``water(depth)`` gives the water's
properties; ``surface_elevation(t, north, east)`` is the free surface's height:
the GPS antenna's (wave-washed fixes) uses it.  The vehicle model takes its
buoyancy and fin immersion against that plane (model.surface_plane), so a
surfaced hull heaves and pitches with a swell and averages out waves shorter
than itself.  Deep, the wave's orbital velocity and acceleration are taken at
the centre of buoyancy (no moment from their gradient along the hull).

Sources:
- Water: TEOS-10 through ``gsw`` (IOC, SCOR and IAPSO 2010): absolute salinity
  from practical salinity, conservative temperature, in-situ density, speed of
  sound.  Pressure is the hydrostatic integral dp/dz = rho(z) g (iterated once
  with gsw's sea pressure).  Kinematic viscosity: ITTC 7.5-02-01-03 (2011),
  which adopts Sharqawy, Lienhard & Zubair (2010), Eqs. (22)-(23).
- Current: constant NED vector x optional depth-profile factor + first-order
  Gauss-Markov variation of each horizontal component (variance sigma^2,
  correlation time tau), exact discretisation.
- Waves: DNV-RP-C205 (2010) §3.5.5 Pierson-Moskowitz and JONSWAP spectra,
  §3.5.8 cos^n directional spreading; linear (Airy) deep-water kinematics,
  Newman (1977) / DNV-RP-C205 §3.2, Table 3-1: velocity and acceleration decay
  as e^(-k z), k = omega^2 / g.  Above the mean level (in a crest) the
  kinematics are held at their z = 0 value (constant extrapolation).

Scenario table (every key optional; degrees where a person types them)::

    [environment]
    latitude_deg = -23.97       # origin of the local NED frame (GPS, g, TEOS-10)
    longitude_deg = -46.30
    seabed_depth_m = 40.0       # flat seabed below the mean surface (absent: deep)
    p_atm_pa = 101325.0
    g = 9.786                   # absent: gsw.grav(latitude)
    [environment.water]
    temperature_c = 20.0        # in-situ, ITS-90
    salinity_psu = 35.0         # practical salinity
    profile = [[0, 24.0, 35.2], [30, 18.0, 35.5]]   # [depth m, temp C, S psu]; overrides the two above
    [environment.current]
    speed_m_s = 0.3
    direction_deg = 90.0        # direction the water flows TOWARD, clockwise from north
    vertical_m_s = 0.0          # down positive
    profile = [[0, 1.0], [40, 0.4]]                  # [depth m, factor on the speed]
    gm_sigma_m_s = 0.05         # std of the Gauss-Markov variation per horizontal axis
    gm_tau_s = 300.0            # its correlation time
    [environment.waves]
    spectrum = "jonswap"        # "none" | "pm" | "jonswap"
    hs_m = 1.0
    tp_s = 6.0
    gamma = 3.3                 # JONSWAP peak enhancement (DNV: 1 <= gamma <= 7)
    direction_deg = 0.0         # mean direction the waves travel TOWARD, from north
    spreading = 0               # n of cos^n spreading; 0 = long-crested
    components = 120
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

# env array layout (docs/CONTRACTS.md; model.ENV names the same indices): [0:3] water
# velocity NED at the CB, [3:6] water acceleration NED at the CB, [6] rho, [7] g,
# [8] the surface plane's elevation over the CB (m, up), [9:11] its slope
# (d eta/dN, d eta/dE), [11:13] the hull's horizontal axis (R e_x)_N, (R e_x)_E and
# [13] its half-length l (m), both written by the model's step for the next fill,
# [14:17] water velocity and [17:20] acceleration averaged along the hull (NED).
# An array of the older 8-long layout is still filled (without the surface).
ENV_VEL = slice(0, 3)
ENV_ACC = slice(3, 6)
ENV_RHO = 6
ENV_G = 7
ENV_ETA = 8
ENV_ETA_N = 9
ENV_ETA_E = 10
ENV_HULL_N = 11
ENV_HULL_E = 12
ENV_HULL_L = 13
ENV_VEL_HULL = slice(14, 17)
ENV_ACC_HULL = slice(17, 20)
ENV_SURFACE_LEN = 11  # long enough for the surface plane
ENV_LEN = 20

P_ATM = 101325.0  # Pa, standard atmosphere
G0 = 9.80665  # m/s^2, standard gravity (used for datasheet units like mg)

# Seed-sequence keys: every random source has its own fixed key, so adding or
# removing one source never changes another's realisation.
SEED_KEYS = {
    "current": 101, "waves": 102,
    "imu": 1, "compass": 2, "gps": 3, "dvl": 4, "depth": 5, "analog": 6, "faults": 7,
}


def rng_for(seed: int | None, name: str) -> np.random.Generator:
    """The generator of one random source: SeedSequence(seed) child ``SEED_KEYS[name]``."""
    ss = np.random.SeedSequence(entropy=0 if seed is None else int(seed), spawn_key=(SEED_KEYS[name],))
    return np.random.Generator(np.random.PCG64(ss))


class ConfigError(ValueError):
    """A scenario or sensor table is wrong: the message names the field, value and expectation."""


class Table:
    """A TOML table read with checks; every error names ``where.key``, the value and what was expected."""

    def __init__(self, where: str, data: Any, error=ConfigError):
        self.where = where
        self.error = error
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise error(f"{where}: is a {type(data).__name__}, expected a table")
        self.data = data
        self.used: set[str] = set()

    def fail(self, key, value, expected):
        raise self.error(f"{self.where}.{key} = {value!r}: expected {expected}")

    def has(self, key):
        return key in self.data

    def num(self, key, default, lo=None, hi=None, lo_open=False):
        self.used.add(key)
        v = self.data.get(key, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(key, v, "a finite number")
        v = float(v)
        if lo is not None and (v < lo or (lo_open and v == lo)):
            self.fail(key, v, f"a number {'>' if lo_open else '>='} {lo:g}")
        if hi is not None and v > hi:
            self.fail(key, v, f"a number <= {hi:g}")
        return v

    def integer(self, key, default, lo=None, hi=None):
        self.used.add(key)
        v = self.data.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, v, "an integer")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            self.fail(key, v, f"an integer in [{lo}, {hi}]")
        return int(v)

    def boolean(self, key, default):
        self.used.add(key)
        v = self.data.get(key, default)
        if not isinstance(v, bool):
            self.fail(key, v, "true or false")
        return v

    def string(self, key, default, choices):
        self.used.add(key)
        v = self.data.get(key, default)
        if not isinstance(v, str) or v not in choices:
            self.fail(key, v, f"one of {sorted(choices)}")
        return v

    def vec(self, key, n, default, scalar_ok=False):
        """A list of n finite numbers (or one number when ``scalar_ok``, repeated)."""
        self.used.add(key)
        v = self.data.get(key, default)
        if scalar_ok and isinstance(v, (int, float)) and not isinstance(v, bool):
            v = [v] * n
        if (not isinstance(v, (list, tuple)) or len(v) != n
                or any(isinstance(e, bool) or not isinstance(e, (int, float)) or not math.isfinite(e) for e in v)):
            self.fail(key, v, f"a list of {n} finite numbers" + (" or one number" if scalar_ok else ""))
        return np.array(v, dtype=float)

    def rows(self, key, ncol, default=None):
        """A list of rows of ``ncol`` numbers, first column strictly increasing and >= 0."""
        self.used.add(key)
        v = self.data.get(key, default)
        if v is None:
            return None
        ok = isinstance(v, (list, tuple)) and len(v) >= 1
        if ok:
            for r in v:
                if (not isinstance(r, (list, tuple)) or len(r) != ncol
                        or any(isinstance(e, bool) or not isinstance(e, (int, float)) or not math.isfinite(e) for e in r)):
                    ok = False
                    break
        if not ok:
            self.fail(key, v, f"a non-empty list of [{', '.join(['depth_m'] + ['value'] * (ncol - 1))}] rows")
        a = np.array(v, dtype=float)
        if np.any(a[:, 0] < 0) or np.any(np.diff(a[:, 0]) <= 0):
            self.fail(key, v, "rows with depths >= 0 in strictly increasing order")
        return a

    def sub(self, key):
        self.used.add(key)
        return Table(f"{self.where}.{key}", self.data.get(key, {}), self.error)

    def done(self):
        extra = sorted(set(self.data) - self.used)
        if extra:
            raise self.error(f"{self.where}: unknown field(s) {extra}; known: {sorted(self.used)}")


# ---------------------------------------------------------------------------
# Water properties
def kinematic_viscosity(temperature_c, salinity_g_kg, rho):
    """nu (m^2/s) of sea water, ITTC 7.5-02-01-03 (2011) = Sharqawy et al. (2010):
    mu_w = 4.2844e-5 + 1/(0.157 (t + 64.993)^2 - 91.296)            (Eq. 22)
    mu_sw = mu_w (1 + A S + B S^2), S in kg/kg,                      (Eq. 23)
    A = 1.541 + 1.998e-2 t - 9.52e-5 t^2, B = 7.974 - 7.561e-2 t + 4.724e-4 t^2;
    valid 0-180 C, 0-150 g/kg."""
    t = np.asarray(temperature_c, dtype=float)
    s = np.asarray(salinity_g_kg, dtype=float) / 1000.0
    mu_w = 4.2844e-5 + 1.0 / (0.157 * (t + 64.993) ** 2 - 91.296)
    a = 1.541 + 1.998e-2 * t - 9.52e-5 * t**2
    b = 7.974 - 7.561e-2 * t + 4.724e-4 * t**2
    return mu_w * (1 + a * s + b * s**2) / rho


class Water:
    """Tabulated water column: rho, absolute pressure, nu, sound speed against depth (TEOS-10)."""

    DZ = 0.5  # m, table step

    def __init__(self, profile: np.ndarray, lat: float, lon: float, g: float, p_atm: float, z_max: float):
        import gsw

        self.g = g
        self.p_atm = p_atm
        z = np.arange(0.0, z_max + self.DZ, self.DZ)
        temp = np.interp(z, profile[:, 0], profile[:, 1])
        sp = np.interp(z, profile[:, 0], profile[:, 2])
        p_dbar = gsw.p_from_z(-z, lat)  # first guess of sea pressure
        for _ in range(2):  # hydrostatic integral with the in-situ density
            sa = gsw.SA_from_SP(sp, p_dbar, lon, lat)
            ct = gsw.CT_from_t(sa, temp, p_dbar)
            rho = gsw.rho(sa, ct, p_dbar)
            # dp/dz = rho g(z) (trapezoid), g(z) = g (1 + 2.26e-7 z) (Saunders & Fofonoff 1976, as in
            # gsw.p_from_z); sea pressure in dbar = 1e4 Pa
            rg = rho * g * (1 + 2.26e-7 * z)
            p_sea = np.concatenate(([0.0], np.cumsum(0.5 * (rg[1:] + rg[:-1]) * np.diff(z))))
            p_dbar = p_sea / 1e4
        self.z = z
        self.temperature = temp
        self.salinity = sp
        self.sa = sa
        self.rho = rho
        self.pressure = p_atm + p_sea  # absolute, Pa
        self.nu = kinematic_viscosity(temp, sa, rho)
        self.sound_speed = gsw.sound_speed(sa, ct, p_dbar)
        self._rho_list = rho.tolist()
        self._n = len(z)

    def rho_at(self, depth: float) -> float:
        """Density at a depth (fast scalar path, linear interpolation; above the surface: the surface
        value, and so for a depth that is not a number: a diverged state's NaN runs on into the
        state, where the simulator's divergence check names it)."""
        i = depth / self.DZ
        if not i > 0.0:
            return self._rho_list[0]
        k = int(i)
        if k >= self._n - 1:
            return self._rho_list[-1]
        f = i - k
        return self._rho_list[k] * (1 - f) + self._rho_list[k + 1] * f

    def pressure_at(self, depth):
        """Absolute pressure (Pa) at a depth below the (local) surface; extrapolated with the bottom density."""
        depth = np.asarray(depth, dtype=float)
        p = np.interp(np.clip(depth, 0.0, self.z[-1]), self.z, self.pressure)
        over = np.maximum(depth - self.z[-1], 0.0)
        p = p + over * self.rho[-1] * self.g
        p = np.where(depth < 0, self.p_atm, p)  # in the air
        return p if p.ndim else float(p)

    def depth_from_pressure(self, pressure):
        """Inverse of :meth:`pressure_at` (pressure monotonic in depth)."""
        pressure = np.asarray(pressure, dtype=float)
        d = np.interp(pressure, self.pressure, self.z)
        over = np.maximum(pressure - self.pressure[-1], 0.0)
        d = d + over / (self.rho[-1] * self.g)
        d = np.where(pressure < self.p_atm, (pressure - self.p_atm) / (self.rho[0] * self.g), d)
        return d if d.ndim else float(d)

    def at(self, depth: float) -> dict:
        d = min(max(float(depth), 0.0), float(self.z[-1]))
        ip = lambda a: float(np.interp(d, self.z, a))  # noqa: E731
        return dict(rho=ip(self.rho), pressure=float(self.pressure_at(float(depth))), nu=ip(self.nu),
                    sound_speed=ip(self.sound_speed), temperature=ip(self.temperature),
                    salinity=ip(self.salinity))


# ---------------------------------------------------------------------------
# Wave spectra (DNV-RP-C205 §3.5.5)
def pierson_moskowitz(omega, hs, tp):
    """S_PM(w) = 5/16 Hs^2 wp^4 w^-5 exp(-5/4 (w/wp)^-4), wp = 2 pi / Tp   (DNV-RP-C205 Eq. 3.5.5.1)."""
    w = np.asarray(omega, dtype=float)
    wp = 2 * math.pi / tp
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        s = 5.0 / 16.0 * hs**2 * wp**4 * w**-5.0 * np.exp(-1.25 * (w / wp) ** -4.0)
    return np.where(w > 0, s, 0.0)


def jonswap(omega, hs, tp, gamma=3.3):
    """S_J(w) = A_g S_PM(w) gamma^exp(-0.5 ((w - wp)/(sigma wp))^2), A_g = 1 - 0.287 ln(gamma),
    sigma = 0.07 (w <= wp), 0.09 (w > wp)   (DNV-RP-C205 Eq. 3.5.5.2)."""
    w = np.asarray(omega, dtype=float)
    wp = 2 * math.pi / tp
    sigma = np.where(w <= wp, 0.07, 0.09)
    return (1 - 0.287 * math.log(gamma)) * pierson_moskowitz(w, hs, tp) * gamma ** np.exp(
        -0.5 * ((w - wp) / (sigma * wp)) ** 2)


def spreading(theta, n):
    """D(theta) = Gamma(1 + n/2) / (sqrt(pi) Gamma(1/2 + n/2)) cos^n(theta), |theta| < pi/2
    (DNV-RP-C205 Eq. 3.5.8.4); integrates to 1 over (-pi/2, pi/2)."""
    th = np.asarray(theta, dtype=float)
    c = math.gamma(1 + n / 2) / (math.sqrt(math.pi) * math.gamma(0.5 + n / 2))
    return np.where(np.abs(th) < math.pi / 2, c * np.abs(np.cos(th)) ** n, 0.0)


class Waves:
    """A linear sea: sum of components a_i cos(w_i t - k_i (n cos b_i + e sin b_i) + eps_i)."""

    def __init__(self, spectrum: str, hs: float, tp: float, gamma: float, direction: float,
                 n_spread: float, n_comp: int, g: float, rng: np.random.Generator):
        self.g = g
        self.hs = hs
        wp = 2 * math.pi / tp
        lo, hi = 0.5 * wp, 4.0 * wp  # S_PM(0.5 wp) / S_PM(wp) ~ 1e-7; above 4 wp: < 0.5 % of m0
        edges = np.linspace(lo, hi, n_comp + 1)
        dw = np.diff(edges)
        # one random frequency per bin: no repetition period of the realisation
        w = edges[:-1] + rng.random(n_comp) * dw
        s = jonswap(w, hs, tp, gamma) if spectrum == "jonswap" else pierson_moskowitz(w, hs, tp)
        a = np.sqrt(2 * s * dw)
        # Hs = 4 sqrt(m0): scale the discrete amplitudes to m0 = sum a^2/2 = Hs^2/16 exactly
        # (removes the truncated tail and the approximate JONSWAP normalisation A_gamma).
        a *= (hs / 4.0) / math.sqrt(np.sum(a**2) / 2)
        if n_spread > 0:  # one direction per component drawn from D(theta) (inverse CDF)
            th = np.linspace(-math.pi / 2, math.pi / 2, 2001)
            cdf = np.cumsum(spreading(th, n_spread))
            cdf = (cdf - cdf[0]) / (cdf[-1] - cdf[0])
            beta = direction + np.interp(rng.random(n_comp), cdf, th)
        else:
            beta = np.full(n_comp, direction)
        self.omega = w
        self.amp = a
        self.k = w**2 / g  # deep-water dispersion
        self.kn = self.k * np.cos(beta)
        self.ke = self.k * np.sin(beta)
        self.cb = np.cos(beta)
        self.sb = np.sin(beta)
        self.eps = rng.random(n_comp) * 2 * math.pi

    @classmethod
    def regular(cls, height: float, period: float, direction: float = 0.0, g: float = G0,
                phase: float = 0.0) -> "Waves":
        """A regular (single-component, long-crested) Airy wave of ``height`` H (m, crest
        to trough) and ``period`` T (s), travelling toward ``direction`` (rad from north):
        eta = H/2 cos(w t - k (n cos b + e sin b) + phase), w = 2 pi / T, k = w^2 / g.
        ``g`` sets k for the wave on its own; an ``Environment(waves=...)`` takes the wave
        on its own g (k rebuilt, on a copy), so the dispersion is the environment's."""
        if not (height > 0 and period > 0 and math.isfinite(height) and math.isfinite(period)):
            raise ValueError(f"regular wave: height {height!r} m and period {period!r} s must be > 0")
        self = cls.__new__(cls)
        w = 2 * math.pi / period
        self.g = g
        self.hs = math.sqrt(2.0) * height  # 4 sqrt(m0), m0 = (H/2)^2 / 2
        self.omega = np.array([w])
        self.amp = np.array([height / 2])
        self.k = self.omega**2 / g
        self.cb = np.array([math.cos(direction)])
        self.sb = np.array([math.sin(direction)])
        self.kn = self.k * self.cb
        self.ke = self.k * self.sb
        self.eps = np.array([float(phase)])
        return self

    def phase(self, t, north, east):
        return self.omega * t - self.kn * north - self.ke * east + self.eps

    def elevation(self, t, north=0.0, east=0.0):
        """eta (m, up positive); t may be an array."""
        t = np.asarray(t, dtype=float)
        if t.ndim:
            th = np.multiply.outer(t, self.omega) - (self.kn * north + self.ke * east - self.eps)
            return np.cos(th) @ self.amp
        return _airy_sum(float(t), float(north), float(east), 0.0, self.omega, self.kn, self.ke, self.eps,
                         self.amp, self.k, self.cb, self.sb)[6]  # sum a cos(th) at z = 0

    def surface(self, t, north=0.0, east=0.0):
        """(eta, d eta/dN, d eta/dE) at one point: the elevation (m, up positive) and its
        horizontal gradient, sum a cos(th) and sum a (k_N, k_E) sin(th), th as in ``phase``."""
        r = hull_sums(float(t), float(north), float(east), 0.0, self.omega, self.kn, self.ke, self.eps,
                      self.amp, self.k, self.cb, self.sb, 0.0, 0.0, 0.0)
        return r[7], r[8], r[9]

    def kinematics(self, t, north, east, depth):
        """Orbital velocity and acceleration (NED, m/s and m/s^2) and dynamic pressure / (rho g) (m)
        at a point ``depth`` below the mean surface (linear Airy, deep water; DNV-RP-C205 Table 3-1):
        u_h = a w e^(-kd) cos(th) along the wave direction, w_down = a w e^(-kd) sin(th),
        du_h/dt = -a w^2 e^(-kd) sin(th), dw_down/dt = a w^2 e^(-kd) cos(th), p_d = rho g a e^(-kd) cos(th)."""
        r = _airy_sum(float(t), float(north), float(east), float(depth), self.omega, self.kn, self.ke, self.eps,
                      self.amp, self.k, self.cb, self.sb)
        return (r[0], r[1], r[2]), (r[3], r[4], r[5]), r[6]


def _airy_sum(t, n, e, d, omega, kn, ke, eps, amp, k, cb, sb):
    """The sums of Waves.kinematics: hull_sums' first seven, for a point (no hull)."""
    return hull_sums(t, n, e, d, omega, kn, ke, eps, amp, k, cb, sb, 0.0, 0.0, 0.0)[:7]


def hull_axis(hn: float, he: float, half: float) -> tuple[float, float, float]:
    """The hull a model declared (the horizontal components (R e_x)_N, (R e_x)_E of its body
    x axis and its half-length, model.rk4_step) as ``hull_sums`` takes it: the unit vector
    along it in plan and the half-length it spans there; (0, 0, 0), no hull, for one
    pointing straight down or none declared."""
    h = math.hypot(hn, he)
    if half > 0.0 and h > 1e-9:
        return hn / h, he / h, half * h
    return 0.0, 0.0, 0.0


@njit(cache=True)
def hull_sums(t, n, e, d, omega, kn, ke, eps, amp, k, cb, sb, ux, uy, lh):
    """The sums of Waves.kinematics at the point (returned first; ``_airy_sum``), and
    in the same loop what a hull along the horizontal unit vector (ux, uy), reaching
    +-lh (m) about the point, feels of the waves.  Returns 24 values:
    [0:7] the point's kinematics and head (Waves.kinematics), [7:10] the point's eta,
    d eta/dN, d eta/dE, [10:13] the hull's surface plane, [13:19] the water velocity
    and acceleration averaged along the hull (NED).

    Per component (amplitude a, phase th at the point, wavenumber vector k, its
    projection on the hull kappa = k . u, x = kappa lh), the least-squares line
    eta ~ eta_h + s_h xi over the hull's length xi in [-lh, lh] (uniform weight) of
    a cos(th - kappa xi) is
        eta_h = a F0(x) cos th,    s_h = a kappa F1(x) sin th,
        F0 = sin x / x,   F1 = 3 (sin x - x cos x) / x^3   (3 j1(x)/x),
    and the mean of the component's kinematics along the hull is F0 times its value
    at the point.  F0, F1 -> 1 as x -> 0 (waves long against the hull: the point's
    eta and slope exactly, to O(x^2)); for x >> 1 they average out (|F0| < 0.22
    past the first zero, x = pi: lambda < 2 lh / cos(beta)).  The slope across the
    hull (thin, 0.23 m) is the point's.  The plane is eta_h + (d eta_h/dN, d eta_h/dE)
    . (horizontal offset): the along-hull gradient s_h u, the cross gradient the
    point's.  lh = 0: no hull, the point's values (F0 = F1 = 1).

    [19:24] the waves' velocity gradient at the point, G_ab = d u_a / d x_b (NED, 1/s),
    which ``convective_acceleration`` turns into (v . grad) u: per component, with
    U = a w e^(-kd), u_h = U cos th, w_down = U sin th,
        G_NN = k_N cos(b) U sin th,  G_NE = G_EN = k_N sin(b) U sin th,  G_EE = k_E sin(b) U sin th,
        G_ND = G_DN = -k_N U cos th,  G_ED = G_DE = -k_E U cos th,  G_DD = -(G_NN + G_EE)
    (symmetric, irrotational; traceless, incompressible), returned as
    (G_NN, G_NE, G_EE, G_ND, G_ED)."""
    vn = ve = vd = an = ae = ad = head = 0.0
    gnn = gne = gee = gnd = ged = 0.0
    eta = eta_n = eta_e = 0.0
    etah = eth_n = eth_e = 0.0
    hvn = hve = hvd = han = hae = had = 0.0
    dd = d if d > 0.0 else 0.0  # above the mean level: the z = 0 kinematics
    for i in range(omega.size):
        th = omega[i] * t - kn[i] * n - ke[i] * e + eps[i]
        dec = math.exp(-k[i] * dd)
        cth = math.cos(th)
        sth = math.sin(th)
        c = cth * dec
        s = sth * dec
        aw = amp[i] * omega[i]
        vh = aw * c
        ah = -aw * omega[i] * s
        vn += vh * cb[i]
        ve += vh * sb[i]
        vd += aw * s
        an += ah * cb[i]
        ae += ah * sb[i]
        ad += aw * omega[i] * c
        head += amp[i] * c
        # the velocity gradient at the point (docstring)
        us = aw * s
        gnn += kn[i] * cb[i] * us
        gne += kn[i] * sb[i] * us
        gee += ke[i] * sb[i] * us
        gnd -= kn[i] * vh
        ged -= ke[i] * vh
        # the free surface at the point
        eta += amp[i] * cth
        a_s = amp[i] * sth
        eta_n += a_s * kn[i]
        eta_e += a_s * ke[i]
        # along the hull: least-squares line and mean (F0, F1 of x = kappa lh)
        kap = kn[i] * ux + ke[i] * uy
        x = kap * lh
        x2 = x * x
        if x2 < 1e-2:  # series (|x| < 0.1): the closed forms cancel there
            f0 = 1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0))
            f1 = 1.0 - x2 / 10.0 * (1.0 - x2 / 28.0 * (1.0 - x2 / 54.0))
        else:
            sx = math.sin(x)
            cx = math.cos(x)
            f0 = sx / x
            f1 = 3.0 * (sx - x * cx) / (x2 * x)
        etah += amp[i] * f0 * cth
        red = a_s * kap * (1.0 - f1)  # the along-hull slope's part the fit leaves out
        eth_n += a_s * kn[i] - red * ux
        eth_e += a_s * ke[i] - red * uy
        hvn += f0 * vh * cb[i]
        hve += f0 * vh * sb[i]
        hvd += f0 * aw * s
        han += f0 * ah * cb[i]
        hae += f0 * ah * sb[i]
        had += f0 * aw * omega[i] * c
    return (vn, ve, vd, an, ae, ad, head, eta, eta_n, eta_e, etah, eth_n, eth_e,
            hvn, hve, hvd, han, hae, had, gnn, gne, gee, gnd, ged)


def convective_acceleration(vn, ve, vd, gnn, gne, gee, gnd, ged):
    """(v . grad) u (NED, m/s^2): the waves' velocity gradient (``hull_sums`` [19:24])
    applied to the water's velocity v at the point (current and waves).  Added to the
    local du/dt it makes the material acceleration Du/Dt = du/dt + (v . grad) u of the
    water (Euler: -grad p = rho Du/Dt), the one the Froude-Krylov force and the added
    mass's relative acceleration take (Auton, Hunt & Prud'homme 1988: F = rho V Du/Dt +
    C_M rho V (Du/Dt - dV/dt)).  Its mean in a deep regular wave is k U^2 upward, the
    gradient of the mean set-down of the pressure, -rho |u|^2 / 2 (Bernoulli): without
    it a neutral hull integrating du/dt sank (3 m in 90 s at 8 m under a 1 m, 10 s wave).
    The horizontal part of a regular wave's own term is zero; across components and with
    a current it is not."""
    gdd = -(gnn + gee)
    return (gnn * vn + gne * ve + gnd * vd,
            gne * vn + gee * ve + ged * vd,
            gnd * vn + ged * ve + gdd * vd)


# ---------------------------------------------------------------------------
class Environment:
    """Water column, current and waves of one scenario."""

    def __init__(self, *, lat=-23.97, lon=-46.30, seabed_depth=None, p_atm=P_ATM, g=None,
                 profile=None, current_speed=0.0, current_dir=0.0, current_vertical=0.0,
                 current_profile=None, gm_sigma=0.0, gm_tau=300.0,
                 wave_spectrum="none", hs=0.0, tp=6.0, gamma=3.3, wave_dir=0.0, wave_spreading=0.0,
                 wave_components=120, waves: "Waves | None" = None, seed=0):
        """``waves``: a sea built beforehand (e.g. ``Waves.regular``), used instead of the
        spectrum's, on this environment's g: its wavenumbers follow the deep-water dispersion
        k = w^2 / g of ``self.g``, whatever g it was built with (``Waves.regular``'s default
        G0 is ~0.3 % from gsw.grav at the latitude).  Rebuilt rather than refused: a sea is
        given by its frequencies, amplitudes, directions and phases, and k is the
        environment's to fix; refusing a mismatch would have a caller compute gsw.grav
        before the environment exists.  A copy is rebuilt, the caller's object is left as
        it is; a sea built with this g is used as given (bit for bit)."""
        import gsw

        self.lat = float(lat)  # degrees: a person reads these
        self.lon = float(lon)
        self.seabed_depth = None if seabed_depth is None else float(seabed_depth)
        self.g = float(gsw.grav(self.lat, 0.0)) if g is None else float(g)
        if profile is None:
            profile = np.array([[0.0, 20.0, 35.0]])
        profile = np.asarray(profile, dtype=float)
        z_max = max(200.0, float(profile[-1, 0]), self.seabed_depth or 0.0) + 10.0
        self.water_column = Water(profile, self.lat, self.lon, self.g, p_atm, z_max)
        self.current_base = np.array([current_speed * math.cos(current_dir),
                                      current_speed * math.sin(current_dir), current_vertical])
        self.current_profile = None if current_profile is None else np.asarray(current_profile, dtype=float)
        self.gm_sigma = float(gm_sigma)
        self.gm_tau = float(gm_tau)
        self._rng_current = rng_for(seed, "current")
        # stationary start: the Gauss-Markov state is drawn from its steady distribution
        self._gm = self._rng_current.standard_normal(2) * self.gm_sigma if self.gm_sigma > 0 else np.zeros(2)
        self._t_last = None
        self.waves = None
        if waves is not None:
            if waves.g != self.g:  # k = w^2 / g, k_N = k cos b, k_E = k sin b on this g
                import copy

                waves = copy.copy(waves)
                waves.g = self.g
                waves.k = waves.omega**2 / self.g
                waves.kn = waves.k * waves.cb
                waves.ke = waves.k * waves.sb
            self.waves = waves
        elif wave_spectrum != "none" and hs > 0:
            self.waves = Waves(wave_spectrum, hs, tp, gamma, wave_dir, wave_spreading, wave_components,
                               self.g, rng_for(seed, "waves"))
        self.wave_bound = float(self.waves.amp.sum()) if self.waves is not None else 0.0  # max |eta|
        self.wave_head = 0.0  # dynamic pressure head (m) at the last fill() point

    # -- construction from a scenario table ----------------------------------
    @classmethod
    def from_config(cls, table: dict | None, seed: int | None = 0) -> "Environment":
        """Build from a scenario's ``[environment]`` table (None or {} -> still sea water, 20 C, 35 psu)."""
        t = Table("environment", table)
        kw: dict[str, Any] = dict(seed=seed)
        kw["lat"] = t.num("latitude_deg", -23.97, lo=-89.0, hi=89.0)  # local flat-earth frame: not at a pole
        kw["lon"] = t.num("longitude_deg", -46.30, lo=-180.0, hi=360.0)
        kw["seabed_depth"] = t.num("seabed_depth_m", None, lo=0.0, lo_open=True)
        kw["p_atm"] = t.num("p_atm_pa", P_ATM, lo=5e4, hi=1.2e5)
        kw["g"] = t.num("g", None, lo=9.7, hi=9.9)
        w = t.sub("water")
        prof = w.rows("profile", 3)
        temp = w.num("temperature_c", 20.0, lo=-2.5, hi=40.0)
        sal = w.num("salinity_psu", 35.0, lo=0.0, hi=42.0)
        if prof is not None:
            if np.any(prof[:, 1] < -2.5) or np.any(prof[:, 1] > 40) or np.any(prof[:, 2] < 0) or np.any(prof[:, 2] > 42):
                w.fail("profile", prof.tolist(), "temperatures in [-2.5, 40] C and salinities in [0, 42] psu")
            if w.has("temperature_c") or w.has("salinity_psu"):
                raise ConfigError("environment.water: give either profile or temperature_c/salinity_psu, not both")
        else:
            prof = np.array([[0.0, temp, sal]])
        w.done()
        kw["profile"] = prof
        c = t.sub("current")
        kw["current_speed"] = c.num("speed_m_s", 0.0, lo=0.0, hi=5.0)
        kw["current_dir"] = math.radians(c.num("direction_deg", 0.0, lo=-360.0, hi=360.0))
        kw["current_vertical"] = c.num("vertical_m_s", 0.0, lo=-1.0, hi=1.0)
        kw["current_profile"] = c.rows("profile", 2)
        kw["gm_sigma"] = c.num("gm_sigma_m_s", 0.0, lo=0.0, hi=2.0)
        kw["gm_tau"] = c.num("gm_tau_s", 300.0, lo=0.0, lo_open=True)
        c.done()
        wv = t.sub("waves")
        kw["wave_spectrum"] = wv.string("spectrum", "none", {"none", "pm", "jonswap"})
        kw["hs"] = wv.num("hs_m", 0.0, lo=0.0, hi=20.0)
        kw["tp"] = wv.num("tp_s", 6.0, lo=1.0, hi=30.0)
        kw["gamma"] = wv.num("gamma", 3.3, lo=1.0, hi=7.0)
        kw["wave_dir"] = math.radians(wv.num("direction_deg", 0.0, lo=-360.0, hi=360.0))
        kw["wave_spreading"] = wv.num("spreading", 0.0, lo=0.0, hi=30.0)
        kw["wave_components"] = wv.integer("components", 120, lo=1, hi=2000)
        wv.done()
        t.done()
        return cls(**kw)

    # -- per-step interface ---------------------------------------------------
    def current(self, t: float, depth: float) -> np.ndarray:
        """Current (m/s, NED) at time t and depth; advances the Gauss-Markov state to t
        (x_{k+1} = e^(-dt/tau) x_k + sigma sqrt(1 - e^(-2 dt/tau)) w_k)."""
        if self.gm_sigma > 0:
            if self._t_last is not None and t > self._t_last:
                phi = math.exp(-(t - self._t_last) / self.gm_tau)
                self._gm = phi * self._gm + self.gm_sigma * math.sqrt(1 - phi * phi) * self._rng_current.standard_normal(2)
            if self._t_last is None or t > self._t_last:
                self._t_last = t
        c = self.current_base
        if self.current_profile is not None:
            f = float(np.interp(max(depth, 0.0), self.current_profile[:, 0], self.current_profile[:, 1]))
            c = c * np.array([f, f, 1.0])
        return np.array([c[0] + self._gm[0], c[1] + self._gm[1], c[2]])

    @property
    def uniform(self) -> bool:
        """The same water everywhere and always, but for its density: no waves, and a current
        that changes with neither depth nor time (fill gives the same velocity and acceleration
        wherever and whenever)."""
        return self.waves is None and self.current_profile is None and not self.gm_sigma > 0

    def current_shear(self, depth: float) -> tuple[float, float]:
        """d c / d depth (1/s, NED north and east) of the current's depth profile at ``depth``:
        the profile's factor is piecewise linear (``current``), so its slope on the segment there
        times the base current; (0, 0) without a profile, above its first depth (held at 0) and
        past its last (held)."""
        prof = self.current_profile
        if prof is None or depth <= 0.0:
            return 0.0, 0.0
        z, f = prof[:, 0], prof[:, 1]
        i = int(np.searchsorted(z, depth, side="right"))
        if i <= 0 or i >= z.size or z[i] == z[i - 1]:
            return 0.0, 0.0
        s = (f[i] - f[i - 1]) / (z[i] - z[i - 1])
        return self.current_base[0] * s, self.current_base[1] * s

    def fill(self, env: np.ndarray, t: float, pos_ned) -> np.ndarray:
        """Write the water's velocity and material acceleration (Du/Dt: the local du/dt of the
        waves and their convective (v . grad) u, ``convective_acceleration``), rho and g at the
        vehicle into ``env`` (once per step);
        and, in an env of the full layout, the free surface over the hull as a plane (elevation
        over the CB, slope) and the water velocity and acceleration averaged along the hull, for
        the hull the model declared in ``env`` at its last step (axis and half-length; none
        declared: the point's values), from the same wave components in the same compiled sum
        (``hull_sums``).  Without waves the surface is the mean level.  An 8-long ``env`` (the
        layout before the surface was added) gets the first eight fields only; an 11-long one
        the point's surface as well."""
        n, e, d = float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2])
        c = self.current(t, d)
        size = env.shape[0]
        if self.waves is not None:
            w = self.waves
            ux, uy, lh = (hull_axis(float(env[ENV_HULL_N]), float(env[ENV_HULL_E]), float(env[ENV_HULL_L]))
                          if size >= ENV_LEN else (0.0, 0.0, 0.0))
            r = hull_sums(float(t), n, e, d, w.omega, w.kn, w.ke, w.eps, w.amp, w.k, w.cb, w.sb, ux, uy, lh)
            env[0] = c[0] + r[0]
            env[1] = c[1] + r[1]
            env[2] = c[2] + r[2]
            # the material acceleration Du/Dt: the local du/dt and the convective (v . grad) u at
            # the point, v the water's velocity there (current and waves); along the hull the
            # local part is averaged, the convective one (second order) is the point's
            cn, ce, cd = convective_acceleration(env[0], env[1], env[2], r[19], r[20], r[21], r[22], r[23])
            env[3], env[4], env[5] = r[3] + cn, r[4] + ce, r[5] + cd
            self.wave_head = r[6]
            if size >= ENV_LEN:
                env[ENV_ETA], env[ENV_ETA_N], env[ENV_ETA_E] = r[10], r[11], r[12]
                env[14] = c[0] + r[13]
                env[15] = c[1] + r[14]
                env[16] = c[2] + r[15]
                env[17], env[18], env[19] = r[16] + cn, r[17] + ce, r[18] + cd
            elif size >= ENV_SURFACE_LEN:
                env[ENV_ETA], env[ENV_ETA_N], env[ENV_ETA_E] = r[7], r[8], r[9]
        else:
            env[0], env[1], env[2] = c
            env[3] = env[4] = env[5] = 0.0
            if size >= ENV_SURFACE_LEN:
                env[ENV_ETA] = env[ENV_ETA_N] = env[ENV_ETA_E] = 0.0
            if size >= ENV_LEN:
                env[14], env[15], env[16] = c
                env[17] = env[18] = env[19] = 0.0
        if self.current_profile is not None:
            # and the current's shear, carried by the water's vertical motion (waves, a vertical
            # current): (v . grad) c = v_D dc/d depth, at the CB, along the hull too
            sn, se = self.current_shear(d)
            if sn or se:
                vd = env[2]
                env[3] += vd * sn
                env[4] += vd * se
                if size >= ENV_LEN:
                    env[17] += vd * sn
                    env[18] += vd * se
        env[ENV_RHO] = self.water_column.rho_at(d)
        env[ENV_G] = self.g
        return env

    def water(self, depth: float) -> dict:
        """rho (kg/m^3), pressure (Pa, absolute, hydrostatic), nu (m^2/s), sound_speed (m/s),
        temperature (C), salinity (psu) at a depth below the mean surface."""
        return self.water_column.at(depth)

    def surface_elevation(self, t: float, north: float = 0.0, east: float = 0.0):
        """Free-surface elevation eta (m, up positive) above the mean level."""
        if self.waves is None:
            return np.zeros(np.shape(t)) if np.ndim(t) else 0.0
        return self.waves.elevation(t, north, east)

    def pressure(self, t: float, pos_ned) -> float:
        """Absolute pressure (Pa) at a point: hydrostatic below the mean surface plus the
        linear wave dynamic pressure rho g sum a e^(-kd) cos(th) (DNV-RP-C205 Table 3-1)."""
        n, e, d = float(pos_ned[0]), float(pos_ned[1]), float(pos_ned[2])
        p = self.water_column.pressure_at(d)
        if self.waves is not None:
            eta = self.waves.elevation(t, n, e)
            if d < -eta:
                return self.water_column.p_atm  # the point is in the air
            _, _, head = self.waves.kinematics(t, n, e, d)
            p = max(p + self.water_column.rho_at(d) * self.g * head, self.water_column.p_atm) if d > 0 else \
                self.water_column.p_atm + self.water_column.rho_at(0.0) * self.g * (d + eta)
        return float(p)

    def seabed_altitude(self, depth: float) -> float:
        """Vertical distance from a depth to the seabed (inf without a seabed)."""
        return math.inf if self.seabed_depth is None else self.seabed_depth - depth


def still_water(seed: int | None = 0) -> Environment:
    return Environment.from_config({}, seed)
