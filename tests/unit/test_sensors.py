"""Virtual sensors (paper §4.3): noise, bias, quantization, rates, latency, mounting, validity."""
from __future__ import annotations

import math

import allantools
import numpy as np
import pytest

from protocols import schema, topics
from services.simulator.environment import Environment
from services.simulator.sensors import (ALLAN_FLICKER, DEG, WGS84_A, WGS84_E2, SensorConfigError, SensorSuite,
                                        quantize, rot_from_euler)
from services.simulator.vehicle import load_vehicle

G = 9.788


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle(None)


def state(z=5.0, psi=0.0, theta=0.0, phi=0.0, u=1.0, v=0.0, w=0.0, p=0.0, q=0.0, r=0.0, x=0.0, y=0.0,
          fins=(0.0, 0.0, 0.0, 0.0), prop_rps=0.0, prop_torque=0.0, speed=None):
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    qw = cf * ct * cp + sf * st * sp
    qx = sf * ct * cp - cf * st * sp
    qy = cf * st * cp + sf * ct * sp
    qz = cf * ct * sp - sf * st * cp
    spd = math.sqrt(u * u + v * v + w * w) if speed is None else speed
    d = dict(k=0, x=x, y=y, z=z, phi=phi, theta=theta, psi=psi, qw=qw, qx=qx, qy=qy, qz=qz, u=u, v=v, w=w,
             p=p, q=q, r=r, u_r=u, v_r=v, w_r=w, speed=spd, alpha=0.0, beta=0.0, delta_r=0.0, delta_e=0.0,
             prop_rps=prop_rps, thrust=0.0, prop_torque=prop_torque, failsafe=False)
    for i, f in enumerate(fins):
        d[f"delta_{i + 1}"] = f
    return d


def gravity_sf(s, g=G):
    """Specific force of a vehicle in uniform motion: -R^T g."""
    th, ph = s["theta"], s["phi"]
    return (g * math.sin(th), -g * math.sin(ph) * math.cos(th), -g * math.cos(ph) * math.cos(th))


def only(name, table=None, **others):
    sc = {n: {"enabled": n == name} for n in ("imu", "compass", "gps", "dvl", "depth", "analog")}
    sc[name].update(table or {})
    for k, v in others.items():
        sc[k] = {"enabled": True, **v}
    return {"sensors": sc}


def run(suite, envm, states, dt, t0=0.0):
    """Step the suite; states: one dict or a function t -> dict. Returns {topic: [fields]}."""
    out: dict[str, list] = {}
    n = len(states) if isinstance(states, list) else None
    k = 0
    while True:
        t = t0 + k * dt
        if isinstance(states, list):
            if k >= n:
                break
            s = states[k]
        else:
            s = states(t)
            if s is None:
                break
        for suffix, f in suite.step(t, s, gravity_sf(s, envm.g), envm):
            out.setdefault(suffix.rsplit("/", 1)[1], []).append(f)
        k += 1
    return out


# --- every sample matches its declaration ----------------------------------
def test_all_sensors_produce_valid_samples_at_their_rates(vehicle):
    envm = Environment.from_config({"seabed_depth_m": 30.0}, 0)
    suite = SensorSuite(vehicle, {}, 1)
    s = state(z=0.05, u=1.0)  # at the surface: GPS antenna out of the water too
    out = run(suite, envm, lambda t: s if t < 20.0 - 1e-9 else None, 0.001)
    rates = {"imu": 100, "compass": 10, "gps": 1, "dvl": 5, "depth": 10, "analog": 10}
    for name, rate in rates.items():
        topic = topics.REGISTRY[f"simulator/sensors/{name}"]
        assert abs(len(out[name]) - 20 * rate) <= 1, name
        for f in out[name]:
            schema.decode(topic, schema.encode(topic, f))  # declared fields, types, no NaN
        assert [f["seq"] for f in out[name]] == list(range(len(out[name])))


