"""Faults on demand (issue 6, item 3): sensors that stick, drop out, jump in bias or
go noisy; actuators that jam or lose power; a leak.  At a scenario time
(``[[faults]]`` tables) or by a command on the bus (``FaultInjector.apply``).

Sensor faults act on the sensor's *output* only: the truth (state) is never
touched, so a recording shows truth and faulty measurement side by side.
Actuator faults act on the *command* the vehicle model receives
(:meth:`FaultInjector.transform_command` for the de-mixed delta_r / delta_e /
delta_a / prop_rps, :meth:`FaultInjector.transform_fins` for individual fins).

A ``[[faults]]`` table / bus command (a dict)::

    [[faults]]
    t_s = 30.0            # start (simulation time, s); a bus command without t_s starts now, and one
                          # whose t_s has passed starts now too (its end stays t_s + duration_s)
    duration_s = 10.0     # absent: until cleared
    target = "imu"        # imu | compass | gps | dvl | depth | analog | leak
                          # rudder | elevator | aileron | prop | fin_1 .. fin_4
    kind = "bias"         # sensors: stick | dropout | bias | noisy ; actuators: jam | power_loss ; leak: leak
    field = "gz"          # bias / noisy: one field of the sensor's topic (absent: every float field)
    value = 0.01          # bias: offset, noisy: extra standard deviation, in the field's SI unit;
                          # jam: angle (rad) to hold, prop: speed (rev/s); absent: hold the angle
                          # at the jam's start (Fault.describe says a surface's in degrees)
    angle_deg = 5.0       # jam: the held angle in degrees instead of value

A bias or noise ``value`` is held to a bound (:func:`value_bound`): the full scale of the
sensor's field when the run's sensor declares one (:func:`full_scales`: the gyro's and the
accelerometer's range, the depth sensor's p_max_pa, the analog node's current ranges, the DVL's
max_altitude_m), else its unit's (``UNIT_BOUNDS``: an angle within one turn, +-2 pi rad ...);
the refusal names where (the scenario file's ``faults[i]``, or the command), the value and the
bound.  Each fault that begins or ends is noted in ``FaultInjector.events`` (with where it came
from, Fault.origin: the scenario or the bus), for the simulator's log and its config's
``fault_log``.

A bus command ``{"clear": "imu"}`` (or ``{"clear": "all"}``, or ``{"target": "imu", "kind":
"clear"}``) ends faults early.  A bus sample's header (``t``, ``seq``) is ignored and an empty
``field`` means every field, so a fixed-schema topic can carry these commands.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field as dc_field
from typing import Any, Mapping

import numpy as np

from protocols import topics
from protocols.schema import short_repr

from .environment import G0, rng_for

SENSOR_TOPICS = {
    "imu": topics.IMU, "compass": topics.COMPASS, "gps": topics.GPS,
    "dvl": topics.DVL, "depth": topics.DEPTH, "analog": topics.ANALOG,
}
SENSOR_KINDS = ("stick", "dropout", "bias", "noisy")
ACTUATORS = ("rudder", "elevator", "aileron", "prop", "fin_1", "fin_2", "fin_3", "fin_4")
ACTUATOR_KINDS = ("jam", "power_loss")
_CMD_KEY = {"rudder": "delta_r", "elevator": "delta_e", "aileron": "delta_a", "prop": "prop_rps"}
_KEYS = {"t_s", "duration_s", "target", "kind", "field", "value", "angle_deg"}


class FaultError(ValueError):
    """A fault table or command is wrong: the message names where, the field and the expectation."""


#: the bound of a bias (+-) or of a noise's standard deviation by the unit of the field it acts
#: on (protocols/topics.py), when no sensor of the run declares a full scale for that field
#: (full_scales): well past any error a sensor makes, so that only a slip (a value in the wrong
#: unit, 1e9 for 1e-9) is refused
UNIT_BOUNDS: dict[str, tuple[float, str]] = {
    "rad": (2 * math.pi, "an angle: within one turn, 2 pi rad"),
    "rad/s": (20 * math.pi, "a rate: within 10 turns a second, 20 pi rad/s"),
    "m/s^2": (50 * G0, "an acceleration: within 50 g"),
    "m/s": (100.0, "a speed: within 100 m/s"),
    "m": (11000.0, "a length: within the ocean's deepest, 11000 m"),
    "Pa": (1.2e8, "a pressure: within the ocean's deepest, 1.2e8 Pa"),
    "A": (100.0, "a current: within 100 A"),
    "": (100.0, "a number without unit: within 100"),
}


def _field_bound(target: str, name: str, limits: Mapping[str, Any] | None) -> tuple[float, str, str]:
    """(bound, unit, why) of a bias / noise on one float field of a sensor."""
    f = SENSOR_TOPICS[target].by_name[name]
    unit = f.unit or ""
    bound, why = UNIT_BOUNDS.get(unit, (math.inf, ""))
    fs = (limits or {}).get(f"{target}.{name}")
    if isinstance(fs, tuple) and len(fs) == 2 and isinstance(fs[0], (int, float)) and 0 < fs[0] < bound:
        bound, why = float(fs[0]), str(fs[1])
    return bound, unit, why


def value_bound(target: str, field: str | None, limits: Mapping[str, Any] | None = None
                ) -> tuple[float, str, str, str]:
    """The bound of a bias (+-) or noise (standard deviation) on ``target``'s ``field`` (None:
    every float field at once, held to the tightest of them): ``(bound, unit, why, field it is
    of)``.  ``limits`` (FaultInjector.limits): a sensor's full scale, ``"imu.gz": (bound, why)``
    (full_scales), when tighter than the unit's (UNIT_BOUNDS)."""
    topic = SENSOR_TOPICS[target]
    names = [field] if field else [f.name for f in topic.fields[2:] if f.kind == "float"]
    best = None
    for n in names:
        b, u, why = _field_bound(target, n, limits)
        if best is None or b < best[0]:
            best = (b, u, why, n)
    return best


