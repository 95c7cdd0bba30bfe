"""The vehicle description: a TOML file, validated into plain dataclasses.

A vehicle is data, never code.  Lengths in metres measured from the nose tip,
aft positive (``x_from_nose``), as an engineer measures a drawing; the model
converts them to body axes (origin at the centre of buoyancy, x forward).
Angles are typed in degrees (``*_deg``) and stored in radians.

Every error names the file, the field, the value and what was expected.
"""
from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

DEFAULT_VEHICLE = Path(__file__).with_name("vehicles") / "pirajuba.toml"


MASS_RATIO = (0.5, 1.5)   # mass / displaced water a vehicle file may give (Pirajuba: 0.996)
VOLUME_RATIO = (0.5, 1.5)  # [buoyancy] volume / the hull's own volume a vehicle file may give


class VehicleError(ValueError):
    """A vehicle file is wrong; the message names file, field, value, expectation."""


@dataclass(frozen=True)
class Hull:
    """Myring (1976) profile: nose a, mid-body b, tail c, diameter d, nose index n,
    tail half-angle theta; the tail is truncated by ``tail_offset`` (propeller hub)
    and the nose by ``nose_offset``."""
    nose_length: float
    mid_length: float
    tail_length: float
    diameter: float
    nose_index: float
    tail_angle: float  # rad
    nose_offset: float = 0.0
    tail_offset: float = 0.0

    @property
    def length(self) -> float:
        return self.nose_length + self.mid_length + self.tail_length - self.nose_offset - self.tail_offset


@dataclass(frozen=True)
class Fins:
    count: int
    layout: str  # '+' or 'x'
    span: float  # exposed span, hull surface to tip
    root_chord: float
    tip_chord: float
    sweep: float  # leading-edge sweep, rad
    x_le: float  # root leading edge, from the nose
    thickness_ratio: float
    max_angle: float  # rad
    max_rate: float  # rad/s
    servo_frequency: float  # natural frequency, rad/s
    servo_damping: float
    stall_angle: float | None  # rad; None -> estimated from the aspect ratio

    def roll_angles(self) -> list[float]:
        """Angular position of each fin around the x axis, from the top (-z) toward
        starboard (+y)."""
        step = 2 * math.pi / self.count
        first = 0.0 if self.layout == "+" else step / 2
        return [first + i * step for i in range(self.count)]


@dataclass(frozen=True)
class MassProperties:
    mass: float
    cg: tuple[float, float, float]  # from the nose, (x aft, y stbd, z down)
    inertia: tuple[tuple[float, float, float], ...]  # about the CG, body axes, kg m^2 (tensor)


@dataclass(frozen=True)
class Buoyancy:
    volume: float | None  # m^3; None -> hull volume
    cb: tuple[float, float, float] | None  # from the nose; None -> hull centroid


@dataclass(frozen=True)
class Propeller:
    diameter: float
    x: float  # from the nose
    kind: str  # 'bseries' | 'polynomial'
    pitch_ratio: float | None
    area_ratio: float | None
    blades: int | None
    kt: tuple[float, ...] | None  # KT(J) = sum kt[i] J^i
    kq: tuple[float, ...] | None
    wake_fraction: float
    thrust_deduction: float


@dataclass(frozen=True)
class Motor:
    max_rpm: float
    time_constant: float
    max_power: float


@dataclass(frozen=True)
class Hydro:
    """Semi-empirical constants of the estimator, each with its source."""
    crossflow_cd: float = 1.2  # Hoerner (1965), circular cylinder, subcritical Re
    crossflow_eta: float | None = None  # Jorgensen (1977) ratio eta(L/D); None -> table
    form_factor: float | None = None  # None -> Hoerner 1 + 1.5(d/l)^1.5 + 7(d/l)^3
    oswald: float = 0.9  # span efficiency of the fins
    section_lift_fraction: float = 0.9  # kappa = cl_alpha / 2pi (DATCOM)
    water_density: float = 1025.0
    kinematic_viscosity: float = 1.19e-6  # sea water, 15 C (ITTC 2011)


@dataclass(frozen=True)
class Vehicle:
    name: str
    description: str
    hull: Hull
    fins: Fins
    mass: MassProperties
    buoyancy: Buoyancy
    propeller: Propeller
    motor: Motor
    hydro: Hydro
    source: str
    raw: dict = field(repr=False, default_factory=dict)


