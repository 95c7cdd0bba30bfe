"""The vehicle's triangle mesh (services/interface/mesh.py).

The Myring radius is computed here again from Myring (1976) directly, so a
slip in the mesh's profile shows up as a mismatch."""
from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from services.interface import mesh as M


def myring_ref(x, a, b, c, d, n, theta):
    """Myring (1976), written out once more for the test (scalar)."""
    if x < 0 or x > a + b + c:
        return 0.0
    if x < a:
        return 0.5 * d * max(0.0, 1.0 - ((x - a) / a) ** 2) ** (1.0 / n)
    if x <= a + b:
        return 0.5 * d
    s = x - a - b
    t = math.tan(theta)
    return max(0.0, 0.5 * d - (3 * d / (2 * c * c) - t / c) * s * s + (d / c**3 - t / c**2) * s**3)


@pytest.fixture(scope="module")
def geom():
    return M.geometry_from(None)


@pytest.fixture(scope="module")
def parts(geom):
    return M.vehicle_mesh(geom, n_axial=60, n_circ=24)


def test_every_part_is_closed_and_outward(parts):
    names = [p.name for p in parts]
    assert names == ["hull", "fin_1", "fin_2", "fin_3", "fin_4", "propeller"]
    for p in parts:
        assert p.vertices.dtype == np.float32 and p.vertices.shape[1] == 3
        assert p.triangles.max() < len(p.vertices)
        assert M.is_closed_oriented(p.triangles), p.name
        assert p.volume() > 0, f"{p.name}: normals point inwards"
        # no degenerate faces
        v = p.vertices.astype(float)
        t = p.triangles
        area = 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1)
        assert area.min() > 0, p.name
        # Euler characteristic of a sphere-like closed surface: V - E + F = 2
        E = len(M.edge_use(t)) // 2
        assert len(v) - E + len(t) == 2, p.name


def test_closedness_check_catches_a_hole_and_a_flip(parts):
    t = parts[0].triangles
    assert not M.is_closed_oriented(t[1:])            # a missing face is a hole
    flipped = t.copy()
    flipped[5] = flipped[5, ::-1]
    assert not M.is_closed_oriented(flipped)          # one face the wrong way round


def test_hull_follows_the_myring_profile(geom, parts):
    hull = parts[0]
    n_circ = 24
    v = hull.body_vertices()
    # nose at x_ref forward of the origin, tail at x_ref - L: length = L = 1.78 m (paper)
    assert v[:, 0].max() == pytest.approx(geom.x_ref, abs=1e-6)
    assert v[:, 0].max() - v[:, 0].min() == pytest.approx(1.78, abs=1e-5)
    r = np.hypot(v[:, 1], v[:, 2])
    assert r.max() == pytest.approx(0.234 / 2, abs=1e-6)        # d/2, paper: 0.234 m
    # vertex count: nose vertex + rings of n_circ + tail-centre vertex
    assert (len(v) - 2) % n_circ == 0
    rings = (len(v) - 2) // n_circ
    assert rings >= 50
    # every ring vertex on the profile: r(s) of Myring 1976 at s = x_ref - x (+ the nose offset)
    a, b, c, d, n = geom.nose_length, geom.mid_length, geom.tail_length, geom.diameter, geom.nose_index
    for vert, rv in zip(v[1:-1], r[1:-1]):
        s = geom.x_ref - vert[0]
        assert rv == pytest.approx(myring_ref(s + geom.nose_offset, a, b, c, d, n, geom.tail_angle), abs=2e-6)
    # the profile is monotone: rising over the nose, falling over the tail
    xs = np.unique(np.round(v[1:-1, 0], 9))[::-1]
    rs = np.array([r[1:-1][np.isclose(v[1:-1, 0], x)].max() for x in xs])
    k_top = int(np.argmax(rs))
    assert np.all(np.diff(rs[: k_top + 1]) >= -1e-9) and np.all(np.diff(rs[k_top:]) <= 1e-9)


def test_hull_volume_matches_the_simulators(geom, parts):
    # the volume enclosed by the mesh: the profile's integral, less the inscribed
    # polygon's deficit (24 sides: sin(2 pi/24) * 24 / (2 pi) = 0.98862)
    from services.simulator.geometry import hull_properties
    from services.simulator.vehicle import load_vehicle

    vol_sim = hull_properties(load_vehicle(None).hull).volume
    polygon = 24 * math.sin(2 * math.pi / 24) / (2 * math.pi)
    assert parts[0].volume() == pytest.approx(vol_sim * polygon, rel=5e-3)
    # and the body origin is the simulator's centre of buoyancy
    assert geom.x_ref == pytest.approx(hull_properties(load_vehicle(None).hull).x_cb, abs=1e-3)