def check_value(where: str, target: str, kind: str, field: str | None, value: float,
                limits: Mapping[str, Any] | None = None) -> None:
    """A bias or noise value within its bound (value_bound); FaultError naming `where`, the
    field, the value and the bound if not."""
    if kind not in ("bias", "noisy") or target not in SENSOR_TOPICS or value is None:
        return
    bound, unit, why, name = value_bound(target, field, limits)
    if abs(value) <= bound * (1 + 1e-12):
        return
    u = f" {unit}" if unit else ""
    on = (f"{target}.{name}" if field else
          f"{target} (every float field; {target}.{name}'s bound is the tightest)")
    lim = (f"a bias within +-{bound:g}{u}" if kind == "bias" else
           f"noise of a standard deviation up to {bound:g}{u}")
    raise FaultError(f"{where}.value = {value:g}{u if field else ''}: beyond the bound of {on}: {lim} ({why})")


def full_scales(sensors: Mapping[str, Any], water=None) -> dict[str, tuple[float, str]]:
    """The full scale of each sensor field the run's sensors declare (``sensors``: the
    SensorSuite's ``by_name``; ``water``: the environment's water column, for the depth at the
    depth sensor's top pressure), as FaultInjector limits: ``"imu.gz": (bound, why)``."""
    out: dict[str, tuple[float, str]] = {}

    def put(target, names, hi, key, per=1.0, why=None):
        """`hi` SI, the declaration's `key` in its own unit: `hi` / `per` (`why`: said so instead)."""
        try:
            hi = float(hi)
        except (TypeError, ValueError):
            return
        if math.isfinite(hi) and hi > 0:
            for n in names:
                out[f"{target}.{n}"] = (hi, why or f"the sensor's full scale: sensors.{target}.{key} = {hi / per:g}")

    def chan_hi(s, attr):
        ch = getattr(s, attr, None)
        return getattr(ch, "hi", None)

    imu = sensors.get("imu")
    if imu is not None:
        put("imu", ("gx", "gy", "gz"), chan_hi(imu, "gyro"), "gyro_range_deg_s", math.pi / 180.0)
        put("imu", ("ax", "ay", "az"), chan_hi(imu, "accel"), "accel_range_g", G0)
    compass = sensors.get("compass")
    if compass is not None:
        put("compass", ("heading",), chan_hi(compass, "head"), "heading_range", math.pi / 180.0)
        put("compass", ("pitch", "roll"), chan_hi(compass, "tilt"), "tilt_range", math.pi / 180.0)
    dvl = sensors.get("dvl")
    if dvl is not None:
        put("dvl", ("vx", "vy", "vz"), chan_hi(dvl, "out_ch"), "velocity_range")
        put("dvl", ("altitude",), getattr(dvl, "max_alt", None), "max_altitude_m")
    depth = sensors.get("depth")
    p_max = getattr(depth, "p_max", None) if depth is not None else None
    if isinstance(p_max, (int, float)) and math.isfinite(p_max) and p_max > 0:
        put("depth", ("pressure",), p_max, "p_max_pa")
        try:
            d_max = float(water.depth_from_pressure(p_max)) if water is not None else (p_max - 101325.0) / (1025.0 * G0)
        except Exception:       # (a water column that cannot say: the unit's bound stands)
            d_max = math.nan
        put("depth", ("depth",), d_max, "p_max_pa",
            why=f"the sensor's full scale: the depth at sensors.depth.p_max_pa = {p_max:g}")
    analog = sensors.get("analog")
    if analog is not None:
        put("analog", ("i_fin_1", "i_fin_2", "i_fin_3", "i_fin_4"), getattr(analog, "fin_range", None),
            "fin_current_range_a")
        put("analog", ("i_motor",), getattr(analog, "motor_range", None), "motor_current_range_a")
    return out