MAX_LENGTH = 1000.0   # m: no length of an AUV's geometry is longer


# ---------------------------------------------------------------------------
class _Table:
    """Reads one TOML table, tracking which keys were used, naming errors."""

    def __init__(self, src: str, path: str, data: Any):
        self.src, self.path = src, path
        if not isinstance(data, dict):
            self.fail("", data, "a table")
        self.data = data
        self.used: set[str] = set()

    def fail(self, key, value, expected):
        where = (f"{self.path}.{key}" if self.path else key) if key else (self.path or "the file's top level")
        raise VehicleError(f"{self.src}: [{where}] = {value!r}: expected {expected}")

    def get(self, key, default=...):
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                # a key of this table nobody asked for that looks like this one: its typo, said
                like = difflib.get_close_matches(key, [k for k in self.data if k not in self.used], n=1, cutoff=0.8)
                raise VehicleError(f"{self.src}: [{self.path or 'the top level'}] missing "
                                   f"{'table' if not self.path else 'field'} {key!r}"
                                   + (f" (the file has {like[0]!r}: a typo?)" if like else ""))
            return default
        return self.data[key]

    def num(self, key, default=..., lo=None, hi=None, lo_open=False, unit=""):
        if unit == "m" and hi is None:
            hi = MAX_LENGTH      # a length of a vehicle: past it, a typo (and 1e160 m overflowed the geometry)
        v = self.get(key, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(key, v, f"a finite number{(' in ' + unit) if unit else ''}")
        v = float(v)
        if lo is not None and (v < lo or (lo_open and v == lo)):
            self.fail(key, v, f"a number {'>' if lo_open else '>='} {lo}{(' ' + unit) if unit else ''}")
        if hi is not None and v > hi:
            self.fail(key, v, f"a number <= {hi}{(' ' + unit) if unit else ''}")
        return v

    def pos(self, key, default=..., unit="m"):
        return self.num(key, default, lo=0.0, lo_open=True, unit=unit)

    def integer(self, key, default=..., lo=None, hi=None):
        v = self.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, v, "an integer")
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            self.fail(key, v, f"an integer in [{lo}, {hi}]")
        return v

    def string(self, key, default=..., choices=None):
        v = self.get(key, default)
        if not isinstance(v, str):
            self.fail(key, v, "a string")
        if choices and v not in choices:
            self.fail(key, v, "one of " + ", ".join(repr(c) for c in choices))
        return v

    def vec(self, key, n, default=...):
        v = self.get(key, default)
        if v is None:
            return None
        if (not isinstance(v, list) or len(v) != n
                or any(isinstance(e, bool) or not isinstance(e, (int, float)) for e in v)):
            self.fail(key, v, f"a list of {n} numbers")
        return tuple(float(e) for e in v)

    def sub(self, key, default=...):
        v = self.get(key, default)
        if v is None:
            return None
        return _Table(self.src, f"{self.path}.{key}" if self.path else key, v)

    def done(self):
        extra = set(self.data) - self.used
        if extra:
            k = sorted(extra)[0]
            raise VehicleError(f"{self.src}: [{self.path or 'the top level'}] unknown "
                               f"{'table' if not self.path else 'field'} {k!r} (known: {', '.join(sorted(self.used))})")


def _inertia_from_table(t: _Table):
    """Either ``inertia = [[Ixx,-Ixy,..],...]`` or ``Ixx, Iyy, Izz, Ixy, Ixz, Iyz``
    (products as defined in the paper's Eq. 2: the tensor holds -Ixy)."""
    if "inertia" in t.data:
        m = t.get("inertia")
        if (not isinstance(m, list) or len(m) != 3
                or any(not isinstance(r, list) or len(r) != 3 for r in m)):
            t.fail("inertia", m, "a 3x3 list of numbers (kg m^2)")
        tens = tuple(tuple(float(e) for e in r) for r in m)
    else:
        ixx, iyy, izz = t.pos("Ixx", unit="kg m^2"), t.pos("Iyy", unit="kg m^2"), t.pos("Izz", unit="kg m^2")
        ixy, ixz, iyz = t.num("Ixy", 0.0), t.num("Ixz", 0.0), t.num("Iyz", 0.0)
        tens = ((ixx, -ixy, -ixz), (-ixy, iyy, -iyz), (-ixz, -iyz, izz))
    for i in range(3):
        for j in range(3):
            if abs(tens[i][j] - tens[j][i]) > 1e-9 * max(1.0, abs(tens[i][j])):
                t.fail("inertia", tens, "a symmetric tensor")
    import numpy as np

    if np.linalg.eigvalsh(np.array(tens)).min() <= 0:
        t.fail("inertia", tens, "a positive-definite tensor")
    return tens