def test_configured_rates_and_latency(vehicle):
    envm = Environment.from_config({"seabed_depth_m": 30.0}, 0)
    cfg = {"sensors": {"imu": {"rate_hz": 50.0, "latency_s": 0.003}, "compass": {"rate_hz": 8.0},
                       "depth": {"rate_hz": 4.0, "latency_s": 0.25}, "gps": {"enabled": False},
                       "dvl": {"rate_hz": 2.0}, "analog": {"rate_hz": 20.0}}}
    suite = SensorSuite(vehicle, cfg, 1)
    out = run(suite, envm, [state()] * 10000, 0.001)
    assert "gps" not in out
    for name, rate, lat in (("imu", 50, 0.003), ("compass", 8, 0.04), ("depth", 4, 0.25), ("dvl", 2, 0.05),
                            ("analog", 20, 0.002)):
        ts = np.array([f["t"] for f in out[name]])
        assert np.diff(ts) == pytest.approx(1.0 / rate, abs=1.1e-3), name
        # sample k measured at k / rate appears latency later (to the next step)
        assert ts[0] == pytest.approx(lat, abs=1.01e-3), name
        assert abs(len(ts) - math.ceil((10.0 - lat) * rate)) <= 1, name


def test_same_seed_same_output_different_seed_differs(vehicle):
    envm = Environment.from_config({"seabed_depth_m": 30.0}, 0)

    def series(seed):
        suite = SensorSuite(vehicle, {}, seed)
        return run(suite, envm, [state(z=0.05)] * 3000, 0.002)

    a, b, c = series(11), series(11), series(12)
    for name in ("imu", "compass", "gps", "dvl", "depth", "analog"):
        assert a[name] == b[name], name  # bit for bit
    for name in ("imu", "compass", "dvl", "depth", "analog"):
        assert a[name] != c[name], name


def test_disabling_one_sensor_leaves_the_others_noise_unchanged(vehicle):
    envm = Environment.from_config({"seabed_depth_m": 30.0}, 0)
    a = run(SensorSuite(vehicle, {}, 5), envm, [state()] * 500, 0.002)
    b = run(SensorSuite(vehicle, {"sensors": {"compass": {"enabled": False}}}, 5), envm, [state()] * 500, 0.002)
    assert a["imu"] == b["imu"] and a["dvl"] == b["dvl"]


# --- IMU --------------------------------------------------------------------
def test_imu_allan_deviation_recovers_arw_and_bias_instability(vehicle):
    arw, bi = 0.5, 36.0  # deg/sqrt(h), deg/h
    vrw, abi = 0.05, 0.5  # m/s/sqrt(h), mg
    rate, dur = 20.0, 4000.0
    cfg = only("imu", {"rate_hz": rate, "latency_s": 0.0, "gyro_arw_deg_rt_h": arw,
                       "gyro_bias_instability_deg_h": bi, "gyro_bias_corr_time_s": 10.0,
                       "accel_vrw_m_s_rt_h": vrw, "accel_bias_instability_mg": abi,
                       "accel_bias_corr_time_s": 10.0})
    envm = Environment.from_config({}, 0)
    suite = SensorSuite(vehicle, cfg, 21)
    s = state(u=0.0)
    n = int(dur * rate)
    out = run(suite, envm, [s] * n, 1.0 / rate)["imu"]
    gyro = np.array([[f["gx"], f["gy"], f["gz"]] for f in out]) / DEG * 3600.0  # deg/h
    acc = np.array([[f["ax"], f["ay"], f["az"]] for f in out])
    taus = np.logspace(-1, 2.5, 36)

    def analyse(data):
        est_n, est_b = [], []
        for i in range(3):
            t2, ad, _, _ = allantools.oadev(data[:, i], rate=rate, data_type="freq", taus=taus)
            white = (t2 >= 0.1) & (t2 <= 0.5)
            nn = np.median(ad[white] * np.sqrt(t2[white]))  # sigma = N / sqrt(tau)
            flat = (t2 >= 5.0) & (t2 <= 80.0)
            b = np.max(np.sqrt(np.maximum(ad[flat] ** 2 - nn**2 / t2[flat], 0.0))) / ALLAN_FLICKER
            est_n.append(nn)
            est_b.append(b)
        return np.mean(est_n), np.mean(est_b)

    n_g, b_g = analyse(gyro)
    assert n_g / 60.0 == pytest.approx(arw, rel=0.2)  # (deg/h) sqrt(s) -> deg/sqrt(h)
    assert b_g == pytest.approx(bi, rel=0.2)
    n_a, b_a = analyse(acc)
    assert n_a * 60.0 == pytest.approx(vrw, rel=0.2)  # m/s^2 sqrt(s) -> m/s/sqrt(h)
    assert b_a / (1e-3 * 9.80665) == pytest.approx(abi, rel=0.2)


