"""Triangle mesh of the vehicle, generated from its geometry.

The hull is the Myring (1976) body of revolution, revolved about the body x
axis; the fins are thin closed plates; the propeller is a thin closed disc.
Every part is a closed, consistently oriented (outward normals) triangle mesh.

Frames (SNAME): body x forward, y starboard, z down.  The profile is written
in ``s``, the distance aft of the nose (0 <= s <= L); a body-frame point is at
``x = x_ref - s`` where ``x_ref`` is the distance of the body origin aft of the
nose.  Angles in radians inside; the geometry tables hold ``*_deg`` where a
person types them.

Myring (1976), with a nose length, b mid-body length, c tail length,
d diameter, n nose index, theta tail half-angle:

* nose (0 <= s <= a):    r = d/2 * (1 - ((s - a)/a)^2)^(1/n)
* mid-body (a..a+b):     r = d/2
* tail (a+b .. a+b+c):   r = d/2 - (3d/(2c^2) - tan(theta)/c) (s-a-b)^2
                                 + (d/c^3 - tan(theta)/c^2) (s-a-b)^3
"""
from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

# The default vehicle's file (a vehicle is data: read from its TOML, never copied here), read
# directly when the simulator's loader cannot be imported (the repository installs whole, so
# the file is there with it).
DEFAULT_VEHICLE_FILE = Path(__file__).resolve().parents[1] / "simulator" / "vehicles" / "pirajuba.toml"


class GeometryError(ValueError):
    """The vehicle geometry cannot describe a hull (names the field)."""


# ---------------------------------------------------------------------------
# geometry
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Geometry:
    """The numbers the mesh needs, SI units, angles in radians.

    ``s`` below is the distance aft of the (truncated) hull's nose tip."""

    nose_length: float         # a
    mid_length: float          # b
    tail_length: float         # c
    diameter: float            # d
    nose_index: float          # n
    tail_angle: float          # theta, rad
    nose_offset: float
    tail_offset: float
    x_ref: float               # body origin (the CB) aft of the nose
    fin_count: int
    fin_layout: str
    fin_span: float
    fin_root_chord: float
    fin_tip_chord: float
    fin_sweep: float           # leading-edge sweep, rad
    fin_x_le: float
    fin_x_hinge: float         # fin shaft, aft of the nose
    fin_thickness: float
    prop_diameter: float
    prop_x: float

    @property
    def length(self) -> float:
        """L = a + b + c - nose_offset - tail_offset."""
        return self.nose_length + self.mid_length + self.tail_length - self.nose_offset - self.tail_offset

    # -- the Myring profile ---------------------------------------------------
    def radius(self, s) -> np.ndarray:
        """Hull radius (m) at ``s`` metres aft of the nose (Myring 1976)."""
        s = np.asarray(s, dtype=float)
        r = myring_radius(s + self.nose_offset, self.nose_length, self.mid_length, self.tail_length,
                          self.diameter, self.nose_index, self.tail_angle)
        return np.where((s < 0.0) | (s > self.length + 1e-12), 0.0, r)

    def fin_angles(self) -> np.ndarray:
        """Roll position of each fin, from the top (-z) towards starboard (+y)."""
        step = 2.0 * math.pi / self.fin_count
        off = 0.0 if self.fin_layout == "+" else 0.5 * step
        return off + step * np.arange(self.fin_count)

    def body_x(self, s):
        """Body-frame x (m, forward) of a station ``s`` aft of the nose."""
        return self.x_ref - np.asarray(s, dtype=float)


def myring_radius(xi, a: float, b: float, c: float, d: float, n: float, theta: float) -> np.ndarray:
    """Myring (1976) body of revolution: radius at ``xi`` aft of its nose tip."""
    xi = np.asarray(xi, dtype=float)
    r = np.full_like(xi, 0.5 * d)                       # mid-body: d/2
    nose = xi < a
    # nose: r = d/2 (1 - ((xi-a)/a)^2)^(1/n)
    r[nose] = 0.5 * d * np.clip(1.0 - ((xi[nose] - a) / a) ** 2, 0.0, 1.0) ** (1.0 / n)
    tail = xi > a + b
    # tail: r = d/2 - (3d/(2c^2) - tan(theta)/c) X^2 + (d/c^3 - tan(theta)/c^2) X^3, X = xi - a - b
    X = xi[tail] - a - b
    tt = math.tan(theta)
    r[tail] = 0.5 * d - (1.5 * d / c**2 - tt / c) * X**2 + (d / c**3 - tt / c**2) * X**3
    return np.where((xi < 0.0) | (xi > a + b + c), 0.0, np.maximum(r, 0.0))