def test_fins_plus_layout_and_size(geom, parts):
    fins = parts[1:5]
    # '+': fin 1 up (-z), fin 2 starboard (+y), fin 3 down (+z), fin 4 port (-y)
    expect = [(0, -1), (1, 0), (0, 1), (-1, 0)]
    for f, (ey, ez) in zip(fins, expect):
        v = f.body_vertices()
        r = np.hypot(v[:, 1], v[:, 2])
        tip = v[r > r.max() - 0.02].mean(axis=0)         # the tip's corners, both faces
        direction = tip[1:] / np.hypot(*tip[1:])
        assert direction == pytest.approx([ey, ez], abs=1e-9)
        s_mid = geom.fin_x_le + 0.5 * geom.fin_root_chord
        r_hull = float(geom.radius(np.array([s_mid]))[0])
        assert r.max() == pytest.approx(r_hull + geom.fin_span, abs=1e-3)   # exposed span from the hull
        assert r.min() < r_hull                                            # root inside the hull: no gap
        chord_at_root = np.ptp(v[r < r.min() + 1e-6, 0])
        assert chord_at_root == pytest.approx(geom.fin_root_chord, abs=1e-4)
        # the fins sit on the tail, ahead of its end
        assert v[:, 0].min() > geom.x_ref - geom.length - 1e-9


def test_fin_deflection_axis_matches_the_model(parts):
    """Positive delta turns the leading edge towards n = (0, cos g, sin g)."""
    for f, g in zip(parts[1:5], [0, math.pi / 2, math.pi, 3 * math.pi / 2]):
        a = f.axis / np.linalg.norm(f.axis)
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        d = math.radians(10)
        R = np.eye(3) + math.sin(d) * K + (1 - math.cos(d)) * K @ K
        x_dir = R @ np.array([1.0, 0.0, 0.0])       # the chord, forward
        n = np.array([0.0, math.cos(g), math.sin(g)])
        assert x_dir @ n == pytest.approx(math.sin(d), abs=1e-12)


def _pirajuba_tables() -> dict:
    """The shipped vehicle's TOML as a dict (the mesh reads the vehicle's data, not a copy)."""
    from services.simulator.vehicle import DEFAULT_VEHICLE

    return tomllib.loads(DEFAULT_VEHICLE.read_text())


def test_x_layout_turns_the_fins_by_45_degrees():
    raw = _pirajuba_tables()
    raw["fins"]["layout"] = "x"
    g = M.geometry_from(raw)
    f1 = M.fin_meshes(g)[0].body_vertices()
    r = np.hypot(f1[:, 1], f1[:, 2])
    tip = f1[r > r.max() - 0.02].mean(axis=0)           # the tip's corners, both faces
    assert math.degrees(math.atan2(tip[1], -tip[2])) == pytest.approx(45.0, abs=0.01)


def test_propeller_disc(geom, parts):
    p = parts[-1]
    v = p.body_vertices()
    assert np.hypot(v[:, 1], v[:, 2]).max() == pytest.approx(geom.prop_diameter / 2, abs=1e-6)
    assert v[:, 0].mean() == pytest.approx(geom.x_ref - geom.prop_x, abs=1e-6)


def test_geometry_from_the_toml_dict_equals_the_loaded_vehicle():
    from services.simulator.vehicle import DEFAULT_VEHICLE

    raw = tomllib.loads(DEFAULT_VEHICLE.read_text())
    assert M.geometry_from(raw) == M.geometry_from(None)
    assert M.DEFAULT_VEHICLE_FILE == DEFAULT_VEHICLE.resolve()     # the fallback reads that same file


@pytest.mark.parametrize("table,key,value,needle", [
    ("fins", "layout", "*", "[fins] layout"),
    ("fins", "span", -0.1, "[fins] span"),
    ("fins", "count", 2.5, "[fins] count"),
    ("hull", "diameter", "wide", "[hull] diameter"),
    ("hull", "tail_angle_deg", 95.0, "[hull] tail_angle_deg"),
    ("fins", "x_le", 1.75, "[fins] x_le + root_chord"),
    ("propeller", "diameter", float("nan"), "[propeller] diameter"),
])
def test_bad_geometry_names_the_field(table, key, value, needle):
    raw = _pirajuba_tables()
    raw[table][key] = value
    with pytest.raises(M.GeometryError) as e:
        M.geometry_from(raw)
    assert needle in str(e.value)


def test_missing_table_is_an_error():
    raw = _pirajuba_tables()
    del raw["fins"]
    with pytest.raises(M.GeometryError, match=r"\[fins\]"):
        M.geometry_from(raw)


def test_picture_shows_the_hull_and_fins(tmp_path):
    import matplotlib.image as mpimg

    from services.interface.render import render_png

    parts = M.vehicle_mesh(None, n_axial=30, n_circ=16)
    png = render_png(parts, tmp_path / "m.png", fin_deg=10.0, dpi=40)
    img = mpimg.imread(png)[..., :3]
    def share(rgb):
        return float(np.mean(np.all(np.abs(img - np.array(rgb) / 255.0) < 0.12, axis=-1)))
    assert share(parts[0].color[:3]) > 0.01          # the hull's yellow, shaded
    assert share(parts[1].color[:3]) > 0.001         # a red fin
    assert share(parts[2].color[:3]) > 0.001         # a green fin


def test_hil_dashboard_mesh_command(capsys):
    import json

    from services.cli import main

    assert main(["dashboard", "mesh", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["length"] == pytest.approx(1.78) and out["diameter"] == pytest.approx(0.234)
    assert [p["part"] for p in out["parts"]][:2] == ["hull", "fin_1"]
    assert all(p["closed"] for p in out["parts"])
    assert main(["dashboard", "mesh", "--vehicle", "/nonexistent.toml"]) == 2
