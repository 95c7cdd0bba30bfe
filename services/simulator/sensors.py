"""Virtual sensors (paper §4.3): IMU, TCM2 compass, GPS, DVL, depth, analog node.

``SensorSuite(vehicle, scenario, seed).step(t, state, specific_force, envm)`` is called
once per simulator step with the truth state (``model.state_dict``), the specific force at
the body origin (``model.specific_force``; None -> estimated from the state's velocity
differences) and the :class:`~services.simulator.environment.Environment`.  It returns
the samples due at ``t`` as ``[(topic_suffix, fields), ...]``: ``topic_suffix`` is the
declared topic's suffix (``simulator/sensors/imu`` ...), ``fields`` holds every declared
field including ``t`` (the time the sample appears, measurement time + latency) and
``seq`` (per-sensor counter), so ``protocols.schema.encode`` accepts it unchanged.

Every sensor has: white noise, a bias (constant + first-order Gauss-Markov and/or random
walk), a scale factor, quantization, saturation, an output rate, a latency and a mounting
position and orientation.  Each draws from its own ``numpy.random.Generator``
(``environment.rng_for(seed, name)``): the same seed repeats bit for bit, another seed
gives another realisation, and enabling one sensor never changes another's noise.

Parameters: ``vehicle.raw["sensors"][name]`` (the vehicle file's ``[sensors.NAME]``
tables), overridden key by key by ``scenario["sensors"][name]``; the noise, rate
and latency defaults below are Pirajuba's sensors' (reasoned in
``vehicles/pirajuba.toml``).  Mounting positions are the vehicle's alone, given
like the rest of the vehicle file: ``position_m = [x from the nose (aft +),
y starboard, z down from the hull axis]``; a sensor the file does not place sits
at the centre of buoyancy.  Orientations as ``orientation_deg = [roll,
pitch, yaw]`` of the sensor axes relative to the body axes (Z-Y-X).
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from protocols import topics

from .environment import (ENV_ETA, ENV_ETA_E, ENV_SURFACE_LEN, G0, ConfigError, Environment, Table, hull_axis,
                          hull_sums, rng_for)
from .faults import FaultInjector

DEG = math.pi / 180.0
# Allan deviation of flicker (bias-instability) noise: sigma_A = B sqrt(2 ln 2 / pi) = 0.664 B
# (IEEE Std 952-1997, Annex C).
ALLAN_FLICKER = math.sqrt(2 * math.log(2) / math.pi)


def _gm_allan_peak() -> float:
    """Peak of the Allan deviation of a first-order Gauss-Markov process of unit variance:
    sigma_A^2(tau) = (2 / x) [1 - (3 - 4 e^-x + e^-2x) / (2 x)], x = tau / T_c (IEEE Std 952,
    Annex C, exponentially correlated noise); max 0.617 at tau = 1.89 T_c."""
    x = np.linspace(0.05, 20.0, 40000)
    return float(np.sqrt((2 / x) * (1 - (3 - 4 * np.exp(-x) + np.exp(-2 * x)) / (2 * x))).max())


GM_ALLAN_PEAK = _gm_allan_peak()
# A Gauss-Markov bias of std sigma = B * 0.664 / 0.617 has its Allan-deviation bump at
# 0.664 B: the plot reads the datasheet's bias instability B the way a datasheet is read.
BIAS_INSTABILITY_TO_GM_SIGMA = ALLAN_FLICKER / GM_ALLAN_PEAK

# WGS-84 (NIMA TR8350.2): local radii for the flat-earth lat/lon of a local NED offset
WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3


class SensorConfigError(ConfigError):
    """A sensor table is wrong: names sensors.NAME.field, the value and the expectation."""


# ---------------------------------------------------------------------------
def rot_from_quat(qw, qx, qy, qz) -> np.ndarray:
    """R_nb (body -> NED) of a unit quaternion (w, x, y, z)."""
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz) or 1.0
    w, x, y, z = qw / n, qx / n, qy / n, qz / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rot_from_euler(phi, theta, psi) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi) (Fossen 2011, Eq. 2.18): frame a -> frame b for Euler
    angles of a relative to b."""
    cf, sf, ct, st, cp, sp = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi)
    return np.array([
        [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
        [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
        [-st, ct * sf, ct * cf],
    ])


def euler_from_rot(r: np.ndarray) -> tuple[float, float, float]:
    """(phi, theta, psi) of R_nb, Z-Y-X."""
    theta = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    return math.atan2(r[2, 1], r[2, 2]), theta, math.atan2(r[1, 0], r[0, 0])


def cross(a, b) -> np.ndarray:
    """a x b for 3-vectors (np.cross costs ~10 us per call on small arrays)."""
    a0, a1, a2 = a
    b0, b1, b2 = b
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def wrap_2pi(a: float) -> float:
    a = math.fmod(a, 2 * math.pi)
    return a + 2 * math.pi if a < 0 else a


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def quantize(x, step):
    """Round to the nearest multiple of ``step`` (step 0: no quantization)."""
    if step <= 0:
        return x
    return np.round(np.asarray(x) / step) * step


class Channel:
    """One measured quantity on m axes:
    y = (1 + s) x + b0 + b_gm + b_rw + sigma_w n, saturated to [lo, hi], quantized to ``res``.
    b_gm: first-order Gauss-Markov, b_gm(k+1) = e^(-dt/Tc) b_gm(k) + sigma sqrt(1 - e^(-2dt/Tc)) n
    (exact discretisation, stationary start); b_rw: random walk, b_rw += q sqrt(dt) n.
    Three normals per axis are drawn every call whatever is enabled, so the streams stay aligned."""

    def __init__(self, rng, m, white=0.0, bias=0.0, gm_sigma=0.0, gm_tau=math.inf, rw=0.0, scale=0.0,
                 res=0.0, lo=-math.inf, hi=math.inf):
        self.rng, self.m = rng, m
        self.white = float(white)
        self.bias = np.broadcast_to(np.asarray(bias, dtype=float), (m,)).copy()
        self.gm_sigma, self.gm_tau, self.rw = float(gm_sigma), float(gm_tau), float(rw)
        self.scale = np.broadcast_to(np.asarray(scale, dtype=float), (m,)).copy()
        self.res, self.lo, self.hi = float(res), float(lo), float(hi)
        self.b_gm = rng.standard_normal(m) * self.gm_sigma
        self.b_rw = np.zeros(m)

    def __call__(self, x, dt: float):
        """(y, saturated) for the truth x (m values) over the interval dt.  Python floats on
        the channel's few axes: the same IEEE operations in the same order as numpy's
        elementwise ones (bit for bit the same y; Channel.reference is that numpy form), at
        less than half numpy's cost on 1-3 elements (5.9 against 13.5 us), in every step."""
        xs = x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]
        if len(xs) != self.m:          # (numpy would broadcast a scalar or refuse; zip would cut short)
            raise ValueError(f"Channel of {self.m} axes given {len(xs)} values")
        n0, n1, n2 = self.rng.standard_normal((3, self.m)).tolist()
        if self.gm_sigma > 0 and dt > 0:
            phi = math.exp(-dt / self.gm_tau)
            c = self.gm_sigma * math.sqrt(1 - phi * phi)
            self.b_gm = np.array([phi * b + c * w for b, w in zip(self.b_gm.tolist(), n0)])
        if self.rw > 0 and dt > 0:
            c = self.rw * math.sqrt(dt)
            self.b_rw = np.array([b + c * w for b, w in zip(self.b_rw.tolist(), n1)])
        white, lo, hi = self.white, self.lo, self.hi
        y = [xi * (1 + sc) + b0 + bg + br + white * w
             for xi, sc, b0, bg, br, w in zip(xs, self.scale.tolist(), self.bias.tolist(), self.b_gm.tolist(),
                                               self.b_rw.tolist(), n2)]
        sat = any(v < lo or v > hi for v in y)
        if sat:
            y = [min(max(v, lo), hi) if v == v else v for v in y]      # (NaN stays NaN, as np.clip)
        res = self.res
        if res > 0:
            # (np.round keeps the sign of a zero: -0.4 -> -0.0; copysign gives round's 0 that sign)
            y = [math.copysign(round(q), q) * res if math.isfinite(q) else q * res for q in [v / res for v in y]]
        return np.array(y), sat

    def reference(self, x, dt: float):
        """The numpy form of __call__ (the same draws, the same state updates): what the
        Python-float form is tested against, bit for bit."""
        n = self.rng.standard_normal((3, self.m))
        if self.gm_sigma > 0 and dt > 0:
            phi = math.exp(-dt / self.gm_tau)
            self.b_gm = phi * self.b_gm + self.gm_sigma * math.sqrt(1 - phi * phi) * n[0]
        if self.rw > 0 and dt > 0:
            self.b_rw = self.b_rw + self.rw * math.sqrt(dt) * n[1]
        y = np.asarray(x, dtype=float) * (1 + self.scale) + self.bias + self.b_gm + self.b_rw + self.white * n[2]
        sat = bool(np.any(y < self.lo) or np.any(y > self.hi))
        if sat:
            y = np.clip(y, self.lo, self.hi)
        if self.res > 0:
            y = np.round(y / self.res) * self.res
        return y, sat


def _channel(t: Table, rng, m, prefix, unit_scale=1.0, res_default=0.0, range_default=math.inf,
             lo_zero=False, noise=0.0, bias_sigma=0.0, bias_tau=300.0):
    """A Channel from the generic keys {prefix}_noise (white, 1 sigma per sample), _bias (constant),
    _bias_sigma and _bias_tau_s (Gauss-Markov), _bias_rw (random walk, per sqrt(s)), _scale_ppm,
    _resolution, _range; values in the table's unit (x unit_scale -> SI)."""
    white = t.num(f"{prefix}_noise", noise, lo=0.0) * unit_scale
    bias = t.vec(f"{prefix}_bias", m, [0.0] * m, scalar_ok=True) * unit_scale
    gs = t.num(f"{prefix}_bias_sigma", bias_sigma, lo=0.0) * unit_scale
    gt = t.num(f"{prefix}_bias_tau_s", bias_tau, lo=0.0, lo_open=True)
    rw = t.num(f"{prefix}_bias_rw", 0.0, lo=0.0) * unit_scale
    sc = t.vec(f"{prefix}_scale_ppm", m, [0.0] * m, scalar_ok=True) * 1e-6
    res = t.num(f"{prefix}_resolution", res_default, lo=0.0) * unit_scale
    rng_ = t.num(f"{prefix}_range", range_default if math.isfinite(range_default) else None, lo=0.0, lo_open=True)
    hi = math.inf if rng_ is None else rng_ * unit_scale
    return Channel(rng, m, white, bias, gs, gt, rw, sc, res, 0.0 if lo_zero else -hi, hi)


# ---------------------------------------------------------------------------
class Context:
    """The truth of one step, with lazily derived quantities shared by the sensors."""

    __slots__ = ("t", "s", "sf", "env", "omega", "omega_dot", "vb", "_r", "dt")

    def __init__(self):
        self._r = None

    @property
    def r_nb(self) -> np.ndarray:
        if self._r is None:
            s = self.s
            self._r = rot_from_quat(s["qw"], s["qx"], s["qy"], s["qz"])
        return self._r

    def point_velocity_body(self, r_b):
        """Velocity over ground (body axes) of a point r_b of the body: v + w x r."""
        return self.vb + cross(self.omega, r_b)

    def point_ned(self, r_b):
        s = self.s
        return np.array([s["x"], s["y"], s["z"]]) + self.r_nb @ r_b


class Sensor:
    name = ""
    topic = None

    def __init__(self, table: Table, seed, geometry):
        self.t = table
        self.enabled = table.boolean("enabled", True)
        self.rate = table.num("rate_hz", self.DEFAULT_RATE, lo=0.0, lo_open=True)
        self.period = 1.0 / self.rate
        self.latency = table.num("latency_s", self.DEFAULT_LATENCY, lo=0.0, hi=10.0)
        self.rng = rng_for(seed, self.name)
        # a sensor whose position the vehicle file does not give sits at the centre of
        # buoyancy (the body origin): no vehicle's numbers stand in for it
        self.r_b = geometry.body_point(table.vec("position_m", 3, geometry.cb_from_nose()))
        o = table.vec("orientation_deg", 3, self.DEFAULT_ORIENTATION) * DEG
        self.r_bs = rot_from_euler(*o)  # sensor axes -> body axes
        self.r_sb = self.r_bs.T
        self.next_k = 0
        self.t_last = None

    DEFAULT_RATE = 10.0
    DEFAULT_LATENCY = 0.0
    DEFAULT_ORIENTATION = (0.0, 0.0, 0.0)

    def due(self, t: float) -> bool:
        """Sample k is due at k / rate; a step that passes several samples gives one."""
        if t + 1e-9 >= self.next_k * self.period:
            self.next_k = int(math.floor((t + 1e-9) * self.rate)) + 1
            return True
        return False

    def sample(self, t: float, c: Context) -> dict | None:
        dt = self.period if self.t_last is None else t - self.t_last
        self.t_last = t
        return self.measure(t, c, dt)

    def measure(self, t, c, dt) -> dict | None:  # pragma: no cover - abstract
        raise NotImplementedError

    def make_ideal(self):
        """No noise, bias, scale factor, dropouts or hard iron (rates, latency, ADCs and
        saturation stay): the truth as the sensor's interface carries it."""
        for v in vars(self).values():
            if isinstance(v, Channel):
                v.white = v.gm_sigma = v.rw = 0.0
                v.bias[:] = 0.0
                v.scale[:] = 0.0
                v.b_gm[:] = 0.0
                if self.name not in ("depth", "analog"):
                    v.res = 0.0
        if hasattr(self, "dropout"):
            self.dropout = 0.0
        if hasattr(self, "hard_iron"):
            self.hard_iron = np.zeros(3)
        if hasattr(self, "latlon_res"):
            self.latlon_res = 0.0


class Imu(Sensor):
    """Specific force (gravity included) and angular rate at the IMU's position, sensor axes:
    f_s = R_sb [f_o + w_dot x r + w x (w x r)] (rigid-body lever arm), w_s = R_sb w.
    Datasheet units: ARW (deg/sqrt(h)), bias instability (deg/h), VRW (m/s/sqrt(h)),
    accelerometer bias instability (mg); white noise per sample = density x sqrt(rate)."""
    name, topic = "imu", topics.IMU
    DEFAULT_RATE = 100.0
    DEFAULT_LATENCY = 0.005

    def __init__(self, table, seed, geometry):
        super().__init__(table, seed, geometry)
        t = table
        rate = self.rate
        g_arw = t.num("gyro_arw_deg_rt_h", 0.26, lo=0.0) * DEG / 60.0  # deg/sqrt(h) -> rad/s/sqrt(Hz)
        g_bi = t.num("gyro_bias_instability_deg_h", 5.1, lo=0.0) * DEG / 3600.0
        g_tc = t.num("gyro_bias_corr_time_s", 100.0, lo=0.0, lo_open=True)
        g_rrw = t.num("gyro_rrw_deg_h_rt_h", 0.0, lo=0.0) * DEG / 3600.0 / 60.0  # deg/h/sqrt(h) -> rad/s^2/sqrt(Hz)
        g_b0 = t.vec("gyro_bias_deg_h", 3, [0.0] * 3, scalar_ok=True) * DEG / 3600.0
        g_sf = t.vec("gyro_scale_factor_ppm", 3, [0.0] * 3, scalar_ok=True) * 1e-6
        g_res = t.num("gyro_resolution_deg_s", 0.0, lo=0.0) * DEG
        g_rng = t.num("gyro_range_deg_s", 450.0, lo=0.0, lo_open=True) * DEG
        a_vrw = t.num("accel_vrw_m_s_rt_h", 0.029, lo=0.0) / 60.0  # m/s/sqrt(h) -> m/s^2/sqrt(Hz)
        a_bi = t.num("accel_bias_instability_mg", 0.07, lo=0.0) * 1e-3 * G0
        a_tc = t.num("accel_bias_corr_time_s", 100.0, lo=0.0, lo_open=True)
        a_rw = t.num("accel_rw_m_s2_rt_s", 0.0, lo=0.0)
        a_b0 = t.vec("accel_bias_mg", 3, [0.0] * 3, scalar_ok=True) * 1e-3 * G0
        a_sf = t.vec("accel_scale_factor_ppm", 3, [0.0] * 3, scalar_ok=True) * 1e-6
        a_res = t.num("accel_resolution_m_s2", 0.0, lo=0.0)
        a_rng = t.num("accel_range_g", 18.0, lo=0.0, lo_open=True) * G0
        self.gyro = Channel(self.rng, 3, g_arw * math.sqrt(rate), g_b0, g_bi * BIAS_INSTABILITY_TO_GM_SIGMA, g_tc,
                            g_rrw, g_sf, g_res, -g_rng, g_rng)
        self.accel = Channel(self.rng, 3, a_vrw * math.sqrt(rate), a_b0, a_bi * BIAS_INSTABILITY_TO_GM_SIGMA, a_tc,
                             a_rw, a_sf, a_res, -a_rng, a_rng)
        self.arw = g_arw
        self.vrw = a_vrw
        self.bias_instability = g_bi

    def make_ideal(self):
        super().make_ideal()
        self.arw = self.vrw = 0.0

    def truth(self, c: Context):
        r = self.r_b
        w = c.omega
        f = c.sf + cross(c.omega_dot, r) + cross(w, cross(w, r))
        return self.r_sb @ f, self.r_sb @ w

    def measure(self, t, c, dt):
        f, w = self.truth(c)
        if dt > 0:  # white noise of a sample averaged over the actual interval: sigma = N / sqrt(dt)
            self.gyro.white = self.arw / math.sqrt(dt)
            self.accel.white = self.vrw / math.sqrt(dt)
        a, sa = self.accel(f, dt)
        g, sg = self.gyro(w, dt)
        return dict(ax=float(a[0]), ay=float(a[1]), az=float(a[2]), gx=float(g[0]), gy=float(g[1]),
                    gz=float(g[2]), valid=not (sa or sg))


class Compass(Sensor):
    """TCM2-style: tilt from its two-axis inclinometer (gravity-referenced: it reads the
    specific force, so accelerations tilt it like the real fluid sensor), heading from a
    three-axis magnetometer in the earth's field (declination D, inclination I, intensity F)
    plus a hard-iron offset (sensor axes), tilt-compensated with the measured roll/pitch:
    X_h = m_x cos(th) + m_y sin(ph) sin(th) + m_z cos(ph) sin(th), Y_h = m_y cos(ph) - m_z sin(ph),
    heading = atan2(-Y_h, X_h) (magnetic; true heading = magnetic + D)."""
    name, topic = "compass", topics.COMPASS
    DEFAULT_RATE = 10.0
    DEFAULT_LATENCY = 0.04

    def __init__(self, table, seed, geometry):
        super().__init__(table, seed, geometry)
        t = table
        d = t.num("declination_deg", -21.0, lo=-180.0, hi=180.0) * DEG
        inc = t.num("inclination_deg", -38.0, lo=-90.0, hi=90.0) * DEG
        f = t.num("field_ut", 23.0, lo=0.0, lo_open=True)
        self.declination = d
        self.m_n = f * np.array([math.cos(inc) * math.cos(d), math.cos(inc) * math.sin(d), math.sin(inc)])
        self.hard_iron = t.vec("hard_iron_ut", 3, [0.0, 0.0, 0.0])
        self.mag = _channel(t, self.rng, 3, "field", 1.0)  # uT (0: the TCM2 noise is given on the heading)
        self.tilt = _channel(t, self.rng, 2, "tilt", DEG, res_default=0.1, noise=0.1)
        self.head = _channel(t, self.rng, 1, "heading", DEG, res_default=0.1, noise=0.3,
                              bias_sigma=0.3, bias_tau=60.0)
        self.tilt_limit = t.num("tilt_limit_deg", 50.0, lo=0.0, hi=90.0) * DEG

    def truth_heading(self, c: Context) -> float:
        return wrap_2pi(euler_from_rot(c.r_nb @ self.r_bs)[2] - self.declination)

    def measure(self, t, c, dt):
        r_ns = c.r_nb @ self.r_bs
        w = c.omega
        fb = c.sf + cross(c.omega_dot, self.r_b) + cross(w, cross(w, self.r_b))
        fs = self.r_sb @ fb
        roll = math.atan2(-fs[1], -fs[2])
        pitch = math.atan2(fs[0], math.hypot(fs[1], fs[2]))
        (roll, pitch), _ = self.tilt(np.array([roll, pitch]), dt)
        m, _ = self.mag(r_ns.T @ self.m_n + self.hard_iron, dt)
        cf, sf, ct, st = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        xh = m[0] * ct + m[1] * sf * st + m[2] * cf * st
        yh = m[1] * cf - m[2] * sf
        h = math.atan2(-yh, xh)
        (h,), _ = self.head(np.array([h]), dt)
        valid = bool(abs(roll) <= self.tilt_limit and abs(pitch) <= self.tilt_limit)
        return dict(heading=wrap_2pi(float(h)), pitch=float(pitch), roll=float(roll), valid=valid)


class Gps(Sensor):
    """Fix only while the antenna is above the free surface, and only ``fix_delay_s`` after it
    last came out of the water; position error = Gauss-Markov (multipath/atmosphere) + white,
    metres per axis; lat/lon from the local NED offset with the WGS-84 radii at the origin
    (meridian M = a(1-e^2)/(1-e^2 sin^2 lat)^1.5, prime vertical N = a/(1-e^2 sin^2 lat)^0.5)."""
    name, topic = "gps", topics.GPS
    DEFAULT_RATE = 1.0
    DEFAULT_LATENCY = 0.1

    def __init__(self, table, seed, geometry):
        super().__init__(table, seed, geometry)
        t = table
        self.fix_delay = t.num("fix_delay_s", 5.0, lo=0.0)
        self.report_no_fix = t.boolean("report_no_fix", True)
        self.sats = t.integer("sats", 8, lo=4, hi=32)
        self.hdop = t.num("hdop", 1.0, lo=0.5, hi=50.0)
        self.pos = _channel(t, self.rng, 2, "horizontal", 1.0, noise=1.0, bias_sigma=2.0, bias_tau=300.0)
        self.alt_ch = _channel(t, self.rng, 1, "vertical", 1.0, noise=2.0, bias_sigma=3.0, bias_tau=300.0)
        self.vel = _channel(t, self.rng, 2, "velocity", 1.0, noise=0.05)
        self.latlon_res = t.num("latlon_resolution_deg", 1e-4 / 60.0, lo=0.0) * DEG  # NMEA ddmm.mmmm
        self.t_out = None  # time the antenna last came out of the water
        self.above = False
        self.origin = None

    def track(self, t, c: Context, envm: Environment):
        """Called every step: follows the antenna in and out of the water."""
        p = c.point_ned(self.r_b)
        z = p[2]
        if z > 1.0 + envm.wave_bound:
            above = False  # deep: no need to evaluate the waves
        elif z < -envm.wave_bound:
            above = True
        else:
            above = z < -envm.surface_elevation(t, p[0], p[1])
        if above and not self.above:
            self.t_out = t
        self.above = above
        return p

    def measure(self, t, c, dt):
        envm = c.env
        has_fix = self.above and self.t_out is not None and t - self.t_out >= self.fix_delay - 1e-9
        if not has_fix:
            if not self.report_no_fix:
                return None
            return dict(fix=False, lat=0.0, lon=0.0, alt=0.0, north=0.0, east=0.0, sog=0.0, cog=0.0,
                        sats=0, hdop=99.99)
        p = c.point_ned(self.r_b)
        ne, _ = self.pos(p[:2], dt)
        (alt,), _ = self.alt_ch(np.array([-p[2]]), dt)
        v = c.r_nb @ c.point_velocity_body(self.r_b)
        vn, _ = self.vel(v[:2], dt)
        lat0, lon0 = envm.lat * DEG, envm.lon * DEG
        s2 = math.sin(lat0) ** 2
        m_rad = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
        n_rad = WGS84_A / math.sqrt(1 - WGS84_E2 * s2)
        lat = float(quantize(lat0 + ne[0] / m_rad, self.latlon_res))
        lon = float(quantize(lon0 + ne[1] / (n_rad * math.cos(lat0)), self.latlon_res))
        north = (lat - lat0) * m_rad
        east = (lon - lon0) * n_rad * math.cos(lat0)
        return dict(fix=True, lat=lat, lon=lon, alt=float(alt), north=float(north), east=float(east),
                    sog=float(math.hypot(vn[0], vn[1])), cog=wrap_2pi(math.atan2(vn[1], vn[0])),
                    sats=self.sats, hdop=self.hdop)


class Dvl(Sensor):
    """Janus four-beam DVL: beam i at ``beam_angle_deg`` from the sensor z axis, azimuth
    45 + 90 i deg; each beam measures b_i . v_s (+ noise, scale factor) if its slant range to a
    flat seabed lies in [min_altitude, max_altitude] / cos(beam angle) and it did not drop out;
    with >= 3 good beams v_s = B+ m (least squares), else no lock.  Altitude: mean of the good
    beams' range x cos(beam angle)."""
    name, topic = "dvl", topics.DVL
    DEFAULT_RATE = 5.0
    DEFAULT_LATENCY = 0.05

    def __init__(self, table, seed, geometry):
        super().__init__(table, seed, geometry)
        t = table
        a = t.num("beam_angle_deg", 30.0, lo=5.0, hi=60.0) * DEG
        self.cos_a = math.cos(a)
        self.min_alt = t.num("min_altitude_m", 0.5, lo=0.0)
        self.max_alt = t.num("max_altitude_m", 80.0, lo=0.0, lo_open=True)
        if self.max_alt <= self.min_alt:
            t.fail("max_altitude_m", self.max_alt, f"more than min_altitude_m = {self.min_alt}")
        self.dropout = t.num("beam_dropout", 0.02, lo=0.0, hi=1.0)
        az = np.array([45.0, 135.0, 225.0, 315.0]) * DEG
        self.beams = np.stack([math.sin(a) * np.cos(az), math.sin(a) * np.sin(az), np.full(4, math.cos(a))], axis=1)
        self.beam_ch = _channel(t, self.rng, 4, "beam", 1.0, noise=0.01)  # m/s along each beam
        self.out_ch = _channel(t, self.rng, 3, "velocity", 1.0, res_default=0.001, bias_sigma=0.002,
                               bias_tau=600.0)  # PD0: mm/s
        self.alt_ch = _channel(t, self.rng, 1, "altitude", 1.0, res_default=0.01, noise=0.05)
        self._pinv = {}

    def solve(self, mask: tuple) -> np.ndarray:
        if mask not in self._pinv:
            self._pinv[mask] = np.linalg.pinv(self.beams[list(mask)])
        return self._pinv[mask]

    def measure(self, t, c, dt):
        envm = c.env
        p = c.point_ned(self.r_b)
        v_s = self.r_sb @ c.point_velocity_body(self.r_b)
        m, _ = self.beam_ch(self.beams @ v_s, dt)
        drop = self.rng.random(4) < self.dropout
        none = dict(lock=False, vx=0.0, vy=0.0, vz=0.0, altitude=0.0)
        if envm.seabed_depth is None or p[2] < 0.05:  # no seabed / transducer out of the water
            return none
        h = envm.seabed_depth - p[2]
        down = (c.r_nb @ self.r_bs @ self.beams.T)[2]  # vertical component of each beam, NED
        good = []
        ranges = []
        for i in range(4):
            if drop[i] or down[i] <= 1e-3 or h <= 0:
                continue
            rng_i = h / down[i]
            if self.min_alt / self.cos_a <= rng_i <= self.max_alt / self.cos_a:
                good.append(i)
                ranges.append(rng_i)
        if len(good) < 3:
            return none
        v = self.solve(tuple(good)) @ m[good]
        v, _ = self.out_ch(v, dt)
        (alt,), _ = self.alt_ch(np.array([np.mean(ranges) * self.cos_a]), dt)
        return dict(lock=True, vx=float(v[0]), vy=float(v[1]), vz=float(v[2]), altitude=float(alt))


class Depth(Sensor):
    """Absolute pressure at the sensor (hydrostatic from the TEOS-10 water column + linear wave
    dynamic pressure), with the transducer's noise/bias/scale, read by an ADC of ``adc_bits``
    over [p_min_pa, p_max_pa]; depth is converted back through the same water model (what the
    embedded software's calibration does).  Saturation -> valid false."""
    name, topic = "depth", topics.DEPTH
    DEFAULT_RATE = 10.0
    DEFAULT_LATENCY = 0.002

    def __init__(self, table, seed, geometry):
        super().__init__(table, seed, geometry)
        t = table
        self.p_min = t.num("p_min_pa", 0.0, lo=0.0)
        self.p_max = t.num("p_max_pa", 1.1e6, lo=0.0, lo_open=True)
        if self.p_max <= self.p_min:
            t.fail("p_max_pa", self.p_max, f"more than p_min_pa = {self.p_min}")
        self.bits = t.integer("adc_bits", 12, lo=4, hi=24)
        self.lsb = (self.p_max - self.p_min) / (2 ** self.bits)
        self.ch = _channel(t, self.rng, 1, "pressure", 1.0, noise=100.0, bias_sigma=200.0, bias_tau=3600.0)  # Pa

    def measure(self, t, c, dt):
        envm = c.env
        p_true = envm.pressure(t, c.point_ned(self.r_b))
        (p,), _ = self.ch(np.array([p_true]), dt)
        code = math.floor((p - self.p_min) / self.lsb + 0.5)
        valid = 0 <= code < 2 ** self.bits
        code = min(max(code, 0), 2 ** self.bits - 1)
        p_q = self.p_min + code * self.lsb
        depth = envm.water_column.depth_from_pressure(p_q)
        return dict(depth=float(depth), pressure=float(p_q), valid=bool(valid))


class Analog(Sensor):
    """The analog node's channels (paper §2, RCM4200 A/D): fin-servo and motor currents and
    the liquid-level (leak) alarm.  Simple documented models:
    fin i: hinge moment M_h = N_i (arm c_bar) of an all-moving fin whose centre of pressure
    is ``hinge_arm_chords`` x c_bar behind its shaft (c_bar: the mean chord), with N_i the
    normal force on the fin's own panel from the dynamics' fin model
    (``model.fin_panel_normal_forces``, the very ``model.fin_force`` that moves the vehicle:
    local inflow with the vehicle's rotation and the current, equivalent angle of attack,
    stall and the flat plate past it, immersion; the panel's lift K_W(B) C_L q S, the body
    carry-over K_B(W) acting on the hull); I_fin = I_idle + |M_h| / k_servo + k_rate |d delta / dt|.
    As in the dynamics the fins pierce the local wave surface (``surface``: ``model.surface_plane``
    of the plane ``Environment.fill`` sums over the hull), not the mean level, and the inflow is
    the state's velocity relative to the water (u_r, v_r, w_r: ``model.outputs``, the water of
    ``model.water_motion``, near the surface the hull's average);
    motor: I_m = I_0 + |Q_prop| / (n_gear eta_gear K_t).  Each current read by an ADC of
    ``adc_bits`` over [0, current_range_a].  leak: true while a leak fault is active.
    Without a vehicle (a sensor tested alone) there is no fin to load: the fin currents are
    the idle and slewing currents."""
    name, topic = "analog", topics.ANALOG
    DEFAULT_RATE = 10.0
    DEFAULT_LATENCY = 0.002

    def __init__(self, table, seed, geometry):
        super().__init__(table, seed, geometry)
        t = table
        fins = geometry.fins
        self.c_bar = (fins.root_chord + fins.tip_chord) / 2 if fins else 0.0
        fm = geometry.fin_model() if self.enabled else None  # (F, K_W(B), P) or None
        self.fin_model = fm[:2] if fm is not None else None  # (F, K_W(B))
        self._P = fm[2] if fm is not None else None  # the dynamics' parameter vector (hull reach, length)
        self._plane = np.zeros(ENV_SURFACE_LEN)  # an env of the surface layout: [8:11] the plane over the hull
        self._n = np.zeros(4)  # normal force on each fin, N
        self.arm = t.num("hinge_arm_chords", 0.05, lo=0.0, hi=1.0)
        self.i_idle = t.num("servo_idle_a", 0.01, lo=0.0)
        self.k_servo = t.num("servo_torque_per_amp_nm_a", 0.4, lo=0.0, lo_open=True)
        self.k_rate = t.num("servo_rate_current_a_s_rad", 0.06, lo=0.0)
        self.i0 = t.num("motor_no_load_a", 0.3, lo=0.0)
        self.kt = t.num("motor_kt_nm_a", 0.03, lo=0.0, lo_open=True)
        self.gear = t.num("gear_ratio", 5.0, lo=0.0, lo_open=True)
        self.eta = t.num("gear_efficiency", 0.85, lo=0.0, hi=1.0, lo_open=True)
        self.bits = t.integer("adc_bits", 12, lo=4, hi=24)
        self.fin_range = t.num("fin_current_range_a", 3.0, lo=0.0, lo_open=True)
        self.motor_range = t.num("motor_current_range_a", 10.0, lo=0.0, lo_open=True)
        self.fin_ch = _channel(t, self.rng, 4, "fin_current", 1.0, noise=0.005)
        self.motor_ch = _channel(t, self.rng, 1, "motor_current", 1.0, noise=0.02)
        self.prev = None
        self.faults = None
        if self.fin_model is not None:  # compile (numba) before the first sample, not in it
            from .model import surface_plane

            z1 = np.zeros(1)
            hull_sums(0.0, 0.0, 0.0, 0.0, z1, z1, z1, z1, z1, z1, z1, z1, 0.0, 0.0, 0.0)
            zs, Rs, _ = surface_plane(10.0, np.eye(3).reshape(9), self._plane, self._P)
            self._normal_forces(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, zs, Rs, np.zeros(4), 1025.0)

    def _normal_forces(self, ur, vr, wr, p, q, r, z, R, fins, rho):
        from .model import fin_panel_normal_forces

        F, k_wb = self.fin_model
        self._n[:] = 0.0
        fin_panel_normal_forces(ur, vr, wr, p, q, r, z, R, fins, F, F.shape[0], k_wb, rho, self._n)
        return self._n

    def surface(self, c: Context):
        """(z_s, Rs) of ``model.surface_plane``: the CB's depth below the local free surface
        and R with its third row R^T n, n = (d eta_h/dN, d eta_h/dE, 1), the basis on which the
        dynamics take the fins' immersion (``model.fin_efforts``), at the step's truth.  The
        plane (eta_h, grad eta_h) is what ``Environment.fill`` writes for the dynamics: the
        least-squares plane of the waves over the hull (``environment.hull_sums``) the model
        declares, the horizontal body axis (R e_x)_N, (R e_x)_E with half-length l = P_LHULL
        (``model.rk4_step``), at the CB (x, y, z) at time t.  Summed here, not by ``fill``, which
        also advances the current's Gauss-Markov state.  Still water: the plane is zero, and
        z_s = z and Rs = R bit for bit (the mean level)."""
        from .model import P_LHULL, surface_plane

        s = c.s
        R = c.r_nb.reshape(9)  # body -> NED, row-major as model.rotation
        plane = self._plane
        w = c.env.waves
        if w is not None:
            # the hull declared as model.rk4_step does, taken as Environment.fill takes it
            ux, uy, lh = hull_axis(float(R[0]), float(R[3]), float(self._P[P_LHULL]))
            r = hull_sums(float(c.t), float(s["x"]), float(s["y"]), float(s["z"]), w.omega, w.kn, w.ke, w.eps,
                          w.amp, w.k, w.cb, w.sb, ux, uy, lh)
            plane[ENV_ETA:ENV_ETA_E + 1] = r[10:13]
        else:
            plane[ENV_ETA:ENV_ETA_E + 1] = 0.0
        zs, Rs, _ = surface_plane(float(s["z"]), R, plane, self._P)
        return zs, Rs

    def hinge_moments(self, c: Context, fins) -> np.ndarray:
        """M_h,i = N_i (arm c_bar), N m, at the step's truth: the velocity relative to the
        water (u_r, v_r, w_r: current and waves in, the water ``model.water_motion`` gives the
        dynamics), the rates, the depth and attitude against the local surface (``surface``:
        a fin out of the water in a trough carries no load), the fin angles ``fins`` (rad) and
        the water's density at the vehicle, as the dynamics take them."""
        if self.fin_model is None:
            return np.zeros(4)
        s = c.s
        rho = c.env.water_column.rho_at(s["z"])  # what Environment.fill gives the dynamics
        zs, Rs = self.surface(c)
        n = self._normal_forces(s["u_r"], s["v_r"], s["w_r"], s["p"], s["q"], s["r"], zs, Rs, fins, rho)
        return n * (self.arm * self.c_bar)

    def adc(self, i, full):
        lsb = full / 2 ** self.bits
        return np.clip(np.floor(np.asarray(i) / lsb + 0.5), 0, 2 ** self.bits - 1) * lsb

    def truth(self, c: Context, dt):
        s = c.s
        fins = np.array([s["delta_1"], s["delta_2"], s["delta_3"], s["delta_4"]])
        rate = np.zeros(4) if self.prev is None or dt <= 0 else (fins - self.prev) / dt
        self.prev = fins
        m_h = self.hinge_moments(c, fins)
        i_fin = self.i_idle + np.abs(m_h) / self.k_servo + self.k_rate * np.abs(rate)
        i_m = self.i0 + abs(s["prop_torque"]) / (self.gear * self.eta * self.kt) if abs(s["prop_rps"]) > 1e-6 or abs(s["prop_torque"]) > 0 else 0.0
        return i_fin, i_m

    def measure(self, t, c, dt):
        i_fin, i_m = self.truth(c, dt)
        f, _ = self.fin_ch(i_fin, dt)
        (m,), _ = self.motor_ch(np.array([i_m]), dt)
        f = self.adc(f, self.fin_range)
        m = float(self.adc(m, self.motor_range))
        leak = bool(self.faults.leak(t)) if self.faults is not None else False
        return dict(i_fin_1=float(f[0]), i_fin_2=float(f[1]), i_fin_3=float(f[2]), i_fin_4=float(f[3]),
                    i_motor=m, leak=leak)


SENSOR_CLASSES = {c.name: c for c in (Imu, Compass, Gps, Dvl, Depth, Analog)}


class Geometry:
    """Converts vehicle-file positions (from the nose, aft +, y stbd, z down) to body axes
    (origin at the centre of buoyancy, x forward), as the vehicle model does."""

    def __init__(self, vehicle):
        # no vehicle (a sensor tested alone): the CB at the nose, so a position (x aft, y, z)
        # is the body point (-x, y, z)
        self.x_cb, self.y_cb, self.z_cb, self.fins = 0.0, 0.0, 0.0, None
        self.vehicle = None
        if vehicle is not None and hasattr(vehicle, "hull"):
            self.vehicle = vehicle
            self.fins = getattr(vehicle, "fins", None)
            cb = getattr(getattr(vehicle, "buoyancy", None), "cb", None)
            if cb is not None:
                self.x_cb, self.y_cb, self.z_cb = float(cb[0]), float(cb[1]), float(cb[2])
            else:
                from .geometry import hull_properties

                self.x_cb = float(hull_properties(vehicle.hull).x_cb)

    def fin_model(self):
        """(fin table, K_W(B), P) of the dynamics (``coefficients.estimate``: the table
        ``model.fin_efforts`` integrates, the fins' own share of the interference, and
        ``model.VehicleModel``'s parameter vector, whose hull reach and half-length place
        the local surface, ``model.surface_plane``), or None without a complete vehicle
        with fins."""
        from .vehicle import Vehicle

        if not isinstance(self.vehicle, Vehicle) or self.fins is None or self.fins.count == 0:
            return None
        from .coefficients import estimate
        from .model import VehicleModel

        d = estimate(self.vehicle)
        vm = VehicleModel(self.vehicle, d)
        return vm.F, float(d.fin_info["K_WB"]), vm.P

    def cb_from_nose(self) -> tuple[float, float, float]:
        """The centre of buoyancy as a vehicle-file position (from the nose)."""
        return (self.x_cb, self.y_cb, self.z_cb)

    def body_point(self, p):
        # as coefficients.body: x forward from the CB, y and z from the CB's
        return np.array([self.x_cb - p[0], p[1] - self.y_cb, p[2] - self.z_cb])


def _sensor_tables(vehicle, scenario) -> dict:
    raw = {}
    if vehicle is not None:
        raw = (getattr(vehicle, "raw", None) if not isinstance(vehicle, dict) else vehicle) or {}
        raw = raw.get("sensors", {}) if isinstance(raw, dict) else {}
    if not isinstance(raw, dict):
        raise SensorConfigError(f"sensors: is a {type(raw).__name__}, expected a table of [sensors.NAME] tables")
    over = (scenario or {}).get("sensors", {}) if isinstance(scenario, dict) else {}
    if not isinstance(over, dict):
        raise SensorConfigError(f"scenario sensors: is a {type(over).__name__}, expected a table")
    for src, d in (("sensors", raw), ("scenario sensors", over)):
        unknown = sorted(set(d) - set(SENSOR_CLASSES))
        if unknown:
            raise SensorConfigError(f"{src}: unknown sensor(s) {unknown}; known: {sorted(SENSOR_CLASSES)}")
        for k, v in d.items():
            if not isinstance(v, dict):
                raise SensorConfigError(f"{src}.{k}: is a {type(v).__name__}, expected a table")
    return {n: {**raw.get(n, {}), **over.get(n, {})} for n in SENSOR_CLASSES}


class SensorSuite:
    """Every virtual sensor of one vehicle in one scenario."""

    def __init__(self, vehicle=None, scenario: dict | None = None, seed: int | None = 0, ideal: bool = False):
        tables = _sensor_tables(vehicle, scenario)
        geo = Geometry(vehicle)
        self.sensors: list[Sensor] = []
        for name, cls in SENSOR_CLASSES.items():
            t = Table(f"sensors.{name}", tables[name], SensorConfigError)
            s = cls(t, seed, geo)
            t.done()
            if ideal:
                s.make_ideal()
            if s.enabled:
                self.sensors.append(s)
        self.by_name = {s.name: s for s in self.sensors}
        fins, motor = getattr(vehicle, "fins", None), getattr(vehicle, "motor", None)
        limits = ({"fin": fins.max_angle, "prop": motor.max_rpm / 60.0}
                  if fins is not None and motor is not None else None)      # what a jam may hold
        self.faults = FaultInjector.from_config((scenario or {}).get("faults") if isinstance(scenario, dict) else None,
                                                seed, limits)
        if "analog" in self.by_name:
            self.by_name["analog"].faults = self.faults
        self._queue: deque = deque()
        self._seq = {s.name: 0 for s in self.sensors}
        self._prev = None  # (t, p, q, r, u, v, w) of the previous step
        self._ctx = Context()
        self._default_env = None

    def step(self, t: float, state: dict, specific_force=None, envm: Environment | None = None) -> list:
        """The samples due at ``t``: ``[(topic_suffix, fields), ...]`` (fields complete, with t, seq)."""
        if envm is None:
            if self._default_env is None:
                self._default_env = Environment.from_config({}, 0)
            envm = self._default_env
        c = self._ctx
        c._r = None
        c.t, c.s, c.env = t, state, envm
        c.omega = np.array([state["p"], state["q"], state["r"]])
        c.vb = np.array([state["u"], state["v"], state["w"]])
        prev = self._prev
        if prev is not None and t < prev[0] - 1e-9:  # time went back (a new run): restart the schedules
            self.reset()
            prev = None
        dt = t - prev[0] if prev is not None else 0.0
        if prev is not None and dt > 0:
            c.omega_dot = (c.omega - prev[1]) / dt
            vdot = (c.vb - prev[2]) / dt
        else:
            c.omega_dot = np.zeros(3)
            vdot = np.zeros(3)
        c.dt = dt
        if specific_force is None:
            # f = v_dot + w x v - R^T g (what an accelerometer at the origin reads)
            c.sf = vdot + cross(c.omega, c.vb) - c.r_nb.T @ np.array([0.0, 0.0, envm.g])
        else:
            c.sf = np.asarray(specific_force, dtype=float)
        self._prev = (t, c.omega, c.vb)
        gps = self.by_name.get("gps")
        if gps is not None:
            gps.track(t, c, envm)
        for s in self.sensors:
            if s.due(t):
                fields = s.sample(t, c)
                if fields is None:
                    continue
                fields = self.faults.filter_sample(t, s.name, fields)
                if fields is None:
                    continue
                self._queue.append((t + s.latency, s, fields))
        out = []
        if self._queue:
            keep = deque()
            while self._queue:
                item = self._queue.popleft()
                if item[0] <= t + 1e-9:
                    s, fields = item[1], item[2]
                    f = {"t": float(item[0]), "seq": self._seq[s.name], **fields}
                    self._seq[s.name] += 1
                    out.append((s.topic.suffix, f))
                else:
                    keep.append(item)
            self._queue = keep
        return out

    def reset(self):
        """Restart output schedules and the latency queue (noise and bias states continue)."""
        for s in self.sensors:
            s.next_k = 0
            s.t_last = None
        if "gps" in self.by_name:
            self.by_name["gps"].above = False
            self.by_name["gps"].t_out = None
        if "analog" in self.by_name:
            self.by_name["analog"].prev = None
        self._queue.clear()
        self._prev = None

    # -- helpers for the roles -------------------------------------------------
    def apply_fault(self, command: dict, t: float):
        """A fault command from the bus (see faults.py); raises FaultError, applies nothing, if bad."""
        return self.faults.apply(command, t)

    @property
    def topics(self) -> list:
        return [s.topic for s in self.sensors]