def _num(table: Mapping, name: str, where: str, default: Any = None, lo: float | None = 0.0,
         lo_open: bool = True) -> float:
    v = table.get(name, default)
    if v is None:
        raise GeometryError(f"[{where}] {name}: missing")
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise GeometryError(f"[{where}] {name} = {v!r}: expected a number")
    v = float(v)
    if not math.isfinite(v) or (lo is not None and (v < lo or (lo_open and v == lo))):
        bound = "" if lo is None else (f" > {lo}" if lo_open else f" >= {lo}")
        raise GeometryError(f"[{where}] {name} = {v!r}: expected a finite number{bound}")
    return v


def _from_tables(hull: Mapping, fins: Mapping, prop: Mapping, x_ref: float | None = None,
                 x_hinge: float | None = None) -> Geometry:
    """Geometry from the vehicle TOML's [hull], [fins], [propeller] tables."""
    a = _num(hull, "nose_length", "hull")
    b = _num(hull, "mid_length", "hull", lo=0.0, lo_open=False)
    c = _num(hull, "tail_length", "hull")
    d = _num(hull, "diameter", "hull")
    n = _num(hull, "nose_index", "hull")
    theta = math.radians(_num(hull, "tail_angle_deg", "hull", lo=0.0, lo_open=False))
    if theta >= math.pi / 2:
        raise GeometryError(f"[hull] tail_angle_deg = {math.degrees(theta)!r}: expected 0 <= theta < 90")
    no = _num(hull, "nose_offset", "hull", 0.0, lo=0.0, lo_open=False)
    to = _num(hull, "tail_offset", "hull", 0.0, lo=0.0, lo_open=False)
    if no >= a or to >= c:
        raise GeometryError(f"[hull] nose_offset = {no!r} / tail_offset = {to!r}: must be shorter than the nose / tail")
    count = fins.get("count", 4)
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or not (1 <= count <= 8):
        raise GeometryError(f"[fins] count = {count!r}: expected an integer 1..8")
    layout = fins.get("layout", "+")
    if layout not in ("+", "x"):
        raise GeometryError(f"[fins] layout = {layout!r}: expected '+' or 'x'")
    span = _num(fins, "span", "fins")
    cr = _num(fins, "root_chord", "fins")
    ct = _num(fins, "tip_chord", "fins")
    sweep = math.radians(_num(fins, "sweep_deg", "fins", 0.0, lo=-60.0, lo_open=False))
    x_le = _num(fins, "x_le", "fins")
    L = a + b + c - no - to
    if x_le + cr > L + 1e-9:
        raise GeometryError(f"[fins] x_le + root_chord = {x_le + cr:.4g} m is aft of the hull's end ({L:.4g} m)")
    thick = max(0.004, _num(fins, "thickness_ratio", "fins", 0.12) * cr)
    pd = _num(prop, "diameter", "propeller")
    px = _num(prop, "x", "propeller", L)
    g = Geometry(a, b, c, d, n, theta, no, to, 0.0, int(count), layout, span, cr, ct, sweep, x_le, 0.0,
                 thick, pd, px)
    if x_ref is None:  # the hull's centre of volume (the CB, origin of the body axes)
        s = np.linspace(0.0, L, 4001)
        area = g.radius(s) ** 2
        x_ref = float(np.trapezoid(area * s, s) / np.trapezoid(area, s))
    if x_hinge is None:  # quarter chord of the mean aerodynamic chord
        lam = ct / cr
        mac = (2.0 / 3.0) * cr * (1 + lam + lam * lam) / (1 + lam)
        y_mac = span / 3.0 * (1 + 2 * lam) / (1 + lam)
        x_hinge = x_le + y_mac * math.tan(sweep) + 0.25 * mac
    return dataclasses.replace(g, x_ref=float(x_ref), fin_x_hinge=float(x_hinge))


def _tables_of(vehicle: Any) -> tuple[Mapping, Mapping, Mapping]:
    raw = vehicle if isinstance(vehicle, Mapping) else getattr(vehicle, "raw", None)
    if not isinstance(raw, Mapping):
        raise GeometryError(f"vehicle {type(vehicle).__name__}: has no [hull]/[fins]/[propeller] tables")
    out = []
    for name in ("hull", "fins", "propeller"):
        t = raw.get(name)
        if not isinstance(t, Mapping):
            raise GeometryError(f"vehicle: [{name}] table missing or not a table")
        out.append(t)
    return tuple(out)