def test_imu_reads_gravity_lever_arm_and_mounting(vehicle):
    geo_cb = 0.8327  # any: positions are relative; compare two IMUs on one vehicle
    r = 0.5  # rad/s yaw rate
    envm = Environment.from_config({}, 0)
    s = state(u=0.0, r=r)
    base = only("imu", {"position_m": [geo_cb, 0.0, 0.0]})
    fwd = only("imu", {"position_m": [geo_cb - 0.4, 0.0, 0.0]})  # 0.4 m ahead
    a = SensorSuite(vehicle, base, 0, ideal=True)
    b = SensorSuite(vehicle, fwd, 0, ideal=True)
    fa = run(a, envm, [s] * 30, 0.01)["imu"][-1]
    fb = run(b, envm, [s] * 30, 0.01)["imu"][-1]
    # centripetal: a point ahead of the origin in a steady yaw reads -r^2 x along x
    assert fb["ax"] - fa["ax"] == pytest.approx(-r * r * 0.4, rel=1e-9)
    assert fa["az"] == pytest.approx(-envm.g, rel=1e-12)
    assert fa["gz"] == pytest.approx(r)
    # rotated 90 deg about z: sensor x = body y
    rot = only("imu", {"orientation_deg": [0.0, 0.0, 90.0]})
    c = SensorSuite(vehicle, rot, 0, ideal=True)
    fc = run(c, envm, [state(u=0.0, p=0.2)] * 5, 0.01)["imu"][-1]
    assert fc["gy"] == pytest.approx(-0.2, abs=1e-12) and fc["gx"] == pytest.approx(0.0, abs=1e-12)


def test_imu_quantization_saturation_and_scale_factor(vehicle):
    envm = Environment.from_config({}, 0)
    cfg = only("imu", {"gyro_resolution_deg_s": 0.05, "accel_resolution_m_s2": 0.01, "gyro_range_deg_s": 30.0,
                       "gyro_arw_deg_rt_h": 3.0})
    out = run(SensorSuite(vehicle, cfg, 3), envm, [state(r=0.1)] * 200, 0.01)["imu"]
    step = 0.05 * DEG
    for f in out:
        for k in ("gx", "gy", "gz"):
            assert f[k] / step == pytest.approx(round(f[k] / step), abs=1e-6)
        assert f["az"] / 0.01 == pytest.approx(round(f["az"] / 0.01), abs=1e-6)
    assert len({f["gx"] for f in out}) > 1  # the noise moves across quantization steps
    sat = run(SensorSuite(vehicle, cfg, 3), envm, [state(r=1.0)] * 20, 0.01)["imu"][-1]
    assert sat["gz"] == pytest.approx(30.0 * DEG, abs=step) and sat["valid"] is False
    sf = only("imu", {"gyro_scale_factor_ppm": 10000.0, "gyro_arw_deg_rt_h": 0.0,
                      "gyro_bias_instability_deg_h": 0.0})
    f = run(SensorSuite(vehicle, sf, 3), envm, [state(r=0.1)] * 5, 0.01)["imu"][-1]
    assert f["gz"] == pytest.approx(0.1 * 1.01, rel=1e-9)


