"""The reference controller: heading, depth (via pitch) and speed loops.

A pure control law, independent of any transport: ``update(state, setpoints,
dt) -> Command``.  Today the ``controller_proxy`` role feeds it the truth
state over Zenoh; later it runs as its own process behind the vehicle's
ASCII/UDP wire protocol, fed from the sensor messages.  It needs only the
fields ``z, theta, psi, q, r, u, v, w`` (``u_r`` if present), ``phi, p`` of the STATE
topic (SI units, radians, SNAME frames).

Sign conventions (docs/CONTRACTS.md): positive rudder ``delta_r`` turns the
vehicle to port (yaw rate r < 0); positive elevator ``delta_e`` pitches the
nose down (q < 0).  Depth z is positive down, pitch theta positive nose up.

Loops (all PID-style with clamping anti-windup):

* heading:  e_psi = wrap(psi_d - psi);
  delta_r = -(Kp_psi e_psi + Ki_psi \u222be_psi) + Kd_psi r
* depth:    theta_d = -clamp(Kp_z e_z + Ki_z \u222be_z - Kd_z z', \u00b1theta_max), e_z = z_d - z
  (deeper wanted -> nose down); the pitch loop then
  delta_e = Kp_theta (theta - theta_d) + Kd_theta q
* speed:    n = n_ff(U_d) + Kp_u e_u + Ki_u \u222be_u,  e_u = U_d - u
  with n_ff the propeller speed of a straight run at U_d (from the vehicle
  model, ``VehicleModel.cruise_rps``), or a linear ``rps_per_mps`` fallback.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Callable, Mapping

from protocols.schema import short_repr

MODES = ("idle", "auto", "manual")


def wrap_pi(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def depth_rate(s: Mapping[str, float]) -> float:
    """dz/dt (NED, down positive) from body velocity and attitude (Fossen 2011, Eq. 2.19, third row)."""
    ph, th = s.get("phi", 0.0), s["theta"]
    return (-s["u"] * math.sin(th) + s.get("v", 0.0) * math.sin(ph) * math.cos(th)
            + s.get("w", 0.0) * math.cos(ph) * math.cos(th))


def clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


@dataclass(frozen=True)
class Gains:
    """Gains tuned for Pirajuba (1.78 m Myring hull) at about 1 m/s."""

    kp_psi: float = 1.2      # rad rudder / rad heading error
    ki_psi: float = 0.02     # rad / (rad s)
    kd_psi: float = 1.5      # rad / (rad/s) yaw rate
    kp_z: float = 0.25       # rad pitch / m depth error
    ki_z: float = 0.005      # rad / (m s)
    kd_z: float = 0.0        # rad pitch / (m/s) depth rate
    theta_max: float = math.radians(20.0)   # pitch set-point limit, rad
    kp_theta: float = 1.5    # rad elevator / rad pitch error
    kd_theta: float = 0.8    # rad / (rad/s) pitch rate
    kp_u: float = 10.0       # rev/s per m/s speed error
    ki_u: float = 2.0        # rev/s per (m/s s)
    kp_phi: float = 0.0      # roll loop off by default (differential fins)
    kd_phi: float = 0.0
    fin_max: float = math.radians(25.0)     # fin command limit, rad
    rps_max: float = 25.0    # propeller speed limit, rev/s
    rps_per_mps: float = 10.0  # feed-forward fallback when no cruise_rps is given

    @classmethod
    def from_mapping(cls, m: Mapping[str, float], where: str = "gains") -> "Gains":
        """Gains from a config table; unknown names or non-numbers are errors."""
        known = {f.name for f in fields(cls)}
        kw = {}
        for k, v in m.items():
            if k not in known:
                raise ValueError(f"{where}: unknown gain {k!r}; known: {sorted(known)}")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{where}.{k} = {v!r}: expected a finite number")
            kw[k] = float(v)
        return replace(cls(), **kw)


@dataclass
class Setpoints:
    """What the operator asks for (topics.COMMAND, radians and SI)."""

    mode: str = "idle"          # idle | auto | manual
    heading: float = 0.0        # rad (auto)
    depth: float = 0.0          # m (auto)
    speed: float = 0.0          # m/s (auto)
    delta_r: float = 0.0        # rad (manual)
    delta_e: float = 0.0        # rad (manual)
    prop_rps: float = 0.0       # 1/s (manual)

    @classmethod
    def from_command(cls, c: Mapping[str, float]) -> "Setpoints":
        """From a decoded COMMAND sample; raises ValueError on a bad mode/value
        (the whole command is refused, never half-applied)."""
        mode = c.get("mode")
        if mode not in MODES:
            raise ValueError(f"command: mode {short_repr(mode)} is not one of {MODES}")
        kw = {"mode": mode}
        for name in ("heading", "depth", "speed", "delta_r", "delta_e", "prop_rps"):
            v = float(c.get(name, 0.0))
            if not math.isfinite(v):
                raise ValueError(f"command: {name} = {v!r} is not finite")
            kw[name] = v
        return cls(**kw)

    def as_command(self) -> dict:
        """The fields of a COMMAND sample (without its header), from_command's inverse."""
        return {"mode": self.mode, "heading": self.heading, "depth": self.depth, "speed": self.speed,
                "delta_r": self.delta_r, "delta_e": self.delta_e, "prop_rps": self.prop_rps}