def _mass_from_layout(t: _Table, items) -> MassProperties:
    """Mass, CG and inertia from a stated layout of solid cylinders along x
    (``length``, ``radius``) or point masses, by the parallel-axis theorem."""
    import numpy as np

    if not isinstance(items, list) or not items:
        t.fail("layout", items, "a non-empty array of tables [[mass.layout]]")
    comps = []
    for i, it in enumerate(items):
        c = _Table(t.src, f"mass.layout[{i}]", it)
        c.string("name", "")
        m = c.pos("mass", unit="kg")
        pos = np.array([c.num("x"), c.num("y", 0.0), c.num("z", 0.0)])
        ln = c.num("length", 0.0, lo=0.0)
        rad = c.num("radius", 0.0, lo=0.0)
        c.done()
        # solid cylinder about its own centre, axis along x
        i_own = np.diag([0.5 * m * rad**2, m * (3 * rad**2 + ln**2) / 12, m * (3 * rad**2 + ln**2) / 12])
        comps.append((m, pos, i_own))
    mt = sum(c[0] for c in comps)
    cg = sum(c[0] * c[1] for c in comps) / mt
    tens = np.zeros((3, 3))
    for m, pos, i_own in comps:
        d = pos - cg
        # body axes: nose-coordinates x is aft; a reflection of x does not change
        # the diagonal and flips the sign of the x products.
        d = d * np.array([-1.0, 1.0, 1.0])
        tens += i_own + m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    return MassProperties(mt, tuple(float(e) for e in cg), tuple(tuple(float(e) for e in r) for r in tens))


