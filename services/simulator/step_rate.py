"""The lowest step rate at which the simulator's fixed-step RK4 integrates a vehicle.

The role integrates the model (model.py) with classical fixed-step Runge-Kutta 4
at h = 1/rate.  Applied to the linear test equation y' = lambda y, one step
multiplies y by the method's stability function R(h lambda) (Hairer & Wanner,
*Solving Ordinary Differential Equations II*, 2nd ed., Springer 1996, §IV.2;
Butcher, *Numerical Methods for Ordinary Differential Equations*, 3rd ed.,
Wiley 2016, the stability of Runge-Kutta methods):

    R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24              (classical RK4)

A mode that decays in the model (Re lambda < 0) decays in the simulation only
while |R(h lambda)| <= 1, i.e. while h lambda lies in RK4's region of absolute
stability (on the negative real axis down to z = -2.785, on the imaginary axis
to |z| = 2.828).  Outside it the mode grows step by step: a wrong result, then
a diverged one.

Method, from the vehicle's data only:

1. linearise the model's own ``deriv`` (central differences, step
   1e-6 max(1, |x_i|) per state element) at rest at 20 m depth, and at the
   steady state of full power ahead and of full power astern (the model run
   from rest at a step well inside the bound found at rest);
2. keep the damped eigenvalues (Re lambda < -NEUTRAL).  Modes with
   Re lambda >= 0 (position, heading, the slow sway/yaw drift under way) are
   neutral or unstable in the physics itself: no integrator has to damp them;
3. for each damped lambda, bisect along its ray the largest h with
   |R(h lambda)| <= 1; h_max is the smallest of these, its lambda the limiting
   mode, named by the state element that dominates its eigenvector;
4. minimum rate = SAFETY / h_max.  The margin is for the nonlinearity the
   linearisation cannot see: the fin servos' rate limit (see SAFETY).

``min_step_rate(vehicle_file)`` gives the result (cached per file and
modification time), ``check_step_rate(rate, vehicle_file)`` the one-line refusal
the simulator role logs before it builds anything.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Margin over the linear bound 1/h_max.  The servo's rate limit clips the fin rate
# inside the RK4 stages, and just above the linear bound that clipped iteration has a
# spurious fixed point: measured for Pirajuba (4 Hz servo, 0.7 damping, 120 deg/s;
# linear bound 9.32 Hz), a 10 deg rudder step at 1.5 m/s settles the fin at 3.33 deg at
# 6 Hz, 2.11 deg at 9.5 Hz, 2.06 deg at 9.7 Hz (= 20 deg/s x dt: the fin crawls at
# max_rate / 6 per step) and at 10 deg from 9.8 Hz (1.05x the bound); a full-stop
# 30 deg step needs 11.5 Hz (1.23x).  The same file with an 8 Hz servo (bound 18.6 Hz):
# 10 deg from 22.0 Hz (1.18x), 30 deg from 24.05 Hz (1.29x).  1.3 covers all of them.
SAFETY = 1.3
# Stable is not accurate: at SAFETY the rate-limited servo's clipped RK4 stages can move a fin
# far slower than its max_rate.  Measured on Pirajuba variants, time for a 10 deg rudder step
# to reach 99 %: 4 Hz servo 0.248 s at 1.3 / h_max, 0.161 s at 2, 0.143 s from 3 (= 6);
# 400 Hz servo: never (the fin stays at 0.02 deg) at 1.3, 0.247 s at 1.8, 0.083 s at 2,
# 0.0827 s from 3 (= 6); 40 and 4000 Hz alike.  From ACCURACY / h_max the step no longer shows:
# the maneuvers integrate there at least, and a run below it is warned (``step_rate_note``).
ACCURACY = 3.0
# A mode decaying slower than this (e-folding time above 1e4 s, hours) is neutral over a
# run; the central differences' rounding leaves ~1e-8 1/s on the truly neutral ones.
NEUTRAL = 1e-4  # 1/s
DEPTH = 20.0    # m, the operating points' depth: hull and fins far from the surface
# the run to steady full power: 60 s (Envelope's run), at a step of STEADY_STEP_FRACTION
# of the bound found at rest, at most MAX_STEADY_STEP
STEADY_TIME = 60.0            # s
STEADY_STEP_FRACTION = 0.25
MAX_STEADY_STEP = 0.01        # s
FD_STEP = 1e-6                # relative step of the central differences
Z_MAX = 4.0                   # |z| beyond RK4's region in every direction (|R(z)| > 1 there)

# state-name prefixes (model.X_NAMES) -> the words a message uses for a mode
MODE_WORDS = (
    ("delta_", "the fin servos"),
    ("prop_rps", "the propeller motor"),
    ("u", "surge"), ("v", "sway"), ("w", "heave"),
    ("p", "roll"), ("q", "pitch"), ("r", "yaw"),
    ("x", "north position"), ("y", "east position"), ("z", "depth"),
)


@dataclass(frozen=True)
class StepRate:
    """The lowest step rate for one vehicle file and why."""
    vehicle: str          # the vehicle file
    rate_hz: float        # Hz, SAFETY / h_max
    h_max: float          # s, the largest RK4 step with every damped mode stable (linear)
    lam: complex          # 1/s, the limiting eigenvalue (Im >= 0 of a conjugate pair)
    state: str            # the state element (model.X_NAMES) dominating its eigenvector
    mode: str             # the same in words, e.g. "the fin servos"
    operating_point: str  # where it limits: "at rest", "at full power ahead" or "at full power astern"

    @property
    def name(self) -> str:
        return Path(self.vehicle).stem

    @property
    def accurate_hz(self) -> float:
        """Hz, the rate from which the step no longer shows in the response (ACCURACY / h_max),
        and at least the stable one."""
        return max(self.rate_hz, ACCURACY / self.h_max) if math.isfinite(self.h_max) else self.rate_hz

    @property
    def rate_to_use(self) -> int:
        """The whole number of Hz to configure: rate_hz rounded up."""
        return math.ceil(self.rate_hz - 1e-9)


_CACHE: dict[str, tuple[int, StepRate]] = {}


def min_step_rate(vehicle_file: str | Path | None = None) -> StepRate:
    """The lowest step rate of a vehicle TOML (None or "pirajuba": the shipped
    Pirajuba); cached per file path and modification time.  VehicleError on a
    file that cannot be read or is not a valid vehicle."""
    from services.simulator.vehicle import per_vehicle_file

    return per_vehicle_file(_CACHE, vehicle_file, _compute)


def check_step_rate(rate_hz: float, vehicle_file: str | Path | None = None) -> str | None:
    """None when ``rate_hz`` integrates the vehicle; else one sentence saying why not
    and what rate to use."""
    s = min_step_rate(vehicle_file)
    if rate_hz >= s.rate_hz:
        return None
    return (f"step rate {rate_hz:g} Hz is below {s.name}'s lowest stable rate of {s.rate_hz:.1f} Hz: "
            f"fixed-step RK4 at dt = {1.0 / rate_hz:.3g} s does not resolve {s.mode} "
            f"(eigenvalue {format_eigenvalue(s.lam)} 1/s {s.operating_point}); "
            f"use --rate {s.rate_to_use} or more (clock.rate in the deploy file)")


def step_rate_note(rate_hz: float, vehicle_file: str | Path | None = None) -> str | None:
    """A warning when ``rate_hz`` is stable (``check_step_rate``) but below the vehicle's
    accurate rate (StepRate.accurate_hz): the run is bounded, its fast modes are not resolved;
    None otherwise."""
    s = min_step_rate(vehicle_file)
    if rate_hz < s.rate_hz or rate_hz >= s.accurate_hz:
        return None
    return (f"step rate {rate_hz:g} Hz is stable for {s.name} but resolves {s.mode} only from "
            f"{s.accurate_hz:.1f} Hz ({ACCURACY:g} x its RK4 bound of {1.0 / s.h_max:.1f} Hz): below it a "
            f"rate-limited fin moves slower than its max_rate; --rate {math.ceil(s.accurate_hz - 1e-9)} "
            f"or more for a run that does not depend on the step")


# --- the method --------------------------------------------------------------------
def rk4_stability(z):
    """|R(z)| of classical RK4, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24."""
    z = np.asarray(z, dtype=complex)
    return np.abs(1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0))))


def rk4_step_limits(lams) -> np.ndarray:
    """For each eigenvalue (Re < 0), the largest h with |R(h lambda)| <= 1 along its
    ray: the first exit from the stability region, bracketed on a grid of |z| and
    bisected (vectorised over the eigenvalues)."""
    lams = np.asarray(lams, dtype=complex)
    if lams.size == 0:
        return np.zeros(0)
    mag = np.abs(lams)
    u = lams / mag                                  # the rays' directions
    s = np.linspace(0.0, Z_MAX, 401)[1:]            # |z| grid (R(z) = 1 + z + ...: inside near 0)
    out = rk4_stability(u[:, None] * s[None, :]) > 1.0 + 1e-12
    first = np.argmax(out, axis=1)                  # every left-half-plane ray leaves by |z| = 2.83
    hi = s[first]
    lo = np.where(first > 0, s[np.maximum(first - 1, 0)], 0.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        bad = rk4_stability(u * mid) > 1.0 + 1e-12
        lo, hi = np.where(bad, lo, mid), np.where(bad, mid, hi)
    return lo / mag


def jacobian(model, x, cmd, env) -> np.ndarray:
    """d(deriv)/dx by central differences, step FD_STEP max(1, |x_i|)."""
    n = x.size
    J = np.empty((n, n))
    for i in range(n):
        h = FD_STEP * max(1.0, abs(float(x[i])))
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        J[:, i] = (model.deriv(xp, cmd, env) - model.deriv(xm, cmd, env)) / (2.0 * h)
    return J


def mode_words(state: str) -> str:
    for prefix, words in MODE_WORDS:
        if state == prefix or (prefix.endswith("_") and state.startswith(prefix)):
            return words
    return f"the mode of state {state!r}"


def format_eigenvalue(lam: complex) -> str:
    """Three significant digits of the larger part, e.g. -17.6±18.0j."""
    big = max(abs(lam.real), abs(lam.imag))
    nd = max(0, 2 - math.floor(math.log10(big))) if big > 0 else 1
    if abs(lam.imag) < 0.5 * 10.0 ** -nd:
        return f"{lam.real:.{nd}f}"
    return f"{lam.real:.{nd}f}±{abs(lam.imag):.{nd}f}j"


def _damped(J):
    lam, vec = np.linalg.eig(J)
    keep = lam.real < -NEUTRAL
    return lam[keep], vec[:, keep]


def _compute(path: Path) -> StepRate:
    from services.simulator.model import X_NAMES, VehicleModel, make_env
    from services.simulator.vehicle import load_vehicle

    v = load_vehicle(path)
    m = VehicleModel(v)
    env = make_env(rho=m.d.rho)
    rps = v.motor.max_rpm / 60.0
    points: list[tuple[str, np.ndarray, np.ndarray]] = []
    x0 = m.initial_state(depth=DEPTH)
    c0 = m.command()
    points.append(("at rest", x0, c0))
    lam0, _ = _damped(jacobian(m, x0, c0, env))
    h_rest = float(np.min(rk4_step_limits(lam0))) if lam0.size else math.inf
    dt = min(MAX_STEADY_STEP, STEADY_STEP_FRACTION * h_rest)
    n = int(math.ceil(STEADY_TIME / dt))
    for what, nc in (("at full power ahead", rps), ("at full power astern", -rps)):
        c = m.command(prop_rps=nc)
        _, x = m.simulate(m.initial_state(depth=DEPTH), np.tile(c, (n, 1)), dt, env, every=n)
        if np.all(np.isfinite(x)):
            points.append((what, x, c))
    best = None
    for what, x, c in points:
        lam, vec = _damped(jacobian(m, x, c, env))
        if lam.size == 0:
            continue
        h = rk4_step_limits(lam)
        k = int(np.argmin(h))
        if best is None or h[k] < best[0]:
            best = (float(h[k]), complex(lam[k]), vec[:, k], what)
    if best is None:       # nothing damped anywhere: no bound from stability
        return StepRate(str(path), 0.0, math.inf, 0j, "", "no damped mode", "")
    h_max, lam, vec, what = best
    state = X_NAMES[int(np.argmax(np.abs(vec)))]
    if lam.imag < 0:
        lam = lam.conjugate()
    return StepRate(vehicle=str(path), rate_hz=SAFETY / h_max, h_max=h_max, lam=lam, state=state,
                    mode=mode_words(state), operating_point=what)
