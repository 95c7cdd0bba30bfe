"""Turning circle and zig-zag maneuvers (paper §5.1), in-process, no bus.

The vehicle runs straight and level at the approach speed with the propeller
held at the speed that gives it; at the execute the rudder is stepped (turning)
or switched at +-``switch`` heading deviation (zig-zag).  The propeller speed
stays fixed, as in the IMO tests.  The elevator holds depth with a PD law (an
AUV cannot do the turn "on the surface" as a ship does; without it the slight
positive buoyancy and the roll-pitch coupling of the turn change the depth).
Metrics follow IMO MSC.137(76) (see ``maneuver_metrics``).

Time runs in control ticks of TICK = 0.01 s: the rudder logic and the depth hold
are evaluated once a tick and held over it, and the series is recorded every
``record_every`` ticks.  Within a tick the model is integrated with ``substeps``
RK4 steps: one (dt = TICK) when the vehicle's lowest stable step rate
(``step_rate.min_step_rate``) and its accurate rate (``StepRate.accurate_hz``) allow it, else as
many as they need, so the series and the metrics do not depend on the step
beyond integration error.  (A vehicle parsed from data, with no file for
``min_step_rate``, gets one step per tick.)
A state that diverges anyway (``VehicleModel.divergence``) raises
``ManeuverError`` saying when and what.
"""
from __future__ import annotations

import math

import numpy as np

from .maneuver_metrics import ManeuverError, turning_metrics, zigzag_metrics
from .model import VehicleModel, make_env

DEPTH = 10.0  # m, well clear of the surface
APPROACH = 10.0  # s of straight run before the execute
TICK = 0.01  # s, the control and recording period, and the integration step when the vehicle allows it


def step_rate_of(model: VehicleModel):
    """The vehicle's lowest stable step rate (``step_rate.StepRate``) when the model was
    loaded from a file, else None (a vehicle parsed from data has no file to analyse)."""
    from pathlib import Path

    from .step_rate import min_step_rate

    src = model.vehicle.source
    if not src or not Path(src).is_file():
        return None
    return min_step_rate(src)


def substeps_for(model: VehicleModel, tick: float = TICK) -> int:
    """RK4 steps per control tick: 1 (dt = tick) when tick is within both the vehicle's
    lowest stable step rate and its accurate one (StepRate.accurate_hz), else the fewest steps
    that are."""
    sr = step_rate_of(model)
    if sr is None:
        return 1
    need = sr.accurate_hz
    if need * tick <= 1.0:
        return 1
    return math.ceil(need * tick - 1e-9)


def _advance(model, x, cmd, tick, substeps, env, t):
    """Integrate one tick; ManeuverError naming the time when the state diverged."""
    h = tick / substeps
    for _ in range(substeps):
        model.step(x, cmd, h, env)
    bad = model.divergence(x)
    if bad:
        raise ManeuverError(f"the model diverged by t = {t + tick:.2f} s, integrating at dt = {h:.3g} s: {bad}")


def _depth_hold(x, depth_ref, kz=0.4, kth=1.5, kq=0.8, dmax=math.radians(15)):
    """Elevator PD: pitch to a depth-error set-point; positive elevator pitches
    the nose down (SNAME), so the sign is that of the pitch error."""
    q0, q1, q2, q3 = x[9:13]
    theta = math.asin(max(-1.0, min(1.0, 2 * (q0 * q2 - q3 * q1))))
    theta_ref = max(-0.3, min(0.3, -kz * (depth_ref - x[8])))
    de = kth * (theta - theta_ref) + kq * x[4]
    return max(-dmax, min(dmax, de))


def _series_append(rows, t, x, model, env, cmd):
    q0, q1, q2, q3 = x[9:13]
    psi = math.atan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2 * q2 + q3 * q3))
    # speed over ground in the horizontal plane
    R_ = model_rot(x)
    vn = R_ @ x[0:3]
    rows.append((t, x[6], x[7], x[8], psi, math.hypot(vn[0], vn[1]), cmd[0], model.demix(x[13:17])[0], x[21]))


def model_rot(x):
    from .model import rotation_matrix

    return rotation_matrix(x[9:13])


def _pack(rows):
    a = np.array(rows)
    keys = ("t", "north", "east", "depth", "psi", "speed", "rudder_cmd", "rudder", "prop_rps")
    return {k: a[:, i] for i, k in enumerate(keys)}