# --- compass ----------------------------------------------------------------
def test_compass_declination_tilt_and_hard_iron(vehicle):
    envm = Environment.from_config({}, 0)
    cfg = only("compass", {"declination_deg": -21.0, "heading_resolution": 0.0, "tilt_resolution": 0.0})
    for psi in (0.3, 2.0, 5.5):
        ideal = SensorSuite(vehicle, cfg, 0, ideal=True)
        f = run(ideal, envm, [state(u=0.0, psi=psi, theta=0.2, phi=-0.1)] * 15, 0.01)["compass"][-1]
        assert f["heading"] == pytest.approx((psi + 21.0 * DEG) % (2 * math.pi), abs=1e-9)
        assert f["pitch"] == pytest.approx(0.2, abs=1e-9) and f["roll"] == pytest.approx(-0.1, abs=1e-9)
    # a hard-iron offset gives a one-cycle heading error (zero mean over the circle)
    hi = only("compass", {"hard_iron_ut": [3.0, 0.0, 0.0], "heading_noise": 0.0, "heading_bias_sigma": 0.0,
                          "tilt_noise": 0.0, "heading_resolution": 0.0, "declination_deg": 0.0})
    errs = []
    for psi in np.linspace(0, 2 * math.pi, 24, endpoint=False):
        f = run(SensorSuite(vehicle, hi, 0), envm, [state(u=0.0, psi=psi)] * 15, 0.01)["compass"][-1]
        errs.append(math.remainder(f["heading"] - psi, 2 * math.pi))
    errs = np.array(errs)
    h = 23.0 * math.cos(-38.0 * DEG)
    assert np.max(np.abs(errs)) == pytest.approx(math.asin(3.0 / h), rel=0.05)
    assert abs(errs.mean()) < 0.1 * np.max(np.abs(errs))
    # beyond the tilt limit the output is flagged
    f = run(SensorSuite(vehicle, cfg, 0), envm, [state(u=0.0, theta=1.0)] * 15, 0.01)["compass"][-1]
    assert f["valid"] is False


# --- GPS --------------------------------------------------------------------
def _dive_surface(t, t_surf):
    return state(z=3.0 if t < t_surf else 0.0, u=1.0, x=t)


def test_gps_silent_underwater_and_fixes_after_delay(vehicle):
    envm = Environment.from_config({}, 0)
    cfg = only("gps", {"fix_delay_s": 5.0, "latency_s": 0.1})
    out = run(SensorSuite(vehicle, cfg, 0), envm, lambda t: _dive_surface(t, 10.0) if t < 30 else None, 0.01)["gps"]
    under = [f for f in out if f["t"] < 10.0]
    assert len(under) >= 9 and not any(f["fix"] for f in under)
    assert all(f["lat"] == 0.0 and f["sats"] == 0 for f in under)  # no position leaks out
    fixes = [f for f in out if f["fix"]]
    assert fixes and fixes[0]["t"] == pytest.approx(15.1, abs=0.02)  # surfaced at 10 + 5 s delay + latency
    assert all(f["fix"] for f in out if f["t"] > 15.05)
    # report_no_fix = false: truly silent underwater
    quiet = only("gps", {"fix_delay_s": 5.0, "report_no_fix": False})
    out = run(SensorSuite(vehicle, quiet, 0), envm, lambda t: _dive_surface(t, 10.0) if t < 30 else None, 0.01)["gps"]
    assert out and min(f["t"] for f in out) >= 15.0 and all(f["fix"] for f in out)


def test_gps_dive_resets_the_fix_delay(vehicle):
    envm = Environment.from_config({}, 0)
    cfg = only("gps", {"fix_delay_s": 3.0, "latency_s": 0.0})

    def traj(t):
        if t >= 20:
            return None
        return state(z=0.0 if (t < 8 or t >= 10) else 2.0)

    out = run(SensorSuite(vehicle, cfg, 0), envm, traj, 0.01)["gps"]
    fix_t = [f["t"] for f in out if f["fix"]]
    assert 3.0 in [round(t, 6) for t in fix_t]  # first surfacing: from t = 0 + 3 s
    assert not any(8.0 <= t < 13.0 for t in fix_t)  # dive at 8, back at 10: no fix until 13
    assert 13.0 in [round(t, 6) for t in fix_t]