def geometry_from(vehicle: Any = None) -> Geometry:
    """A :class:`Geometry` from a vehicle: ``None`` (the default vehicle,
    Pirajuba), a vehicle file path, a ``services.simulator.vehicle.Vehicle``
    or the TOML's dict.  The body origin is the simulator's: the centre of
    buoyancy (``[buoyancy] cb`` or the hull's centre of volume).

    Raises :class:`GeometryError` naming the table and field that is wrong."""
    if isinstance(vehicle, Geometry):
        return vehicle
    if vehicle is None or isinstance(vehicle, (str, os.PathLike)):
        try:
            from services.simulator.vehicle import VehicleError, load_vehicle
        except ImportError:
            path = DEFAULT_VEHICLE_FILE if vehicle is None else Path(vehicle)
            try:
                vehicle = tomllib.loads(path.read_text())
            except (OSError, tomllib.TOMLDecodeError) as e:
                raise GeometryError(f"{path}: cannot read the vehicle file ({e})") from None
            return geometry_from(vehicle)
        try:
            vehicle = load_vehicle(vehicle)
        except VehicleError as e:
            raise GeometryError(str(e)) from None
    hull, fins, prop = _tables_of(vehicle)
    x_ref = None
    buoy = getattr(vehicle, "buoyancy", None)
    if buoy is not None and getattr(buoy, "cb", None) is not None:
        x_ref = float(buoy.cb[0])
    elif isinstance(vehicle, Mapping):
        cb = (vehicle.get("buoyancy") or {}).get("cb")
        if cb is not None:
            try:
                x_ref = float(cb[0])
            except (TypeError, ValueError, IndexError):
                raise GeometryError(f"[buoyancy] cb = {cb!r}: expected [x, y, z] in m from the nose") from None
    return _from_tables(hull, fins, prop, x_ref=x_ref)


# ---------------------------------------------------------------------------
# meshes
# ---------------------------------------------------------------------------
@dataclass
class Part:
    """One closed triangle mesh in its own frame (m)."""

    name: str
    vertices: np.ndarray      # (N, 3) float32
    triangles: np.ndarray     # (M, 3) uint32, counter-clockwise seen from outside
    color: tuple[int, int, int, int]
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))  # frame origin in body coords
    axis: np.ndarray | None = None   # hinge / spin axis in body coords (unit), if any

    @property
    def normals(self) -> np.ndarray:
        """Per-vertex normals: area-weighted mean of the adjacent faces."""
        v = self.vertices.astype(np.float64)
        t = self.triangles
        fn = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
        n = np.zeros_like(v)
        for j in range(3):
            np.add.at(n, t[:, j], fn)
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        ln[ln == 0] = 1.0
        return (n / ln).astype(np.float32)

    def volume(self) -> float:
        """Signed enclosed volume (m^3); positive when the normals point out."""
        v = self.vertices.astype(np.float64)
        t = self.triangles
        return float(np.einsum("ij,ij->i", v[t[:, 0]], np.cross(v[t[:, 1]], v[t[:, 2]])).sum() / 6.0)

    def body_vertices(self) -> np.ndarray:
        """Vertices in body coordinates (undeflected)."""
        return self.vertices.astype(np.float64) + self.origin


def _stations(geom: Geometry, n_axial: int) -> np.ndarray:
    """Stations s (aft of the nose), dense at the nose, tail and section joints."""
    a, b, c, L = geom.nose_length, geom.mid_length, geom.tail_length, geom.length
    k_nose = max(8, int(n_axial * 0.35))
    k_tail = max(8, int(n_axial * 0.45))
    k_mid = max(2, n_axial - k_nose - k_tail)
    # cosine spacing clusters points where the curvature is high (the tips)
    u = np.linspace(0.0, 1.0, k_nose + 1)
    nose = a * (1.0 - np.cos(0.5 * math.pi * u))
    mid = a + b * np.linspace(0.0, 1.0, k_mid + 1)[1:]
    u = np.linspace(0.0, 1.0, k_tail + 1)[1:]
    tail = a + b + c * np.sin(0.5 * math.pi * u)
    s = np.concatenate([nose, mid, tail])
    s[-1] = L
    return s