def run_turning(model: VehicleModel, rudder_deg: float, speed: float = 1.0, *, substeps: int | None = None,
                tick: float = TICK, turns: float = 2.0, max_time: float = 600.0, env=None, depth=DEPTH,
                record_every=5):
    """One turning-circle run; returns (metrics dict, series dict).  ``substeps`` RK4 steps
    per tick (None: ``substeps_for(model)``)."""
    substeps = substeps_for(model, tick) if substeps is None else int(substeps)
    env = make_env(model.d.rho) if env is None else env
    n = model.cruise_rps(speed, env)
    x = model.move_with_water(model.initial_state(depth=depth, speed=speed, prop_rps=n), env)
    dr = math.radians(rudder_deg)
    rows = []
    t = 0.0
    k = 0
    psi_unwrap = 0.0
    last = 0.0
    cmd = model.command(prop_rps=n)
    k_exec = round(APPROACH / tick)
    while t < max_time:
        cmd[0] = dr if k >= k_exec else 0.0
        cmd[1] = _depth_hold(x, depth)
        if k % record_every == 0:
            _series_append(rows, t, x, model, env, cmd)
            psi = rows[-1][4]
            d = (psi - last + math.pi) % (2 * math.pi) - math.pi
            psi_unwrap += d
            last = psi
            if abs(psi_unwrap) >= turns * 2 * math.pi + math.pi / 2:
                break
        _advance(model, x, cmd, tick, substeps, env, t)
        k += 1
        t = k * tick
    s = _pack(rows)
    m = turning_metrics(s["t"], s["north"], s["east"], s["psi"], s["speed"], t_execute=APPROACH)
    out = {"rudder_deg": float(rudder_deg), "radius_m": m["radius_m"], "diameter_m": m["diameter_m"],
           "tactical_diameter_m": m["tactical_diameter_m"], "advance_m": m["advance_m"],
           "transfer_m": m["transfer_m"], "speed_mps": m["speed_mps"], "approach_speed_mps": speed,
           "direction": "port" if m["direction"] < 0 else "starboard",
           # from the rudder step on: the approach's own settling is the same at every rudder angle
           "max_depth_change_m": float(np.max(np.abs(s["depth"][s["t"] >= APPROACH] - depth)))}
    return out, s


def run_zigzag(model: VehicleModel, angle_deg: float = 10.0, switch_deg: float | None = None,
               speed: float = 1.0, *, substeps: int | None = None, tick: float = TICK, reversals: int = 5,
               max_time: float = 300.0, env=None, depth=DEPTH, record_every=5):
    """One zig-zag run (IMO Z-test): rudder to +angle at the execute, reversed each
    time the heading deviation reaches the switch angle; returns (metrics, series).
    ``substeps`` RK4 steps per tick (None: ``substeps_for(model)``)."""
    substeps = substeps_for(model, tick) if substeps is None else int(substeps)
    switch_deg = angle_deg if switch_deg is None else switch_deg
    env = make_env(model.d.rho) if env is None else env
    n = model.cruise_rps(speed, env)
    x = model.move_with_water(model.initial_state(depth=depth, speed=speed, prop_rps=n), env)
    a, sw = math.radians(angle_deg), math.radians(switch_deg)
    rows = []
    t, k = 0.0, 0
    cmd = model.command(prop_rps=n)
    rud = 0.0
    done = 0
    psi0 = 0.0
    t_end = None
    k_exec = round(APPROACH / tick)
    while t < max_time:
        if k >= k_exec:
            if rud == 0.0:
                rud = a
            q0, q1, q2, q3 = x[9:13]
            psi = math.atan2(2 * (q0 * q3 + q1 * q2), 1 - 2 * (q2 * q2 + q3 * q3))
            dev = (psi - psi0 + math.pi) % (2 * math.pi) - math.pi
            # positive rudder turns to port (SNAME): heading decreases
            if rud > 0 and dev <= -sw:
                rud = -a
                done += 1
            elif rud < 0 and dev >= sw:
                rud = a
                done += 1
            if done >= reversals and t_end is None:
                t_end = t + 0.5 * (t - APPROACH) / done
        cmd[0] = rud
        cmd[1] = _depth_hold(x, depth)
        if k % record_every == 0:
            _series_append(rows, t, x, model, env, cmd)
        if t_end is not None and t >= t_end:
            break
        _advance(model, x, cmd, tick, substeps, env, t)
        k += 1
        t = k * tick
    s = _pack(rows)
    m = zigzag_metrics(s["t"], s["psi"], s["rudder_cmd"], a, sw, t_execute=APPROACH)
    out = {"angle_deg": float(angle_deg), "switch_deg": float(switch_deg),
           "overshoot_deg": m.get("overshoot_deg"), "period_s": m.get("period_s"),
           # the approach speed, and the lowest speed over ground once the rudder moved (the
           # turning circle's speed_mps is a measured one: here it was the approach's, unsaid)
           "approach_speed_mps": speed,
           "min_speed_mps": float(np.min(s["speed"][s["t"] >= APPROACH])) if np.any(s["t"] >= APPROACH) else None}
    for k2 in ("initial_turning_time_s",):
        if k2 in m:
            out[k2] = m[k2]
    return out, s