def test_gps_lat_lon_from_origin_and_noise_in_metres(vehicle):
    envm = Environment.from_config({"latitude_deg": -24.0, "longitude_deg": -46.0}, 0)
    ideal = SensorSuite(vehicle, only("gps", {"fix_delay_s": 0.0, "latlon_resolution_deg": 0.0}), 0, ideal=True)
    f = run(ideal, envm, [state(z=0.0, x=1000.0, y=-500.0, u=0.0)] * 150, 0.01)["gps"][-1]
    lat0 = -24.0 * DEG
    m = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * math.sin(lat0) ** 2) ** 1.5
    north_ant = 1000.0 + ideal.by_name["gps"].r_b[0]  # the antenna's lever arm, heading north
    assert (f["lat"] - lat0) * m == pytest.approx(north_ant, rel=1e-9)
    assert f["north"] == pytest.approx(north_ant, rel=1e-9)
    assert m * DEG == pytest.approx(110_800, rel=2e-3)  # ~110.8 km per degree of latitude at 24 deg
    assert f["lon"] < -46.0 * DEG and f["east"] == pytest.approx(-500.0, rel=1e-9)
    noisy = SensorSuite(vehicle, only("gps", {"fix_delay_s": 0.0, "horizontal_noise": 2.0,
                                              "horizontal_bias_sigma": 0.0, "rate_hz": 10.0}), 4)
    out = run(noisy, envm, [state(z=0.0, u=0.0)] * 20000, 0.01)["gps"]
    north = np.array([f["north"] for f in out if f["fix"]])
    assert north.std() == pytest.approx(2.0, rel=0.1)


def test_gps_loses_fix_when_a_wave_covers_the_antenna(vehicle):
    envm = Environment.from_config({"waves": {"spectrum": "pm", "hs_m": 2.0, "tp_s": 7.0}}, 2)
    out = run(SensorSuite(vehicle, only("gps", {"fix_delay_s": 1.0, "rate_hz": 5.0}), 0), envm,
              [state(z=0.0, u=0.0)] * 12000, 0.01)["gps"]
    fixes = np.array([f["fix"] for f in out])
    assert fixes.any() and not fixes.all()


# --- DVL --------------------------------------------------------------------
def test_dvl_bottom_lock_only_within_range(vehicle):
    cfg = only("dvl", {"max_altitude_m": 80.0, "min_altitude_m": 0.5, "beam_dropout": 0.0})
    for seabed, lock in ((30.0, True), (200.0, False)):
        envm = Environment.from_config({"seabed_depth_m": seabed}, 0)
        out = run(SensorSuite(vehicle, cfg, 0, ideal=True), envm, [state(z=5.0, u=1.2, v=0.1)] * 100, 0.01)["dvl"]
        assert all(f["lock"] is lock for f in out)
        if lock:
            assert out[-1]["vx"] == pytest.approx(1.2, abs=1e-9) and out[-1]["vy"] == pytest.approx(0.1, abs=1e-9)
            dvl_depth = 5.0 + 0.08  # the default mounting: 8 cm below the axis
            assert out[-1]["altitude"] == pytest.approx(seabed - dvl_depth, abs=1e-9)
        else:
            assert all(f["vx"] == 0.0 and f["altitude"] == 0.0 for f in out)
    envm = Environment.from_config({"seabed_depth_m": 5.3}, 0)  # too close
    out = run(SensorSuite(vehicle, cfg, 0), envm, [state(z=5.0)] * 50, 0.01)["dvl"]
    assert not any(f["lock"] for f in out)
    envm = Environment.from_config({}, 0)  # no seabed at all
    out = run(SensorSuite(vehicle, cfg, 0), envm, [state(z=5.0)] * 50, 0.01)["dvl"]
    assert not any(f["lock"] for f in out)