def parse_vehicle(data: dict, source: str = "<vehicle>") -> Vehicle:
    root = _Table(source, "", data)
    root.path = ""
    v = root.sub("vehicle")
    name = v.string("name")
    desc = v.string("description", "")
    v.done()

    h = root.sub("hull")
    hull = Hull(
        nose_length=h.pos("nose_length"), mid_length=h.num("mid_length", lo=0.0, unit="m"),
        tail_length=h.pos("tail_length"), diameter=h.pos("diameter"),
        nose_index=h.num("nose_index", lo=0.5, hi=10.0),
        tail_angle=math.radians(h.num("tail_angle_deg", lo=0.0, hi=60.0, unit="deg")),
        nose_offset=h.num("nose_offset", 0.0, lo=0.0, unit="m"),
        tail_offset=h.num("tail_offset", 0.0, lo=0.0, unit="m"),
    )
    if hull.nose_offset >= hull.nose_length:
        h.fail("nose_offset", hull.nose_offset, f"less than nose_length = {hull.nose_length}")
    if hull.tail_offset >= hull.tail_length:
        h.fail("tail_offset", hull.tail_offset, f"less than tail_length = {hull.tail_length}")
    # Myring's tail cubic must not bulge past d/2 nor go negative: needs c*tan(theta) <= 1.5 d
    if hull.tail_length * math.tan(hull.tail_angle) > 1.5 * hull.diameter:
        h.fail("tail_angle_deg", math.degrees(hull.tail_angle),
               "a tail half-angle with tail_length*tan(angle) <= 1.5*diameter (Myring profile stays convex)")
    h.done()

    f = root.sub("fins")
    count = f.integer("count", lo=2, hi=4)     # the model's state holds four fin angles (model.NF)
    fins = Fins(
        count=count, layout=f.string("layout", choices=("+", "x")),
        span=f.pos("span"), root_chord=f.pos("root_chord"), tip_chord=f.num("tip_chord", lo=0.0, unit="m"),
        sweep=math.radians(f.num("sweep_deg", 0.0, lo=-60.0, hi=70.0, unit="deg")),
        x_le=f.num("x_le", lo=0.0, unit="m"),
        thickness_ratio=f.num("thickness_ratio", 0.12, lo=0.0, hi=0.4),
        max_angle=math.radians(f.num("max_angle_deg", lo=0.0, lo_open=True, hi=90.0, unit="deg")),
        max_rate=math.radians(f.num("max_rate_deg_s", lo=0.0, lo_open=True, unit="deg/s")),
        servo_frequency=2 * math.pi * f.pos("servo_frequency_hz", unit="Hz"),
        servo_damping=f.num("servo_damping", lo=0.05, hi=5.0),
        stall_angle=(None if f.get("stall_angle_deg", None) is None
                     else math.radians(f.num("stall_angle_deg", lo=1.0, hi=60.0, unit="deg"))),
    )
    if fins.x_le + fins.root_chord > hull.length + 1e-9:
        f.fail("x_le", fins.x_le, f"a root leading edge with x_le + root_chord <= hull length {hull.length:.3f} m")
    f.done()

    mt = root.sub("mass")
    if "layout" in mt.data:
        mass = _mass_from_layout(mt, mt.get("layout"))
    else:
        m = mt.pos("mass", unit="kg")
        cg = mt.vec("cg", 3)
        mass = MassProperties(m, cg, _inertia_from_table(mt))
    radius = hull.diameter / 2.0
    if not (0.0 <= mass.cg[0] <= hull.length and math.hypot(mass.cg[1], mass.cg[2]) <= radius):
        mt.fail("cg" if "layout" not in mt.data else "layout", list(mass.cg),
                f"a centre of gravity inside the hull (x from the nose within [0, {hull.length:.3f}] m, "
                f"sqrt(y^2 + z^2) <= {radius:.3f} m)" + (": the layout's items put it outside"
                                                         if "layout" in mt.data else ""))
    mt.done()

    bt = root.sub("buoyancy", {})
    buoy = Buoyancy(volume=bt.num("volume", None, lo=0.0, lo_open=True, unit="m^3"), cb=bt.vec("cb", 3, None))
    bt.done()
    # an AUV is trimmed near neutral buoyancy: a mass far from the water it displaces is a typo
    # (kg for g, a lost exponent), and one of 1e308 kg made the mass matrix singular
    from .geometry import hull_properties
    rho = root.data.get("hydrodynamics", {}).get("water_density", 1025.0) if isinstance(
        root.data.get("hydrodynamics", {}), dict) else 1025.0
    rho = rho if isinstance(rho, (int, float)) and not isinstance(rho, bool) and 900 <= rho <= 1100 else 1025.0
    hull_vol = hull_properties(hull).volume
    vol = buoy.volume if buoy.volume is not None else hull_vol

    def trimmed(v):
        return MASS_RATIO[0] <= mass.mass / (rho * v) <= MASS_RATIO[1]

    # a stated displaced volume far from the hull's own (a lost decimal: 0.5 for 0.05 m^3) is
    # the volume's fault, not the mass's; so is one the mass disagrees with while the hull's agrees
    if buoy.volume is not None:
        far = not VOLUME_RATIO[0] <= buoy.volume / hull_vol <= VOLUME_RATIO[1]
        if far or (not trimmed(buoy.volume) and trimmed(hull_vol)):
            why = (f"it is {buoy.volume / hull_vol:.2g} times that" if far else
                   f"the mass of {mass.mass:g} kg is near the {rho * hull_vol:.1f} kg of water the hull displaces, "
                   f"not the {rho * buoy.volume:.1f} kg this volume would")
            raise VehicleError(f"{source}: [buoyancy.volume] = {buoy.volume:g} m^3: expected a displaced volume "
                               f"near the hull's own {hull_vol:.4f} m^3 from its Myring profile ({VOLUME_RATIO[0]:g} "
                               f"to {VOLUME_RATIO[1]:g} times it; omit the key to take the hull's): {why}")
    if not trimmed(vol):
        where = "mass.mass" if "layout" not in mt.data else "mass.layout"
        what = "the hull displaces" if buoy.volume is None else f"buoyancy.volume = {buoy.volume:g} m^3 displaces"
        raise VehicleError(f"{source}: [{where}] = {mass.mass:g} kg: expected a mass near the {rho * vol:.1f} kg of "
                           f"water {what} ({MASS_RATIO[0]:g} to {MASS_RATIO[1]:g} times it: an AUV is "
                           f"trimmed near neutral buoyancy)")

    pt = root.sub("propeller")
    kind = pt.string("kind", choices=("bseries", "polynomial"))
    prop = Propeller(
        diameter=pt.pos("diameter"), x=pt.num("x", lo=0.0, unit="m"), kind=kind,
        pitch_ratio=pt.num("pitch_ratio", lo=0.5, hi=1.4) if kind == "bseries" else None,
        area_ratio=pt.num("area_ratio", lo=0.3, hi=1.05) if kind == "bseries" else None,
        blades=pt.integer("blades", lo=2, hi=7) if kind == "bseries" else None,
        kt=tuple(pt.get("kt")) if kind == "polynomial" else None,
        kq=tuple(pt.get("kq")) if kind == "polynomial" else None,
        wake_fraction=pt.num("wake_fraction", 0.0, lo=0.0, hi=0.9),
        thrust_deduction=pt.num("thrust_deduction", 0.0, lo=0.0, hi=0.9),
    )
    if kind == "polynomial":
        for k in ("kt", "kq"):
            vals = getattr(prop, k)
            if not vals or any(isinstance(e, bool) or not isinstance(e, (int, float)) for e in vals):
                pt.fail(k, list(vals), "a non-empty list of polynomial coefficients in J (constant first)")
    pt.done()

    mo = root.sub("motor")
    motor = Motor(max_rpm=mo.pos("max_rpm", unit="rpm"), time_constant=mo.pos("time_constant", unit="s"),
                  max_power=mo.pos("max_power", unit="W"))
    mo.done()

    hy = root.sub("hydrodynamics", {})
    hydro = Hydro(
        crossflow_cd=hy.num("crossflow_cd", 1.2, lo=0.0),
        crossflow_eta=hy.num("crossflow_eta", None, lo=0.0, hi=1.0),
        form_factor=hy.num("form_factor", None, lo=1.0, hi=3.0),
        oswald=hy.num("oswald", 0.9, lo=0.3, hi=1.0),
        section_lift_fraction=hy.num("section_lift_fraction", 0.9, lo=0.5, hi=1.0),
        water_density=hy.num("water_density", 1025.0, lo=900.0, hi=1100.0, unit="kg/m^3"),
        kinematic_viscosity=hy.num("kinematic_viscosity", 1.19e-6, lo=0.0, lo_open=True, unit="m^2/s"),
    )
    hy.done()

    # sensors: validated by services.simulator.sensors; passed through here.
    root.get("sensors", {})
    root.done()
    return Vehicle(name, desc, hull, fins, mass, buoy, prop, motor, hydro, source, data)