@dataclass
class Fault:
    target: str
    kind: str
    t_start: float
    duration: float = math.inf
    field: str | None = None
    value: float | None = None
    # a bus command whose asked start t_start had passed when it came: the simulation time it
    # was applied, from which it acts (its end stays t_start + duration, as asked)
    applied_at: float | None = None
    # where it came from: "scenario" (its [[faults]] table number `index`) or "bus" (a command)
    origin: str = dc_field(default="bus", compare=False)
    index: int | None = dc_field(default=None, compare=False)
    # run-time memory (held angle, frozen sample)
    held: Any = dc_field(default=None, repr=False, compare=False)

    def active(self, t: float) -> bool:
        return self.t_start <= t < self.t_start + self.duration

    @property
    def source(self) -> str:
        """Where it came from, as a person reads it: ``scenario faults[2]`` or ``bus``."""
        return f"scenario faults[{self.index}]" if self.origin == "scenario" else self.origin

    def value_text(self) -> str:
        """The fault's value as a person reads it, with its unit: a surface jam's angle in
        degrees (`` at 10 deg``, as typed with ``angle=``), a propeller jam's speed
        (`` value=5 1/s``), a bias or noise in the unit of the field's declaration
        (`` value=0.01 rad/s``; bare when it has none, or for every float field at once)."""
        v = self.value
        if v is None:
            return ""
        if self.kind == "jam":
            return f" value={v:g} 1/s" if self.target == "prop" else f" at {math.degrees(v):g} deg"
        topic = SENSOR_TOPICS.get(self.target)
        f = topic.by_name.get(self.field) if topic is not None and self.field else None
        unit = f.unit if f is not None else ""
        return f" value={v:g}" + (f" {unit}" if unit else "")

    def cut_short(self, run_end: float | None) -> bool:
        """Whether the run's end (``run_end``, s; None: no set end) comes before this fault's."""
        return (run_end is not None and math.isfinite(run_end) and math.isfinite(self.duration)
                and self.t_start + self.duration > run_end + 1e-9)

    def describe(self, run_end: float | None = None) -> str:
        """What the fault does and when it truly acts: from its start, or, when the asked start
        had passed, from the time it was applied (``from t=10.02 s (asked for t=2, already
        past)``); with ``run_end`` (the run's end, s), an end past it is said to be cut short."""
        s = f"{self.kind} on {self.target}"
        if self.field:
            s += f".{self.field}"
        elif self.kind in ("bias", "noisy"):
            s += " (every float field)"
        if self.value is not None:
            s += self.value_text()
        late = self.applied_at is not None and self.applied_at > self.t_start
        start = self.applied_at if late else self.t_start
        s += f" from t={start:g} s"
        if late:
            s += f" (asked for t={self.t_start:g}, already past)"
        if math.isinf(self.duration):
            return s
        end = self.t_start + self.duration
        cut = self.cut_short(run_end)
        s += f" for {(end - start if late else self.duration):g} s"
        if late or cut:
            s += f", ends at t={end:g} s"
        if cut:
            s += f", cut short by the run's end at t={run_end:g} s"
        return s