def test_dvl_beam_dropouts_and_pitch(vehicle):
    envm = Environment.from_config({"seabed_depth_m": 30.0}, 0)
    p = 0.3
    out = run(SensorSuite(vehicle, only("dvl", {"beam_dropout": p, "rate_hz": 50.0}), 8), envm,
              [state(z=5.0)] * 20000, 0.01)["dvl"]
    frac = np.mean([f["lock"] for f in out])
    expect = (1 - p) ** 4 + 4 * (1 - p) ** 3 * p  # >= 3 of 4 beams
    assert frac == pytest.approx(expect, abs=0.03)
    # pitched 20 deg nose down while moving level: the sensor sees the velocity in its own axes
    th = -20 * DEG
    u, w = math.cos(th), math.sin(th)  # level ground velocity 1 m/s north, in body axes: R^T (1, 0, 0)
    f = run(SensorSuite(vehicle, only("dvl"), 0, ideal=True), envm,
            [state(z=5.0, theta=th, u=u, w=w)] * 50, 0.01)["dvl"][-1]
    assert f["lock"] and f["vx"] == pytest.approx(u, abs=1e-9) and f["vz"] == pytest.approx(w, abs=1e-9)


# --- depth ------------------------------------------------------------------
def test_depth_through_the_water_model_and_adc(vehicle):
    envm = Environment.from_config({"water": {"temperature_c": 15.0, "salinity_psu": 35.0}}, 0)
    cfg = only("depth", {"adc_bits": 10, "p_min_pa": 0.0, "p_max_pa": 1.1e6, "position_m": [0.8327, 0.0, 0.0]})
    lsb = 1.1e6 / 1024
    seen = []
    for z in (2.0, 2.1, 10.0, 50.0):
        suite = SensorSuite(vehicle, cfg, 0, ideal=True)
        f = run(suite, envm, [state(z=z)] * 20, 0.01)["depth"][-1]
        assert (f["pressure"] / lsb) == pytest.approx(round(f["pressure"] / lsb), abs=1e-9)  # ADC codes
        p_true = envm.water(z)["pressure"]
        assert abs(f["pressure"] - p_true) <= lsb / 2 + 1e-6
        assert f["depth"] == pytest.approx(envm.water_column.depth_from_pressure(f["pressure"]), abs=1e-9)
        assert abs(f["depth"] - z) < lsb / (1025 * 9.79)
        seen.append(f["pressure"])
    assert seen[0] == seen[1] or abs(seen[1] - seen[0]) == pytest.approx(lsb)  # 10 cm < 1 LSB (~1.1 m)
    f = run(SensorSuite(vehicle, cfg, 0, ideal=True), envm, [state(z=150.0)] * 20, 0.01)["depth"][-1]
    assert f["valid"] is False  # beyond the transducer's range: saturated


def test_depth_noise_and_bias_configured(vehicle):
    envm = Environment.from_config({}, 0)
    cfg = only("depth", {"adc_bits": 24, "pressure_noise": 500.0, "pressure_bias_sigma": 0.0,
                         "pressure_bias": 2000.0, "rate_hz": 100.0})
    out = run(SensorSuite(vehicle, cfg, 1), envm, [state(z=10.0)] * 5000, 0.01)["depth"]
    p = np.array([f["pressure"] for f in out])
    z_sensor = 10.0  # default mounting on the axis
    p_true = envm.water(z_sensor)["pressure"]
    assert p.mean() - p_true == pytest.approx(2000.0, abs=50.0)
    assert p.std() == pytest.approx(500.0, rel=0.08)