def per_vehicle_file(cache: dict, vehicle_file: str | Path | None, compute: Callable[[Path], Any]) -> Any:
    """``compute(path)`` of a vehicle TOML (None or "pirajuba": the shipped Pirajuba),
    kept in ``cache`` per resolved path and modification time: what is derived from a
    vehicle file (its envelope, its lowest step rate) is computed once per version of
    the file.  VehicleError when the file cannot be read."""
    path = Path(vehicle_file) if vehicle_file and str(vehicle_file) != "pirajuba" else DEFAULT_VEHICLE
    try:
        key = str(path.resolve())
        stamp = path.stat().st_mtime_ns
    except OSError as e:
        raise VehicleError(f"{path}: cannot read vehicle file ({e.strerror or e})") from None
    hit = cache.get(key)
    if hit is None or hit[0] != stamp:
        hit = cache[key] = (stamp, compute(path))
    return hit[1]


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    """Load and validate a vehicle file; ``None`` gives Pirajuba."""
    p = Path(path) if path is not None else DEFAULT_VEHICLE
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise VehicleError(f"{p}: cannot read vehicle file ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise VehicleError(f"{p}: not a TOML text file (not UTF-8: byte {e.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise VehicleError(f"{p}: not valid TOML ({e})") from None
    v = parse_vehicle(data, str(p))
    check_sensors(v)
    return v


def check_sensors(v: Vehicle) -> None:
    """The vehicle's [sensors.*] tables as the simulator builds them (defaults filled in);
    VehicleError naming the file, the table and field, the value and what was expected."""
    from .environment import ConfigError
    from .sensors import SensorSuite

    try:
        SensorSuite(v, {}, 0)
    except ConfigError as e:
        raise VehicleError(f"{v.source}: {e}") from None
