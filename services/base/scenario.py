"""Scenario files: what the operator does in a run, and how it is judged.

A scenario is a TOML file::

    name = "default"
    duration = 60.0            # s of simulation time
    vehicle = "pirajuba"       # optional: a vehicle TOML path (relative: to this file); omitted -> Pirajuba

    [initial]                  # initial state of the vehicle (bounds: Envelope.initial, from the vehicle)
    depth = 0.0                # m, [0, 99], above the seabed; in waves below the surface there at t = 0;
                               # left out: afloat at rest at its waterline (Pirajuba: 0.11 m)
    heading_deg = 0.0          # deg, [-360, 360], wrapped to [-180, 180)
    speed = 0.0                # m/s, surge through the water, [-1.1, 3.3]   (a key left out is 0:
                               # at rest, heading north, at the origin)
    north = 0.0                # m, [-10000, 10000]
    east = 0.0                 # m, [-10000, 10000]

    [environment]              # passed as is to the simulator (Environment.from_config);
                               # seabed_depth_m is also checked here against the depths
    [sensors.NAME] / [faults]  # passed as is to the simulator's SensorSuite (sensor overrides, faults)

    [[commands]]               # timed operator commands, in time order
    t = 0.0                    # s
    mode = "auto"              # idle | auto | manual
    heading_deg = 0.0          # set-points persist until a later command changes them
    depth = 5.0                # m      (bounds: Envelope.setpoints; the operator's typed
    speed = 1.0                # m/s     commands in the base role obey the same, via setpoint())
    # manual: delta_r_deg, delta_e_deg, prop_rps
    # the first command in a mode gives every set-point of that mode (MODE_KEYS) that no
    # earlier command set: one left out is refused, never taken as 0

    [[criteria]]               # pass criteria
    quantity = "depth"         # see QUANTITIES
    of = 5.0                   # |value - of| <= within ...
    within = 0.5
    # or: below = X / above = X  (signed: roll_deg below 30 passes at -89 deg)
    # abs = true: the magnitude of a signed quantity (SIGNED), |roll_deg| below 30
    # when: omitted or at = "final" -> the last state; after = T -> every state with t >= T

Every error names the file, the field (``commands[1].mode``), the value and
what was expected.  Degrees are what a person types; everything is radians
inside.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from services.controller_proxy.reference import MODES, Setpoints, wrap_pi

DEFAULT_SCENARIO = Path(__file__).with_name("scenarios") / "default.toml"

# quantity -> (unit shown to a person, function(state, setpoints) -> value in that unit)
QUANTITIES = {
    "depth": ("m", lambda s, sp: s["z"]),
    "heading_deg": ("deg", lambda s, sp: math.degrees(s["psi"]) % 360.0),
    "speed": ("m/s", lambda s, sp: s["speed"]),
    "u": ("m/s", lambda s, sp: s["u"]),
    "pitch_deg": ("deg", lambda s, sp: math.degrees(s["theta"])),
    "roll_deg": ("deg", lambda s, sp: math.degrees(s["phi"])),
    "north": ("m", lambda s, sp: s["x"]),
    "east": ("m", lambda s, sp: s["y"]),
    "depth_error": ("m", lambda s, sp: abs(sp.depth - s["z"])),
    "heading_error_deg": ("deg", lambda s, sp: abs(math.degrees(wrap_pi(sp.heading - s["psi"])))),
    "speed_error": ("m/s", lambda s, sp: abs(sp.speed - s["speed"])),
    "prop_rps": ("1/s", lambda s, sp: s["prop_rps"]),
}
# the quantities that take either sign: below/above test them signed (roll_deg below 30 passes at
# -89 deg, a capsize); ``abs = true`` on a criterion tests their magnitude instead.  The others
# are never negative (heading 0..360 deg, speed through the water, the errors)
SIGNED = ("depth", "u", "pitch_deg", "roll_deg", "north", "east", "prop_rps")

# --- bounds: what the vehicle and its model can represent sensibly ------------------
# From the vehicle's file (a vehicle is data): Envelope.of(vehicle TOML).  Outside it a
# state is one the vehicle cannot reach, and the fixed-step RK4 of the simulator does
# not resolve it: an initial speed of 1000 m/s overflows within a step.  For Pirajuba:
# full power (25 1/s, held at the motor's 150 W: 22.2 1/s) ends at 3.26 m/s, full reverse at ~1.05 m/s astern, the depth
# transducer's full scale (11 bar absolute) is ~99.5 m of sea water, the fins stop at 30 deg.
OFFSET_MAX = 10e3       # m: the GPS's flat-earth lat/lon (the origin's radii of curvature) is
                        # off by a few metres, its own noise, this far from the origin
HEADING_MAX_DEG = 360.0     # deg: a heading typed as one turn either way at most (wrapped inside);
                            # 1e300 or 720 is a slip, not a heading


@dataclass(frozen=True)
class Bound:
    lo: float
    hi: float
    unit: str
    why: str

    def check(self, x: float, where: str) -> None:
        if not self.lo <= x <= self.hi:
            raise ScenarioError(f"{where} = {x:g}: must be within [{self.lo:g}, {self.hi:g}] {self.unit} "
                                f"({self.why})")


HEADING = Bound(-HEADING_MAX_DEG, HEADING_MAX_DEG, "deg",
                "a heading: at most one turn either way")


@dataclass(frozen=True)
class Envelope:
    """What one vehicle can do, from its TOML: speeds at full power ahead and astern
    (its model run to steady state), the depth sensor's full scale, the fins' stop
    and the motor's top speed.  ``initial`` and ``setpoints`` are the bounds of a
    scenario's ``[initial]`` keys and of every set-point, timed or typed (a key
    bound to None: any finite number); a heading within +-HEADING_MAX_DEG, wrapped to
    [-180, 180) deg."""
    vehicle: str
    speed_ahead: float      # m/s
    speed_astern: float     # m/s (a magnitude)
    depth_max: float        # m (inf: no depth sensor)
    fin_max_deg: float      # deg
    prop_rps_max: float     # 1/s
    trim: str = ""          # a word on a vehicle far from neutral buoyancy (its speeds are then a sink's)
    top_speed: float = math.inf   # m/s, the steady speed at full power ahead as run, not rounded (speed_ahead is
                                  # it rounded up to 0.1 m/s): an approach speed above it is never reached

    @classmethod
    def of(cls, vehicle_file: str | Path | None = None) -> "Envelope":
        """The envelope of a vehicle TOML (None: the shipped Pirajuba); cached per file."""
        from services.simulator.vehicle import VehicleError, per_vehicle_file

        try:
            return per_vehicle_file(_ENVELOPES, vehicle_file, cls._compute)
        except VehicleError as e:
            raise ScenarioError(str(e)) from None

    @classmethod
    def _compute(cls, path: Path) -> "Envelope":
        import numpy as np

        from services.simulator.environment import Environment
        from services.simulator.model import VehicleModel, make_env
        from services.simulator.sensors import SensorSuite
        from services.simulator.vehicle import load_vehicle

        v = load_vehicle(path)
        rps = v.motor.max_rpm / 60.0
        m, e = VehicleModel(v), make_env()
        steady = []
        for n in (rps, -rps):        # full power ahead / astern from rest, 60 s at 10 Hz
            x = m.initial_state(depth=20.0)     # (the steady speed agrees with 100 Hz's to 1e-9)
            c = m.command(prop_rps=n)
            for _ in range(600):
                m.step(x, c, 0.1, e)
            steady.append(abs(float(x[0])) if np.isfinite(x[0]) else 0.0)
        speeds = [math.ceil(sp * 10.0) / 10.0 for sp in steady]   # the scenario bounds: rounded up to 0.1 m/s
        depth_max = math.inf
        depth = SensorSuite(v, {}, 0).by_name.get("depth")   # the vehicle's depth sensor, defaults filled in
        if depth is not None and depth.enabled and math.isfinite(depth.p_max):
            water = Environment.from_config({}, 0).water
            lo, hi = 0.0, 12000.0
            if water(hi)["pressure"] > depth.p_max:
                for _ in range(60):   # the depth of the full-scale pressure
                    mid = 0.5 * (lo + hi)
                    lo, hi = (mid, hi) if water(mid)["pressure"] < depth.p_max else (lo, mid)
                depth_max = math.floor(lo)
        from services.simulator.cli import trim_note
        return cls(str(path), speeds[0], speeds[1], depth_max, round(math.degrees(v.fins.max_angle), 9), rps,
                   trim_note(m) or "", steady[0])

    @property
    def initial(self) -> dict[str, Bound | None]:
        why = f"{Path(self.vehicle).stem}'s envelope: {self.speed_ahead:g} m/s at full power ahead"
        trim = f"; it is {self.trim.split(':')[0]}" if self.trim else ""
        return {
            "depth": self._depth,
            "heading_deg": HEADING,
            "speed": Bound(-self.speed_astern, self.speed_ahead, "m/s", why + f", {self.speed_astern:g} astern{trim}"),
            "north": Bound(-OFFSET_MAX, OFFSET_MAX, "m", "the local frame's flat-earth reach"),
            "east": Bound(-OFFSET_MAX, OFFSET_MAX, "m", "the local frame's flat-earth reach"),
        }

    @property
    def setpoints(self) -> dict[str, Bound | None]:
        why = f"{Path(self.vehicle).stem}'s envelope: {self.speed_ahead:g} m/s at full power ahead"
        fins = Bound(-self.fin_max_deg, self.fin_max_deg, "deg", "the fins' mechanical stop")
        return {
            "heading_deg": HEADING,
            "depth": self._depth,
            # the auto loops steer with the fins, which act the other way round astern
            "speed": Bound(0.0, self.speed_ahead, "m/s", why + "; auto steers ahead only"
                           + (f"; it is {self.trim.split(':')[0]}" if self.trim else "")),
            "delta_r_deg": fins,
            "delta_e_deg": fins,
            "prop_rps": Bound(-self.prop_rps_max, self.prop_rps_max, "1/s", "the motor's maximum speed"),
        }

    def command_fault(self, c: Mapping[str, Any]) -> str | None:
        """Why a COMMAND sample (SI units, radians) lies outside this envelope, every
        bad field named with its value and range; None when it lies inside.  The
        controller_proxy's check of what reaches it over the bus, whoever sent it
        (the base checks its own commands the same way, in scenario units)."""
        bounds = self.setpoints
        bad = []
        for key, (name, deg) in SETPOINT_FIELDS.items():
            b = bounds[key]
            if b is None or name not in c:
                continue
            try:
                x = float(c[name])
            except (TypeError, ValueError):
                bad.append(f"{name} = {c[name]!r}: not a number")
                continue
            v = math.degrees(x) if deg else x
            tol = 1e-9 * max(1.0, abs(b.lo), abs(b.hi))   # a bound sent in degrees comes back in radians
            if not (b.lo - tol <= v <= b.hi + tol):
                unit = " deg" if deg else f" {b.unit}"
                bad.append(f"{name} = {v:g}{unit}: must be within [{b.lo:g}, {b.hi:g}] {b.unit} ({b.why})")
        return "; ".join(bad) or None

    @property
    def _depth(self) -> Bound:
        return Bound(0.0, self.depth_max, "m", "depth positive down, to the depth sensor's full scale")


_ENVELOPES: dict[str, tuple[int, Envelope]] = {}
INITIAL_KEYS = ("depth", "heading_deg", "speed", "north", "east")
SETPOINT_KEYS = ("heading_deg", "depth", "speed", "delta_r_deg", "delta_e_deg", "prop_rps")
# set-point key -> (Setpoints field, given in degrees)
SETPOINT_FIELDS = {"heading_deg": ("heading", True), "depth": ("depth", False), "speed": ("speed", False),
                   "delta_r_deg": ("delta_r", True), "delta_e_deg": ("delta_e", True),
                   "prop_rps": ("prop_rps", False)}


# the set-points each mode of the reference controller follows (the rest it ignores)
MODE_KEYS = {"idle": (), "auto": ("heading_deg", "depth", "speed"), "manual": ("delta_r_deg", "delta_e_deg", "prop_rps")}


class ScenarioError(ValueError):
    """A scenario file is wrong; the message names the file, field and value."""


@dataclass(frozen=True)
class TimedCommand:
    t: float
    setpoints: Setpoints

    def sample(self) -> dict:
        """COMMAND topic fields (without t, seq)."""
        sp = self.setpoints
        return {"mode": sp.mode, "heading": sp.heading, "depth": sp.depth, "speed": sp.speed,
                "delta_r": sp.delta_r, "delta_e": sp.delta_e, "prop_rps": sp.prop_rps}


@dataclass(frozen=True)
class Criterion:
    quantity: str
    after: float | None = None      # None: final state only
    of: float | None = None
    within: float | None = None
    below: float | None = None
    above: float | None = None
    abs: bool = False               # the quantity's magnitude (a signed one's, SIGNED)

    def value(self, state: Mapping[str, float], sp: Setpoints) -> float:
        """The quantity this criterion judges, in its unit (its magnitude with ``abs``)."""
        v = QUANTITIES[self.quantity][1](state, sp)
        return abs(v) if self.abs else v

    def describe(self) -> str:
        unit = QUANTITIES[self.quantity][0]
        when = "final" if self.after is None else f"after t={self.after:g} s,"
        what = f"|{self.quantity}|" if self.abs else self.quantity
        if self.within is not None:
            test = f"within {self.within:g} {unit} of {self.of:g}"
        elif self.below is not None:
            test = f"< {self.below:g} {unit}"
        else:
            test = f"> {self.above:g} {unit}"
        return f"{when} {what} {test}"

    def holds(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        if self.within is not None:
            d = abs(v - self.of)
            if self.quantity == "heading_deg":
                d = abs((v - self.of + 180.0) % 360.0 - 180.0)
            return d <= self.within
        if self.below is not None:
            return v < self.below
        return v > self.above


@dataclass
class Scenario:
    name: str
    duration: float
    path: str | None = None
    vehicle: str | None = None       # a vehicle TOML of the scenario's own (None: the deploy file's)
    initial: dict = field(default_factory=dict)      # depth (None: afloat), heading (rad), speed, north, east
    environment: dict = field(default_factory=dict)
    commands: list[TimedCommand] = field(default_factory=list)
    criteria: list[Criterion] = field(default_factory=list)
    raw: dict = field(default_factory=dict, repr=False)   # the whole document ([sensors], [faults] ...)

    def latest_time(self) -> float:
        """The latest simulation time (s) the scenario names: its last command, criterion
        window start (``after``) or fault start; a run must last at least this long."""
        ts = [c.t for c in self.commands] + [c.after for c in self.criteria if c.after is not None]
        faults = self.raw.get("faults")
        for f in faults if isinstance(faults, list) else []:
            t = f.get("t_s") if isinstance(f, dict) else None
            if isinstance(t, (int, float)) and not isinstance(t, bool):
                ts.append(float(t))
        return max(ts, default=0.0)

    def with_duration(self, duration: float, where: str, vehicle_file: str | None = None) -> "Scenario":
        """This scenario checked for a run of `duration` s instead of its own (``--duration``),
        as its file with that duration would be (`where` names it in errors).  A duration too
        short for a time the scenario names (latest_time) is refused with the duration it
        needs, whichever of its commands, criteria or faults is the first found past the end."""
        need = self.latest_time()
        try:
            return parse_scenario({**self.raw, "duration": duration}, where, vehicle_file)
        except ScenarioError as e:
            if duration < need:
                raise ScenarioError(f"{e}; this scenario needs --duration {need:g} or more "
                                    f"(or no --duration: its own is {self.duration:g} s)") from None
            raise

    def setpoints_at(self, t: float) -> Setpoints:
        """The operator's set-points in force at simulation time t."""
        sp = Setpoints()
        for c in self.commands:
            if c.t <= t + 1e-9:
                sp = c.setpoints
            else:
                break
        return sp