# --- analog node ------------------------------------------------------------
def test_analog_currents_follow_loads(vehicle):
    envm = Environment.from_config({}, 0)
    suite = SensorSuite(vehicle, only("analog", {"adc_bits": 16}), 0, ideal=True)
    idle = run(suite, envm, [state(u=0.0, speed=0.0)] * 20, 0.01)["analog"][-1]
    loaded = run(SensorSuite(vehicle, only("analog", {"adc_bits": 16}), 0, ideal=True), envm,
                 [state(u=2.0, fins=(0.0, 0.3, 0.0, -0.3), prop_rps=15.0, prop_torque=0.5)] * 20, 0.01)["analog"][-1]
    assert idle["i_motor"] == 0.0 and idle["leak"] is False
    assert loaded["i_fin_2"] > idle["i_fin_2"] and loaded["i_fin_2"] == pytest.approx(loaded["i_fin_4"], rel=1e-3)
    assert loaded["i_fin_1"] == pytest.approx(idle["i_fin_1"], abs=1e-4)
    # I = I0 + Q / (n eta Kt) with the defaults 0.3 A, 5, 0.85, 0.03 N m/A
    assert loaded["i_motor"] == pytest.approx(0.3 + 0.5 / (5 * 0.85 * 0.03), abs=1e-3)
    lsb = 3.0 / 2**8
    s8 = SensorSuite(vehicle, only("analog", {"adc_bits": 8}), 0)
    for f in run(s8, envm, [state()] * 100, 0.01)["analog"]:
        assert f["i_fin_1"] / lsb == pytest.approx(round(f["i_fin_1"] / lsb), abs=1e-9)


# --- configuration errors ---------------------------------------------------
@pytest.mark.parametrize("table, match", [
    ({"imu": {"rate_hz": -5}}, r"sensors\.imu\.rate_hz = -5\.0: expected a number > 0"),
    ({"imu": {"rat_hz": 5}}, r"sensors\.imu: unknown field\(s\) \['rat_hz'\]"),
    ({"gps": {"fix_delay_s": "soon"}}, r"sensors\.gps\.fix_delay_s = 'soon': expected a finite number"),
    ({"dvl": {"position_m": [1, 2]}}, r"sensors\.dvl\.position_m = \[1, 2\]: expected a list of 3"),
    ({"sonar": {}}, r"unknown sensor\(s\) \['sonar'\]"),
    ({"depth": {"adc_bits": 12.5}}, r"sensors\.depth\.adc_bits = 12\.5: expected an integer"),
    ({"dvl": {"min_altitude_m": 10, "max_altitude_m": 5}}, r"sensors\.dvl\.max_altitude_m"),
    ({"compass": {"enabled": "yes"}}, r"sensors\.compass\.enabled = 'yes': expected true or false"),
])
def test_bad_sensor_tables_name_the_field(vehicle, table, match):
    with pytest.raises(SensorConfigError, match=match):
        SensorSuite(vehicle, {"sensors": table}, 0)


def test_vehicle_tables_and_scenario_overrides():
    class V:  # a vehicle object with only raw tables: positions fall back to a 1.78 m hull's middle
        raw = {"sensors": {"imu": {"rate_hz": 40.0}, "gps": {"enabled": False}}}

    suite = SensorSuite(V(), {"sensors": {"imu": {"latency_s": 0.0}}}, 0)
    assert suite.by_name["imu"].rate == 40.0 and suite.by_name["imu"].latency == 0.0
    assert "gps" not in suite.by_name
    assert SensorSuite(None, None, 0).by_name.keys() == {"imu", "compass", "gps", "dvl", "depth", "analog"}


def test_pirajuba_sensor_snippet_loads_and_matches_code_defaults(vehicle):
    import tomllib
    from pathlib import Path

    import services.simulator as sim

    path = Path(sim.__file__).with_name("vehicles") / "pirajuba.toml"
    data = tomllib.loads(path.read_text())
    envm = Environment.from_config({"seabed_depth_m": 30.0}, 0)
    # positions are the vehicle's alone (no code default stands in: a sensor the file does not
    # place sits at the centre of buoyancy); every other key states the code's default
    tables = {k: {kk: vv for kk, vv in v.items() if kk != "position_m"} if isinstance(v, dict) else v
              for k, v in data["sensors"].items()}
    a = run(SensorSuite({"sensors": tables}, {}, 9), envm, [state(z=0.05)] * 3000, 0.002)
    b = run(SensorSuite(None, {}, 9), envm, [state(z=0.05)] * 3000, 0.002)
    assert a == b