def hull_mesh(geom: Geometry, n_axial: int = 80, n_circ: int = 36) -> Part:
    """The hull: Myring profile revolved about the body x axis, closed by a
    vertex at the nose and one at the tail tip (or an end cap if the profile
    does not close)."""
    s = _stations(geom, n_axial)
    r = geom.radius(s)
    phi = 2.0 * math.pi * np.arange(n_circ) / n_circ
    verts: list[np.ndarray] = []
    tris: list[tuple[int, int, int]] = []
    eps = 1e-9

    # a ring of radius r at s: y = r sin(phi), z = -r cos(phi) (phi from the top towards starboard)
    def ring(si, ri):
        x = np.full(n_circ, geom.body_x(si))
        return np.column_stack([x, ri * np.sin(phi), -ri * np.cos(phi)])

    rings: list[int] = []  # index of the first vertex of each ring
    # nose pole
    verts.append(np.array([[geom.body_x(s[0]), 0.0, 0.0]]))
    nose_pole = 0
    count = 1
    inner = [i for i in range(len(s)) if r[i] > eps]
    for i in inner:
        rings.append(count)
        verts.append(ring(s[i], r[i]))
        count += n_circ
    tail_pole = count
    verts.append(np.array([[geom.body_x(s[-1]), 0.0, 0.0]]))
    V = np.concatenate(verts).astype(np.float32)

    # Orientation: going aft is -x; with phi turning +y -> +z the ring runs
    # counter-clockwise seen from the nose (+x), so a face (i0, j0, j1) with
    # i aft of... is oriented below so the signed volume comes out positive.
    for k in range(n_circ):
        k1 = (k + 1) % n_circ
        tris.append((nose_pole, rings[0] + k1, rings[0] + k))
    for a_, b_ in zip(rings[:-1], rings[1:]):
        for k in range(n_circ):
            k1 = (k + 1) % n_circ
            tris.append((a_ + k, a_ + k1, b_ + k1))
            tris.append((a_ + k, b_ + k1, b_ + k))
    last = rings[-1]
    for k in range(n_circ):
        k1 = (k + 1) % n_circ
        tris.append((tail_pole, last + k, last + k1))
    T = np.asarray(tris, dtype=np.uint32)
    part = Part("hull", V, T, (232, 196, 40, 255))
    if part.volume() < 0:  # keep normals outward whatever the conventions above
        part.triangles = T[:, ::-1].copy()
    return part


def _box_from_corners(p: np.ndarray) -> np.ndarray:
    """Triangles of a hexahedron whose 8 corners are p[0:4] (one face) and
    p[4:8] (the opposite face, same order)."""
    f = [(0, 1, 2), (0, 2, 3), (4, 6, 5), (4, 7, 6)]
    for i in range(4):
        j = (i + 1) % 4
        f += [(i, 4 + i, 4 + j), (i, 4 + j, j)]
    return np.asarray(f, dtype=np.uint32)


def fin_meshes(geom: Geometry) -> list[Part]:
    """Each fin a thin closed plate in the plane of the body x axis and its
    outward direction e = (0, sin g, -cos g) (g: roll position, from the top
    towards starboard), in a frame at its shaft on the hull axis.

    ``Part.axis`` is the shaft axis such that a right-handed rotation by the
    fin angle delta_i deflects the fin as the simulator means it: positive
    delta turns the leading edge towards n = (0, cos g, sin g), the side on
    which the model's fin lift acts for positive delta (services/simulator/
    model.py, fin_efforts).  Rotating x about -e by +delta gives
    cos(delta) x + sin(delta) n, so the axis is -e (inward)."""
    parts = []
    cr, ct, span = geom.fin_root_chord, geom.fin_tip_chord, geom.fin_span
    s_le, s_te = geom.fin_x_le, geom.fin_x_le + cr
    # the root sits on the hull: start it just inside the smallest hull radius under the chord
    r_root = 0.97 * float(np.min(geom.radius(np.linspace(s_le, s_te, 9))))
    r_tip = float(geom.radius(np.array([s_le + 0.5 * cr]))[0]) + span
    tip_le = s_le + span * math.tan(geom.fin_sweep)   # leading-edge sweep
    tip_te = tip_le + ct
    h = 0.5 * geom.fin_thickness
    colors = [(220, 60, 40, 255), (40, 160, 60, 255), (220, 60, 40, 255), (40, 160, 60, 255)]
    hinge = np.array([float(geom.body_x(geom.fin_x_hinge)), 0.0, 0.0])
    for i, g in enumerate(geom.fin_angles()):
        e = np.array([0.0, math.sin(g), -math.cos(g)])   # outward, in the y-z plane
        nrm = np.array([0.0, math.cos(g), math.sin(g)])  # plate normal, n = x cross e
        planform = [(s_le, r_root), (s_te, r_root), (tip_te, r_tip), (tip_le, r_tip)]
        pts = []
        for side in (-h, +h):
            for s_, rr in planform:
                pts.append(np.array([float(geom.body_x(s_)), 0.0, 0.0]) + rr * e + side * nrm - hinge)
        V = np.asarray(pts, dtype=np.float32)
        part = Part(f"fin_{i + 1}", V, _box_from_corners(V), colors[i % len(colors)], origin=hinge.copy(),
                    axis=-e)
        if part.volume() < 0:
            part.triangles = part.triangles[:, ::-1].copy()
        parts.append(part)
    return parts