@dataclass(frozen=True)
class Command:
    delta_r: float
    delta_e: float
    delta_a: float
    prop_rps: float

    def as_dict(self) -> dict:
        return {"delta_r": self.delta_r, "delta_e": self.delta_e,
                "delta_a": self.delta_a, "prop_rps": self.prop_rps}


@dataclass
class _Loops:
    i_psi: float = 0.0
    i_z: float = 0.0
    i_u: float = 0.0


class ReferenceController:
    """Heading / depth / speed autopilot plus manual pass-through.

    ``update`` is deterministic: the same inputs in the same order give the
    same outputs bit for bit (no clocks, no randomness).
    """

    def __init__(self, gains: Gains | None = None,
                 cruise_rps: Callable[[float], float] | None = None):
        self.g = gains or Gains()
        self._cruise = cruise_rps
        self._ff_cache: dict[float, float] = {}
        self._i = _Loops()
        self._mode = "idle"
        self.theta_d = 0.0          # last pitch set-point (for telemetry)

    def reset(self) -> None:
        self._i = _Loops()

    def save(self) -> tuple:
        """The controller's inner state, to answer a re-sent step again from it."""
        return (_Loops(**self._i.__dict__), self._mode, self.theta_d)

    def restore(self, saved: tuple) -> None:
        i, self._mode, self.theta_d = saved
        self._i = _Loops(**i.__dict__)

    def feedforward_rps(self, speed: float) -> float:
        if speed <= 0.0:
            return 0.0
        if self._cruise is not None:
            n = self._ff_cache.get(speed)
            if n is None:          # the model's cruise_rps is a small batch simulation: memoize
                n = self._ff_cache[speed] = float(self._cruise(speed))
            return n
        return self.g.rps_per_mps * speed

    def update(self, state: Mapping[str, float], sp: Setpoints, dt: float) -> Command:
        g = self.g
        if sp.mode != self._mode:
            self.reset()             # bumpless enough: integrators start from zero
            self._mode = sp.mode
        if sp.mode == "manual":
            return Command(clamp(sp.delta_r, -g.fin_max, g.fin_max),
                           clamp(sp.delta_e, -g.fin_max, g.fin_max), 0.0,
                           clamp(sp.prop_rps, -g.rps_max, g.rps_max))
        if sp.mode != "auto":
            return Command(0.0, 0.0, 0.0, 0.0)
        dt = max(float(dt), 0.0)
        fm = g.fin_max

        # heading loop -> rudder (positive rudder turns to port, so the sign flips)
        e_psi = wrap_pi(sp.heading - state["psi"])
        dr_raw = -(g.kp_psi * e_psi + g.ki_psi * self._i.i_psi) + g.kd_psi * state["r"]
        dr = clamp(dr_raw, -fm, fm)
        if dr == dr_raw or (dr_raw > fm) == (e_psi > 0.0):   # clamp anti-windup
            self._i.i_psi = clamp(self._i.i_psi + e_psi * dt, -5.0, 5.0)

        # depth loop -> pitch set-point (deeper wanted -> nose down, theta < 0)
        e_z = sp.depth - state["z"]
        th_raw = -(g.kp_z * e_z + g.ki_z * self._i.i_z - g.kd_z * depth_rate(state))
        th_d = clamp(th_raw, -g.theta_max, g.theta_max)
        if th_d == th_raw or (th_raw < -g.theta_max) == (e_z < 0.0):
            self._i.i_z = clamp(self._i.i_z + e_z * dt, -50.0, 50.0)
        self.theta_d = th_d
        # pitch loop -> elevator (positive elevator pitches the nose down)
        de = clamp(g.kp_theta * (state["theta"] - th_d) + g.kd_theta * state["q"], -fm, fm)

        # roll loop (off by default)
        da = clamp(g.kp_phi * state.get("phi", 0.0) + g.kd_phi * state.get("p", 0.0), -fm, fm)

        # speed loop -> propeller
        u = state.get("u_r", state.get("u", 0.0))
        e_u = sp.speed - u
        n_raw = self.feedforward_rps(sp.speed) + g.kp_u * e_u + g.ki_u * self._i.i_u
        n = clamp(n_raw, 0.0 if sp.speed >= 0 else -g.rps_max, g.rps_max)
        if n == n_raw or (n_raw > n) == (e_u < 0.0):
            self._i.i_u = clamp(self._i.i_u + e_u * dt, -20.0, 20.0)
        return Command(dr, de, da, n)