def test_quantize_helper():
    assert quantize(0.26, 0.1) == pytest.approx(0.3)
    assert quantize(0.26, 0.0) == 0.26
    r = rot_from_euler(0.0, 0.0, math.pi / 2)
    assert r @ np.array([1.0, 0, 0]) == pytest.approx([0.0, 1.0, 0.0])


def test_time_going_back_restarts_the_schedules(vehicle):
    envm = Environment.from_config({"seabed_depth_m": 30.0}, 0)
    suite = SensorSuite(vehicle, only("depth", {"latency_s": 0.0}), 0)
    first = run(suite, envm, [state()] * 100, 0.01)["depth"]
    again = run(suite, envm, [state()] * 100, 0.01)["depth"]  # t restarts at 0
    assert [f["t"] for f in again] == [f["t"] for f in first]


# --- any state gives declared, finite samples --------------------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_ENV_WAVES = Environment.from_config({"seabed_depth_m": 25.0,
                                      "waves": {"spectrum": "jonswap", "hs_m": 1.0, "tp_s": 6.0}}, 0)
_VEH = load_vehicle(None)
_f = st.floats(-3.0, 3.0, allow_nan=False)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(z=st.floats(-1.0, 60.0), phi=st.floats(-3.1, 3.1), theta=st.floats(-1.55, 1.55), psi=st.floats(-6.3, 6.3),
       u=_f, v=_f, w=_f, p=_f, q=_f, r=_f, fins=st.tuples(*[st.floats(-0.6, 0.6)] * 4),
       rps=st.floats(-25.0, 25.0), torque=st.floats(-5.0, 5.0), seed=st.integers(0, 2**32 - 1))
def test_any_state_gives_declared_finite_samples(z, phi, theta, psi, u, v, w, p, q, r, fins, rps, torque, seed):
    suite = SensorSuite(_VEH, {}, seed)
    s = state(z=z, phi=phi, theta=theta, psi=psi, u=u, v=v, w=w, p=p, q=q, r=r, fins=fins, prop_rps=rps,
              prop_torque=torque)
    n = 0
    for k in range(3):
        t = k * 0.35  # 0, 0.35, 0.7 s: every sensor is due at least once
        for suffix, f in suite.step(t, s, None, _ENV_WAVES):
            topic = topics.REGISTRY[suffix]
            schema.decode(topic, schema.encode(topic, f))  # declared fields and kinds, no NaN
            assert all(math.isfinite(x) for x in f.values() if isinstance(x, float)), (suffix, f)
            n += 1
    assert n >= 6


def test_a_sensor_the_vehicle_file_does_not_place_sits_at_the_centre_of_buoyancy():
    """Positions fell back to Pirajuba's (IMU 0.75 m aft of the nose, ...) for any vehicle;
    and a CB off the centre line was dropped from y (the model's coefficients keep it)."""
    from types import SimpleNamespace

    from services.simulator.sensors import Geometry
    from services.simulator.vehicle import load_vehicle

    v = load_vehicle(None)
    g = Geometry(SimpleNamespace(hull=v.hull, fins=v.fins, buoyancy=SimpleNamespace(cb=(0.9, 0.01, 0.02))))
    assert g.body_point(g.cb_from_nose()) == pytest.approx([0.0, 0.0, 0.0])
    assert g.body_point((0.8, 0.01, 0.12)) == pytest.approx([0.1, 0.0, 0.1])       # 0.1 m forward, 0.1 m down
    suite = SensorSuite(v, {}, 0)
    imu = next(s for s in suite.sensors if s.name == "imu")
    assert imu.r_b == pytest.approx(Geometry(v).body_point((0.75, 0.0, 0.0)))    # Pirajuba's file places it