def _num(v: Any, where: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{where} = {v!r}: expected a finite number")
    if positive and not v > 0:
        raise ScenarioError(f"{where} = {v!r}: expected a number > 0")
    if nonneg and v < 0:
        raise ScenarioError(f"{where} = {v!r}: expected a number >= 0")
    return float(v)


def _table(d: Mapping, key: str, where: str) -> dict:
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise ScenarioError(f"{where}{key} = {v!r}: expected a table")
    return v


def _bounded(bounds: Mapping[str, Bound | None], key: str, v: Any, where: str,
             seabed: float | None = None) -> float:
    """A finite number within its bound, and a depth above the seabed (if there is one)."""
    x = _num(v, where)
    b = bounds[key]
    if b is not None:
        b.check(x, where)
    if key == "depth" and seabed is not None and x >= seabed:
        raise ScenarioError(f"{where} = {x:g}: at or below the seabed (environment.seabed_depth_m = "
                            f"{seabed:g}); expected a depth < {seabed:g} m")
    return x


def _and(words) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    words = list(words)
    return words[0] if len(words) == 1 else f"{', '.join(words[:-1])} and {words[-1]}"


def check_mode(v: Any, where: str) -> str:
    if v not in MODES:
        raise ScenarioError(f"{where} = {v!r}: expected one of {', '.join(MODES)}")
    return v


def setpoint(key: str, v: Any, where: str, seabed: float | None = None,
             envelope: Envelope | None = None) -> tuple[str, float]:
    """One set-point of an operator command, timed (a scenario's ``[[commands]]``) or
    typed (the base role's line commands), in scenario units, within the vehicle's
    envelope (None: Pirajuba's): checked, -> (Setpoints field, value in SI units and
    radians; heading wrapped to [-pi, pi)).  ScenarioError names ``where``, the value
    and the allowed range."""
    x = _bounded((envelope or Envelope.of()).setpoints, key, v, where, seabed)
    name, deg = SETPOINT_FIELDS[key]
    if deg:
        x = math.radians(x)
    if name == "heading":
        x = wrap_pi(x)
    return name, x


def parse_scenario(data: Mapping[str, Any], source: str = "<scenario>",
                   vehicle_file: str | None = None) -> Scenario:
    """Validate a parsed TOML document; raise ScenarioError naming what is wrong.
    Bounds: the envelope of the vehicle the scenario names, else of `vehicle_file`
    (the deploy file's), else Pirajuba's."""
    w = f"{source}: "
    known = {"name", "description", "duration", "vehicle", "initial", "environment", "commands", "criteria",
             "sensors", "faults"}
    for k in data:
        if k not in known:
            raise ScenarioError(f"{w}unknown key {k!r}; expected one of {sorted(known)}")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ScenarioError(f"{w}name = {name!r}: expected a string")
    if "duration" not in data:
        raise ScenarioError(f"{w}duration is missing: expected the run length in s (a number > 0)")
    duration = _num(data["duration"], f"{w}duration", positive=True)
    vehicle = data.get("vehicle")
    if vehicle is not None and not isinstance(vehicle, str):
        raise ScenarioError(f"{w}vehicle = {vehicle!r}: expected a vehicle name or TOML path")
    if vehicle in ("", "pirajuba"):
        vehicle = None           # the shipped vehicle: Scenario.vehicle is a TOML of the scenario's own
    try:
        envelope = Envelope.of(vehicle or vehicle_file)
    except ScenarioError as e:
        if vehicle:
            raise ScenarioError(f"{w}vehicle: {e}") from None
        # (the deploy file's vehicle, not the scenario's: it names none)
        raise ScenarioError(f"the deploy file's vehicle_file: {e}") from None
    initial_bounds, setpoint_bounds = envelope.initial, envelope.setpoints

    env = _table(data, "environment", w)
    # the simulator's Environment checks the rest of the table; the seabed is checked
    # here too (same rule: a number > 0), as the depths of the scenario must be above it
    seabed = env.get("seabed_depth_m")
    if seabed is not None:
        seabed = _num(seabed, f"{w}environment.seabed_depth_m", positive=True)
    ini = _table(data, "initial", w)
    # depth None: not given, the vehicle floats at rest at its waterline (the simulator finds it)
    initial = {"depth": None, "heading": 0.0, "speed": 0.0, "north": 0.0, "east": 0.0}
    for k, v in ini.items():
        if k not in initial_bounds:
            raise ScenarioError(f"{w}initial.{k}: unknown key; expected one of {sorted(initial_bounds)}")
        x = _bounded(initial_bounds, k, v, f"{w}initial.{k}", seabed)
        if k == "heading_deg":
            initial["heading"] = wrap_pi(math.radians(x))
        else:
            initial[k] = x

    cmds_raw = data.get("commands", [])
    if not isinstance(cmds_raw, list):
        raise ScenarioError(f"{w}commands = {cmds_raw!r}: expected an array of tables ([[commands]])")
    cmds: list[TimedCommand] = []
    cur = dict(Setpoints().__dict__)         # idle, all set-points 0
    given: set[str] = set()      # the set-point keys some command has set (each in a mode that uses it)
    last_t = -math.inf
    for i, c in enumerate(cmds_raw):
        cw = f"{w}commands[{i}]"
        if not isinstance(c, dict):
            raise ScenarioError(f"{cw} = {c!r}: expected a table")
        if "t" not in c:
            raise ScenarioError(f"{cw}.t is missing: expected the command time in s")
        t = _num(c["t"], f"{cw}.t", nonneg=True)
        if t < last_t:
            raise ScenarioError(f"{cw}.t = {t:g}: commands must be in time order (previous t = {last_t:g})")
        if t > duration:
            raise ScenarioError(f"{cw}.t = {t:g}: after the end of the run (duration = {duration:g} s)")
        last_t = t
        for k, v in c.items():
            if k == "t":
                continue
            if k == "mode":
                cur["mode"] = check_mode(v, f"{cw}.mode")
            elif k in setpoint_bounds:
                f, x = setpoint(k, v, f"{cw}.{k}", seabed, envelope)
                cur[f] = x
            else:
                raise ScenarioError(f"{cw}.{k}: unknown key; expected t, mode or one of {sorted(setpoint_bounds)}")
        unused = [k for k in c if k in MODE_KEYS["auto"] + MODE_KEYS["manual"] and k not in MODE_KEYS[cur["mode"]]]
        if unused:
            uses = ", ".join(MODE_KEYS[cur["mode"]]) or "no set-point"
            raise ScenarioError(f"{cw}: {', '.join(f'{k} = {c[k]!r}' for k in unused)}: no effect in mode "
                                f"{cur['mode']!r}" + ("" if "mode" in c else " (the mode in force: give mode = ...)")
                                + f", which uses {uses}")
        given.update(k for k in c if k in setpoint_bounds)
        # the first command in a mode gives each set-point of it that no earlier command set:
        # a set-point left out would be Setpoints' 0 (a dive asking for speed 0 never dives)
        missing = [k for k in MODE_KEYS[cur["mode"]] if k not in given]
        if missing:
            one = len(missing) == 1
            raise ScenarioError(f"{cw}: mode {cur['mode']!r} uses {_and(MODE_KEYS[cur['mode']])}; "
                                f"{_and(missing)} {'is' if one else 'are'} not given "
                                f"(no earlier command set {'it' if one else 'them'})")
        cmds.append(TimedCommand(t, Setpoints(**cur)))
    for i, f in enumerate(data.get("faults", []) if isinstance(data.get("faults"), list) else []):
        ts = f.get("t_s") if isinstance(f, dict) else None
        if isinstance(ts, (int, float)) and not isinstance(ts, bool) and ts > duration:
            raise ScenarioError(f"{w}faults[{i}].t_s = {ts:g}: after the end of the run (duration = {duration:g} s)")

    crit_raw = data.get("criteria", [])
    if not isinstance(crit_raw, list):
        raise ScenarioError(f"{w}criteria = {crit_raw!r}: expected an array of tables ([[criteria]])")
    crits = []
    for i, c in enumerate(crit_raw):
        cw = f"{w}criteria[{i}]"
        if not isinstance(c, dict):
            raise ScenarioError(f"{cw} = {c!r}: expected a table")
        allowed = {"quantity", "at", "after", "of", "within", "below", "above", "abs", "name"}
        for k in c:
            if k not in allowed:
                raise ScenarioError(f"{cw}.{k}: unknown key; expected one of {sorted(allowed)}")
        q = c.get("quantity")
        if q not in QUANTITIES:
            raise ScenarioError(f"{cw}.quantity = {q!r}: expected one of {sorted(QUANTITIES)}")
        at = c.get("at", "final")
        if at != "final":
            raise ScenarioError(f"{cw}.at = {at!r}: expected \"final\" (or use after = T)")
        after = None
        if "after" in c:
            after = _num(c["after"], f"{cw}.after", nonneg=True)
            if after > duration:
                raise ScenarioError(f"{cw}.after = {after:g}: after the end of the run (duration = {duration:g} s)")
        tests = [k for k in ("within", "below", "above") if k in c]
        if len(tests) != 1:
            raise ScenarioError(f"{cw}: expected exactly one of within (with of), below, above; got {tests or 'none'}")
        kw = {}
        if "within" in c:
            if "of" not in c:
                raise ScenarioError(f"{cw}.of is missing: 'within' needs the target value 'of'")
            kw["within"] = _num(c["within"], f"{cw}.within", nonneg=True)
            kw["of"] = _num(c["of"], f"{cw}.of")
        elif "of" in c:
            raise ScenarioError(f"{cw}.of: only meaningful with 'within'")
        for k in ("below", "above"):
            if k in c:
                kw[k] = _num(c[k], f"{cw}.{k}")
        if "abs" in c:
            if not isinstance(c["abs"], bool):
                raise ScenarioError(f"{cw}.abs = {c['abs']!r}: expected true (the magnitude of {q}) or false")
            if c["abs"] and q not in SIGNED:
                raise ScenarioError(f"{cw}.abs = true: {q} is never negative, so its magnitude is itself; "
                                    f"abs is for the signed quantities {', '.join(SIGNED)}")
            kw["abs"] = c["abs"]
        crits.append(Criterion(quantity=q, after=after, **kw))
    return Scenario(name=name, duration=duration, path=source, vehicle=vehicle, initial=initial,
                    environment=env, commands=cmds, criteria=crits, raw=dict(data))


def check_tables(sc: Scenario, vehicle_file: str | None = None, seed: int = 1) -> None:
    """The tables the base passes on as they are, built as the simulator builds them:
    [environment] (Environment.from_config), [sensors.*] and [[faults]] (SensorSuite of the
    scenario's vehicle, else `vehicle_file`'s, else Pirajuba's); ScenarioError naming the file.
    With parse_scenario, every error the file has on its own: checked before a --duration
    (Scenario.with_duration), so that a typo is not hidden behind a duration too short."""
    from services.simulator.environment import ConfigError as EnvError
    from services.simulator.environment import Environment
    from services.simulator.faults import FaultError, full_scales
    from services.simulator.sensors import SensorSuite
    from services.simulator.vehicle import VehicleError, load_vehicle

    try:
        veh = load_vehicle(sc.vehicle or vehicle_file)
    except VehicleError as e:
        raise ScenarioError(f"{e} (vehicle of {sc.path if sc.vehicle else 'the deploy file'})") from None
    try:
        env = Environment.from_config(sc.environment, seed)
        suite = SensorSuite(veh, sc.raw, seed)
        # a fault's bias or noise within its sensor's full scale, as the simulator holds it
        suite.faults.hold_to(full_scales(suite.by_name, env.water_column))
    except (EnvError, FaultError) as e:
        raise ScenarioError(f"{sc.path}: {e}") from None


def load_scenario(path: str | Path | None = None, vehicle_file: str | None = None) -> Scenario:
    """Load and validate a scenario file (None: the shipped default); `vehicle_file`:
    the deploy file's vehicle, for the bounds when the scenario names none."""
    p = Path(path) if path is not None else DEFAULT_SCENARIO
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise ScenarioError(f"{p}: cannot read scenario file ({e.strerror or e})") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{p}: not valid TOML ({e})") from None
    veh = data.get("vehicle")
    if isinstance(veh, str) and veh and veh != "pirajuba" and not Path(veh).is_absolute():
        # a vehicle TOML named in a scenario file sits beside it (as a deploy file's vehicle_file)
        data["vehicle"] = str(p.parent / veh)
    return parse_scenario(data, str(p), vehicle_file)


@dataclass
class CriterionResult:
    criterion: Criterion
    samples: int = 0
    worst: float | None = None     # the value furthest from passing (after T) / the final value
    passed: bool = True

    def as_dict(self) -> dict:
        c = self.criterion
        ok = self.passed and self.samples > 0
        return {"criterion": c.describe(), "quantity": c.quantity, "abs": c.abs, "after": c.after,
                "of": c.of, "within": c.within, "below": c.below, "above": c.above,
                "samples": self.samples, "value": self.worst, "passed": ok}


class CriteriaEvaluator:
    """Feeds on STATE samples in time order; judges each criterion."""

    def __init__(self, scenario: Scenario):
        self.sc = scenario
        self.results = [CriterionResult(c) for c in scenario.criteria]
        self.last_state: dict | None = None

    def _badness(self, c: Criterion, v: float) -> float:
        if c.within is not None:
            return abs(v - c.of)
        if c.below is not None:
            return v
        return -v

    def feed(self, state: Mapping[str, float]) -> None:
        self.last_state = dict(state)
        t = state["t"]
        sp = self.sc.setpoints_at(t)
        for r in self.results:
            c = r.criterion
            if c.after is None or t + 1e-9 < c.after:
                continue
            v = c.value(state, sp)
            r.samples += 1
            if r.worst is None or self._badness(c, v) > self._badness(c, r.worst):
                r.worst = v
            if not c.holds(v):
                r.passed = False

    def finish(self) -> list[dict]:
        out = []
        s = self.last_state
        for r in self.results:
            c = r.criterion
            if c.after is None:
                if s is None:
                    r.samples, r.passed, r.worst = 0, False, None
                else:
                    sp = self.sc.setpoints_at(s["t"])
                    v = c.value(s, sp)
                    r.samples, r.worst, r.passed = 1, v, c.holds(v)
            out.append(r.as_dict())
        return out


def scenario_digest(path: str | None) -> str | None:
    """SHA-256 of a scenario file's bytes (None without a file): the simulator and the base,
    on two machines, can tell whether they were given the same scenario."""
    import hashlib

    if not path:
        return None
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None