def _num(where, d, key, default, lo=None):
    v = d.get(key, default)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise FaultError(f"{where}.{key} = {v!r}: expected a finite number")
    if lo is not None and v < lo:
        raise FaultError(f"{where}.{key} = {v!r}: expected a number >= {lo:g}")
    return float(v)


def parse_fault(d: Mapping[str, Any], where: str = "faults", t_now: float | None = None,
                limits: Mapping[str, float] | None = None) -> Fault:
    """Validate one fault table / command; raise FaultError naming the field.  ``limits``
    (the vehicle's: ``fin`` the fins' stop, rad; ``prop`` the motor's top speed, rev/s)
    bound what a jam may hold: a surface cannot be held beyond its stop; a bias or noise value
    is held to its field's bound (check_value: the sensor's full scale from ``limits``,
    ``"imu.gz": (bound, why)``, else its unit's)."""
    if not isinstance(d, Mapping):
        raise FaultError(f"{where}: is a {type(d).__name__}, expected a table")
    extra = sorted(set(d) - _KEYS)
    if extra:
        raise FaultError(f"{where}: unknown field(s) [{', '.join(short_repr(k) for k in extra)}]; known: {sorted(_KEYS)}")
    target = d.get("target")
    all_targets = (*SENSOR_TOPICS, "leak", *ACTUATORS)
    if target not in all_targets:
        raise FaultError(f"{where}.target = {short_repr(target)}: expected one of {list(all_targets)}")
    kind = d.get("kind")
    kinds = SENSOR_KINDS if target in SENSOR_TOPICS else ACTUATOR_KINDS if target in ACTUATORS else ("leak",)
    if kind not in kinds:
        raise FaultError(f"{where}.kind = {short_repr(kind)}: expected one of {list(kinds)} for target {target!r}")
    if "t_s" in d or t_now is None:
        t0 = _num(where, d, "t_s", None, lo=0.0)
        if t0 is None:
            raise FaultError(f"{where}: missing field 't_s' (start time, s)")
    else:
        t0 = float(t_now)
    dur = _num(where, d, "duration_s", None, lo=0.0)
    if dur is None:
        dur = math.inf
    elif dur == 0:
        raise FaultError(f"{where}.duration_s = 0: expected a duration > 0 (omit it for 'until cleared')")
    fld = d.get("field")
    if fld is not None:
        if kind not in ("bias", "noisy"):
            raise FaultError(f"{where}.field = {short_repr(fld)}: only bias and noisy faults take a field")
        topic = SENSOR_TOPICS[target]
        floats = [f.name for f in topic.fields[2:] if f.kind == "float"]
        if fld not in floats:
            raise FaultError(f"{where}.field = {short_repr(fld)}: expected one of {target}'s float fields {floats}")
    value = _num(where, d, "value", None)
    if "angle_deg" in d:
        if kind != "jam":
            raise FaultError(f"{where}.angle_deg: only a jam takes an angle")
        if target == "prop":
            raise FaultError(f"{where}.angle_deg: a propeller jam holds a speed: give value (rev/s)")
        if value is not None:
            raise FaultError(f"{where}: give value (rad) or angle_deg, not both")
        value = math.radians(_num(where, d, "angle_deg", None))
    if kind in ("bias", "noisy") and value is None:
        raise FaultError(f"{where}: a {kind} fault needs 'value' (offset / standard deviation, SI unit of the field)")
    if kind == "noisy" and value < 0:
        raise FaultError(f"{where}.value = {value!r}: a standard deviation must be >= 0")
    if kind in ("stick", "dropout", "power_loss", "leak") and value is not None:
        raise FaultError(f"{where}.value: a {kind} fault takes no value")
    check_value(where, target, kind, fld, value, limits)
    if kind == "jam" and value is not None and limits:
        lim = limits.get("prop" if target == "prop" else "fin")
        if lim is not None and abs(value) > lim + 1e-12:
            shown = (f"{value:g} rev/s: beyond the motor's {lim:g} rev/s" if target == "prop" else
                     f"{math.degrees(value):g} deg: beyond the fins' stop at {math.degrees(lim):g} deg")
            raise FaultError(f"{where}: a jam of {target} at {shown}")
    if t_now is not None and t0 + dur <= t_now:
        raise FaultError(f"{where}: it would end at t = {t0 + dur:g} s, before now (t = {t_now:g} s)")
    late = float(t_now) if t_now is not None and t0 < t_now else None    # acts from now, not from t0
    return Fault(target, kind, t0, dur, fld, value, applied_at=late)