def propeller_mesh(geom: Geometry, n_circ: int = 36, thickness: float = 0.01) -> Part:
    """The propeller disc: a thin closed cylinder about the body x axis."""
    R = 0.5 * geom.prop_diameter
    phi = 2.0 * math.pi * np.arange(n_circ) / n_circ
    origin = np.array([geom.body_x(geom.prop_x), 0.0, 0.0])
    ring = np.column_stack([np.zeros(n_circ), R * np.sin(phi), -R * np.cos(phi)])
    fwd, aft = ring + [0.5 * thickness, 0, 0], ring - [0.5 * thickness, 0, 0]
    V = np.concatenate([[[0.5 * thickness, 0, 0]], fwd, aft, [[-0.5 * thickness, 0, 0]]]).astype(np.float32)
    c_f, f0, a0, c_a = 0, 1, 1 + n_circ, 1 + 2 * n_circ
    tris = []
    for k in range(n_circ):
        k1 = (k + 1) % n_circ
        tris.append((c_f, f0 + k, f0 + k1))
        tris.append((f0 + k, a0 + k, a0 + k1))
        tris.append((f0 + k, a0 + k1, f0 + k1))
        tris.append((c_a, a0 + k1, a0 + k))
    part = Part("propeller", V, np.asarray(tris, dtype=np.uint32), (60, 60, 70, 255), origin=origin,
                axis=np.array([1.0, 0.0, 0.0]))
    if part.volume() < 0:
        part.triangles = part.triangles[:, ::-1].copy()
    return part


def platform_mesh(size: float = 0.8, thickness: float = 0.05) -> Part:
    """The motion platform's top plate: a closed box ``size`` square, its top
    face at z = 0 (z down), in the platform's frame (x forward, y right)."""
    h = 0.5 * size
    top = [(h, -h), (h, h), (-h, h), (-h, -h)]
    V = np.asarray([(x, y, 0.0) for x, y in top] + [(x, y, thickness) for x, y in top], dtype=np.float32)
    part = Part("plate", V, _box_from_corners(V), (150, 150, 160, 255))
    if part.volume() < 0:
        part.triangles = part.triangles[:, ::-1].copy()
    return part


def vehicle_mesh(vehicle: Any = None, n_axial: int = 80, n_circ: int = 36) -> list[Part]:
    """All parts of the vehicle: hull, fins, propeller (see :func:`geometry_from`)."""
    geom = vehicle if isinstance(vehicle, Geometry) else geometry_from(vehicle)
    return [hull_mesh(geom, n_axial, n_circ), *fin_meshes(geom), propeller_mesh(geom, n_circ)]


def edge_use(triangles: np.ndarray) -> dict[tuple[int, int], int]:
    """Directed edge -> number of faces using it (closed and consistently
    oriented means every directed edge once and its reverse once)."""
    out: dict[tuple[int, int], int] = {}
    for a, b, c in np.asarray(triangles, dtype=np.int64):
        for e in ((a, b), (b, c), (c, a)):
            out[e] = out.get(e, 0) + 1
    return out


def is_closed_oriented(triangles: np.ndarray) -> bool:
    """True when each undirected edge is shared by exactly two faces that run
    it in opposite directions (a closed, consistently oriented surface)."""
    use = edge_use(triangles)
    return all(n == 1 and use.get((b, a), 0) == 1 for (a, b), n in use.items())