class FaultInjector:
    """Holds the faults of a run; the sensor suite and the actuator path consult it each step."""

    def __init__(self, faults: list[Fault] | None = None, seed: int | None = 0,
                 limits: Mapping[str, float] | None = None):
        self.faults: list[Fault] = list(faults or [])
        self.limits = dict(limits or {})     # the vehicle's (parse_fault): bus commands are held to them too
        self.rng = rng_for(seed, "faults")
        # (t, "began"|"ended", fault) as faults start and end, for the simulator's log and config
        self.events: list[tuple[float, str, Fault]] = []
        self._announced: set[int] = set()
        self._ended: set[int] = set()
        self._last: dict[str, dict] = {}  # last healthy output of each sensor (for stick)

    @classmethod
    def from_config(cls, tables, seed: int | None = 0, limits: Mapping[str, float] | None = None) -> "FaultInjector":
        """Parse a scenario's ``[[faults]]`` list (None -> no faults)."""
        if tables is None:
            tables = []
        if not isinstance(tables, list):
            raise FaultError(f"faults: is a {type(tables).__name__}, expected an array of tables ([[faults]])")
        faults = [parse_fault(d, f"faults[{i}]", limits=limits) for i, d in enumerate(tables)]
        for i, f in enumerate(faults):
            f.origin, f.index = "scenario", i
        return cls(faults, seed, limits)

    def hold_to(self, limits: Mapping[str, Any], where: str = "") -> None:
        """Add ``limits`` (full_scales: the run's sensors' full scales) to the bounds and check
        the scenario's faults against them again (FaultError naming ``where``, the scenario
        file, and the fault's index); bus commands are held to them from now on."""
        merged = {**self.limits, **dict(limits)}
        for f in self.faults:
            if f.origin == "scenario":
                check_value(f"{where}faults[{f.index}]", f.target, f.kind, f.field, f.value, merged)
        self.limits = merged

    @property
    def log(self) -> list[tuple[float, str]]:
        """The events as text: (t, "on: ..." / "off: ...", Fault.describe)."""
        return [(t, ("on: " if what == "began" else "off: ") + f.describe()) for t, what, f in self.events]

    def acted(self) -> dict[str, int]:
        """How many faults began to act, by where they came from: {"scenario": n, "bus": m}."""
        out = {"scenario": 0, "bus": 0}
        for _, what, f in self.events:
            if what == "began":
                out[f.origin] = out.get(f.origin, 0) + 1
        return out

    def close(self, t: float) -> list[Fault]:
        """The run ends at ``t``: every fault acting still ends with it (noted as ending at ``t``);
        returns those."""
        out = []
        for i, f in enumerate(self.faults):
            if i in self._announced and i not in self._ended:
                self._ended.add(i)
                self.events.append((t, "ended", f))
                out.append(f)
        return out

    # -- bus commands --------------------------------------------------------
    def apply(self, command: Mapping[str, Any], t_now: float) -> Fault | None:
        """Apply a fault command from the bus; all-or-nothing: an invalid command raises
        FaultError and changes nothing.  ``{"clear": target|"all"}`` ends faults at t_now."""
        if isinstance(command, Mapping):
            # a bus sample: drop its header, map a fixed-schema form {"target": X, "kind": "clear"}
            # and an empty "field" ("every field") onto the table form
            command = {k: v for k, v in command.items() if k not in ("t", "seq")}
            if command.get("field") == "":
                command.pop("field")
            if command.get("kind") == "clear":
                extra = sorted(set(command) - {"kind", "target"})
                if extra:
                    raise FaultError(f"fault command: kind 'clear' takes only a target, got {extra}")
                command = {"clear": command.get("target", "all")}
        if isinstance(command, Mapping) and "clear" in command:
            if set(command) != {"clear"}:
                raise FaultError(f"fault command: 'clear' takes no other field, got {sorted(command)}")
            what = command["clear"]
            if what != "all" and what not in (*SENSOR_TOPICS, "leak", *ACTUATORS):
                raise FaultError(f"fault command.clear = {short_repr(what)}: expected 'all' or a target, one of "
                                 f"{[*SENSOR_TOPICS, 'leak', *ACTUATORS]}")
            self.clear(t_now, None if what == "all" else what)
            return None
        f = parse_fault(command, "fault command", t_now=t_now, limits=self.limits)
        self.faults.append(f)
        return f

    def clear(self, t_now: float, target: str | None = None):
        for f in self.faults:
            if (target is None or f.target == target) and f.t_start + f.duration > t_now:
                f.duration = max(t_now - f.t_start, 0.0)
                if f.duration == 0.0:
                    f.t_start = -1.0  # never active
                    f.duration = 0.0

    def _active(self, t: float, target: str):
        for i, f in enumerate(self.faults):
            if f.target == target:
                if f.active(t):
                    if i not in self._announced:
                        self._announced.add(i)
                        self.events.append((t, "began", f))
                    yield f
                elif i in self._announced and i not in self._ended and t >= f.t_start + f.duration:
                    self._ended.add(i)
                    self.events.append((t, "ended", f))

    def any_for(self, target: str) -> bool:
        return any(f.target == target for f in self.faults)

    # -- sensors -------------------------------------------------------------
    def filter_sample(self, t: float, sensor: str, fields: dict) -> dict | None:
        """The sensor's output under its active faults (None: dropped).  ``fields`` is the
        healthy measurement; it is not modified."""
        if not self.faults or not self.any_for(sensor):
            self._last[sensor] = fields  # a stick commanded later freezes the last healthy output
            return fields
        out = fields
        for f in list(self._active(t, sensor)):     # (every one looked at: each start and end is noted)
            if f.kind == "dropout":
                return None
            if f.kind == "stick":
                if f.held is None:  # freeze the last healthy output before the fault (or this one)
                    f.held = dict(self._last.get(sensor, fields))
                out = dict(f.held)
                continue
            names = [f.field] if f.field else [k for k, v in out.items() if isinstance(v, float)]
            out = dict(out)
            for k in names:
                if f.kind == "bias":
                    out[k] = out[k] + f.value
                else:  # noisy
                    out[k] = out[k] + f.value * float(self.rng.standard_normal())
        if out is fields:
            self._last[sensor] = fields
        return out

    def leak(self, t: float) -> bool:
        return bool(list(self._active(t, "leak"))) if self.faults else False    # (each one noted)

    # -- actuators -----------------------------------------------------------
    def transform_command(self, t: float, cmd: Mapping[str, float], achieved: Mapping[str, float] | None = None) -> dict:
        """The actuator command under jams and power losses (keys delta_r, delta_e, delta_a,
        prop_rps).  jam -> the surface (or propeller) holds the angle (speed) it had when the jam
        began: the ``value`` of the fault, else ``achieved[key]`` (the state at that step), else
        the command at that step.  power_loss -> prop_rps 0; a fin group without power trails in
        the flow (command 0).  Returns a new dict; other keys pass through."""
        out = dict(cmd)
        if not self.faults:
            return out
        for target, key in _CMD_KEY.items():
            for f in self._active(t, target):
                if key not in out:
                    continue
                if f.kind == "power_loss":
                    out[key] = 0.0
                else:
                    if f.held is None:
                        if f.value is not None:
                            f.held = f.value
                        elif achieved is not None and key in achieved:
                            f.held = float(achieved[key])
                        else:
                            f.held = float(cmd[key])
                    out[key] = f.held
        return out

    def transform_fins(self, t: float, fin_cmd, fin_angles=None) -> np.ndarray:
        """Per-fin commands (rad, fins 1..4 after mixing) under fin_N faults: jam holds the fin at
        ``value`` or at its angle when the jam began (``fin_angles``), power loss -> 0."""
        out = np.array(fin_cmd, dtype=float)
        if not self.faults:
            return out
        for i in range(len(out)):
            for f in self._active(t, f"fin_{i + 1}"):
                if f.kind == "power_loss":
                    out[i] = 0.0
                else:
                    if f.held is None:
                        f.held = f.value if f.value is not None else float(
                            fin_angles[i] if fin_angles is not None else fin_cmd[i])
                    out[i] = f.held
        return out
