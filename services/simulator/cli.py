"""``hil vehicle ...``, ``hil maneuver ...`` and ``hil bench dynamics``."""
from __future__ import annotations

import json
import math
import sys


def _load_model(path):
    from .model import VehicleModel
    from .vehicle import VehicleError, load_vehicle

    try:
        v = load_vehicle(path)
    except VehicleError as e:
        print(f"hil: {e}", file=sys.stderr)
        return None
    return VehicleModel(v)


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(e) for e in v) + "]"
    return str(v)


def cmd_coefficients(args) -> int:
    from .coefficients import report

    if not (0 < args.speed <= 5):
        print(f"hil vehicle coefficients: --speed {args.speed}: expected 0 < speed <= 5 m/s", file=sys.stderr)
        return 2
    model = _load_model(args.file)
    if model is None:
        return 2
    rep = report(model, args.speed)
    if args.json:
        print(json.dumps(rep, indent=2))
        return 0
    print(f"vehicle {rep['vehicle']} at {args.speed} m/s  (S_ref {rep['reference']['S_ref_m2']:.4g} m^2, "
          f"L_ref {rep['reference']['L_ref_m']:.3f} m, rho {rep['reference']['rho_kg_m3']} kg/m^3)")
    for sec in ("hull", "mass", "fins", "propeller"):
        print(f"\n[{sec}]")
        for k, v in rep[sec].items():
            print(f"  {k:22s} {_fmt(v)}")
    print("\n[coefficients]  (Prestero 2001 notation, SI)")
    items = list(rep["coefficients"].items())
    for i in range(0, len(items), 3):
        print("  " + "".join(f"{k:8s} {v:>11.4g}    " for k, v in items[i:i + 3]))
    return 0


def cmd_check(args) -> int:
    model = _load_model(args.file)
    if model is None:
        return 2
    v = model.vehicle
    print(f"{v.source}: ok - {v.name}, L = {v.hull.length:.3f} m, m = {v.mass.mass} kg, "
          f"{v.fins.count} fins ('{v.fins.layout}')")
    trim = trim_note(model)
    if trim:
        print(f"{v.source}: note: {trim}")
    return 0


TRIM_NOTE = 0.05   # |m - rho V| / rho V beyond which `hil vehicle check` says how far off neutral it is


def trim_note(model) -> str | None:
    """A word on a vehicle far from neutral buoyancy (None when within TRIM_NOTE): its
    depth control has that much weight or lift to carry, and a maneuver may not hold depth."""
    d = model.d
    displaced = d.rho * d.volume
    off = (model.vehicle.mass.mass - displaced) / displaced
    if abs(off) <= TRIM_NOTE:
        return None
    return (f"{abs(off) * 100:.0f} % {'heavier' if off > 0 else 'lighter'} than the {displaced:.1f} kg of water "
            f"it displaces ({model.vehicle.mass.mass - displaced:+.1f} kg): AUVs are trimmed within a few "
            f"per cent; turning circles and zig-zags may not hold depth")


def plot_path(arg: str, tool: str) -> str:
    """Where --plot ARG writes: a folder (existing, or ARG ending in '/') gets TOOL.png
    inside; a name without an extension gets .png (as matplotlib would add it), so
    that the path printed is the file written."""
    from pathlib import Path

    p = Path(arg)
    if arg.endswith("/") or p.is_dir():
        return str(p / f"{tool}.png")
    return str(p.with_suffix(".png")) if not p.suffix else str(p)


def _plot(fn, runs, path, title) -> bool:
    """Draw a maneuver plot into `path` (its folder made); False, with one line naming the
    file, when it cannot be written."""
    from pathlib import Path
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fn(runs, path, title=title)
    except OSError as e:
        print(f"hil maneuver: --plot {path}: cannot write it ({e.strerror or e})", file=sys.stderr)
        return False
    return True


def _speed_error(tool: str, speed: float, vehicle_file, name: str) -> str | None:
    """An approach speed the vehicle cannot reach, or None.  Above its speed at full
    power the propeller saturates and the maneuver runs slower than it says (a
    5 m/s turning circle of a 3 m/s vehicle read as a 47 % speed loss).  The bound is
    the steady speed itself (``Envelope.top_speed``), not the scenarios' bound rounded
    up to 0.1 m/s, and is said to the 0.1 mm/s below it: that figure is accepted."""
    if not 0 < speed <= 5:
        return f"hil maneuver {tool}: --speed {speed}: expected 0 < speed <= 5 m/s"
    from services.base.scenario import Envelope, ScenarioError
    try:
        env = Envelope.of(vehicle_file)
    except ScenarioError:
        return None                       # (the model's own load names a broken file)
    top = min(env.top_speed, env.speed_ahead)
    if speed > top:
        return (f"hil maneuver {tool}: --speed {speed:g}: above what {name} reaches at full power "
                f"(its steady speed, {math.floor(top * 1e4) / 1e4:.4f} m/s)")
    return None


def _fin_limit_deg(model) -> float:
    """The fins' stop in degrees as the file types it (max_angle_deg): the radians stored
    round-trip to 29.999999999999996 for 30, which refused a full rudder of 30 deg."""
    return round(math.degrees(model.vehicle.fins.max_angle), 9)


def _substeps(tool: str, model) -> int | None:
    """RK4 steps per 0.01 s control tick for this vehicle (maneuvers.substeps_for); one line
    on stderr when finer than 0.01 s, and None (with the error said) when the vehicle's
    step rate cannot be found."""
    from .maneuvers import TICK, step_rate_of, substeps_for
    from .step_rate import ACCURACY
    from .vehicle import VehicleError

    try:
        n = substeps_for(model)
    except VehicleError as e:
        print(f"hil maneuver {tool}: {e}", file=sys.stderr)
        return None
    if n > 1:
        sr = step_rate_of(model)
        print(f"hil maneuver {tool}: {model.vehicle.source}: integrating at dt = {TICK / n:.3g} s "
              f"({n} RK4 steps per {TICK:g} s control tick), not {TICK:g} s: {sr.mode} need "
              f"{sr.accurate_hz:.0f} Hz (lowest stable rate {sr.rate_hz:.1f} Hz, "
              f"{ACCURACY:g} x the linear bound {1.0 / sr.h_max:.1f} Hz for accuracy)", file=sys.stderr)
    return n


def _run(tool: str, model, option: str, value: float, fn, *a, **kw):
    """fn(*a, **kw), or None with one line naming the vehicle file, the option and its
    value and what happened (a metric that cannot be measured, a diverged model)."""
    from .maneuver_metrics import ManeuverError

    try:
        return fn(*a, **kw)
    except ManeuverError as e:
        print(f"hil maneuver {tool}: {model.vehicle.source}: {option} {value:g}: no result: {e}", file=sys.stderr)
        return None


def _progress(i, n, what):
    if sys.stderr.isatty():
        print(f"\r{what} {i}/{n}", end="" if i < n else "\n", file=sys.stderr, flush=True)


def turning_run(rudder_deg: float, m: dict, s: dict) -> dict:
    """One run of the turning plot (dashboards.maneuver_plots.plot_turning): its legend
    names the side and the steady diameter (``diameter_m``, the fitted circle's) as such,
    beside the table's tactical one; no metrics go with it (run_turning has no circle
    centre to draw, and the plot's own label would say a bare "D")."""
    label = f"rudder {rudder_deg:g} deg, {m['direction']}"
    if m.get("diameter_m") is not None:
        label += f"  (steady D = {m['diameter_m']:.1f} m)"
    return dict(t=s["t"], north=s["north"], east=s["east"], psi=s["psi"], rudder=s["rudder"], label=label)


def cmd_turning(args) -> int:
    from .maneuvers import run_turning

    model = _load_model(args.vehicle)
    if model is None:
        return 2
    lim = _fin_limit_deg(model)
    bad = [r for r in args.rudder if not (0 < abs(r) <= lim)]
    if bad:
        print(f"hil maneuver turning: --rudder {bad[0]}: expected a non-zero angle within the fins' "
              f"+-{lim:g} deg", file=sys.stderr)
        return 2
    err = _speed_error("turning", args.speed, args.vehicle, model.vehicle.name)
    if err:
        print(err, file=sys.stderr)
        return 2
    substeps = _substeps("turning", model)
    if substeps is None:
        return 2
    results, runs = [], []
    for i, r in enumerate(args.rudder):
        _progress(i, len(args.rudder), "turning")
        out = _run("turning", model, "--rudder", r, run_turning, model, r, args.speed, substeps=substeps)
        if out is None:
            return 1
        m, s = out
        results.append(m)
        runs.append(turning_run(r, m, s))
    _progress(len(args.rudder), len(args.rudder), "turning")
    if args.plot:
        from dashboards.maneuver_plots import plot_turning

        args.plot = plot_path(args.plot, "turning")

        if not _plot(plot_turning, runs, args.plot, f"{model.vehicle.name}: turning circles at {args.speed:g} m/s"):
            return 1
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        print(f"{'rudder':>7} {'side':>9} {'radius':>7} {'diameter':>9} {'tactical':>9} {'advance':>8} "
              f"{'transfer':>9} {'speed':>6}")
        print(f"{'deg':>7} {'':>9} {'m':>7} {'m':>9} {'m':>9} {'m':>8} {'m':>9} {'m/s':>6}")
        for m in results:
            print(f"{m['rudder_deg']:7.1f} {m['direction']:>9} {_fmt(m['radius_m']):>7} {_fmt(m['diameter_m']):>9} "
                  f"{_fmt(m['tactical_diameter_m']):>9} {_fmt(m['advance_m']):>8} {_fmt(m['transfer_m']):>9} "
                  f"{_fmt(m['speed_mps']):>6}")
        for m in results:
            if m["radius_m"] is None:
                dz = m.get("max_depth_change_m")
                print(f"rudder {m['rudder_deg']:g} deg: no steady circle (-)"
                      + (f"; the depth changed by up to {dz:.1f} m on the way" if dz is not None else ""))
        trim = trim_note(model)
        if trim and any(m["radius_m"] is None for m in results):
            print(f"note: {trim}")
        if args.plot:
            print(f"plot: {args.plot}")
    return 0


def cmd_zigzag(args) -> int:
    from .maneuvers import run_zigzag

    model = _load_model(args.vehicle)
    if model is None:
        return 2
    lim = _fin_limit_deg(model)
    for a in args.angle:
        if not 0 < a <= lim:
            print(f"hil maneuver zigzag: --angle {a}: expected 0 < angle <= {lim:g} deg", file=sys.stderr)
            return 2
    err = _speed_error("zigzag", args.speed, args.vehicle, model.vehicle.name)
    if err:
        print(err, file=sys.stderr)
        return 2
    if args.switch is not None and not 0 < args.switch < 90:
        print(f"hil maneuver zigzag: --switch {args.switch}: expected 0 < switch < 90 deg", file=sys.stderr)
        return 2
    substeps = _substeps("zigzag", model)
    if substeps is None:
        return 2
    results, runs = [], []
    for i, a in enumerate(args.angle):
        _progress(i, len(args.angle), "zig-zag")
        out = _run("zigzag", model, "--angle", a, run_zigzag, model, a, args.switch, args.speed, substeps=substeps)
        if out is None:
            return 1
        m, s = out
        results.append(m)
        runs.append(dict(t=s["t"], psi=s["psi"], rudder=s["rudder"], label=f"{a:g}/{m['switch_deg']:g}",
                         switch=math.radians(m["switch_deg"]), metrics=m))
    _progress(len(args.angle), len(args.angle), "zig-zag")
    if args.plot:
        from dashboards.maneuver_plots import plot_zigzag

        args.plot = plot_path(args.plot, "zigzag")

        if not _plot(plot_zigzag, runs, args.plot, f"{model.vehicle.name}: zig-zag at {args.speed:g} m/s"):
            return 1
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for m in results:
            ov = ", ".join(f"{o:.1f}" for o in (m["overshoot_deg"] or []))
            print(f"zig-zag {m['angle_deg']:g}/{m['switch_deg']:g}: overshoots [{ov}] deg, "
                  f"period {_fmt(m['period_s'])} s")
        trim = trim_note(model)
        if trim and any(not m["overshoot_deg"] for m in results):
            print(f"note: no overshoot measured; {trim}")
        if args.plot:
            print(f"plot: {args.plot}")
    return 0


def cmd_bench_dynamics(args) -> int:
    from benchmarks.bench_dynamics import run

    res = run(hours=args.hours)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res.items():
            print(f"{k:28s} {_fmt(v)}")
    return 0


def add_commands(sub, bench):
    p = sub.add_parser("vehicle", help="vehicle files: check, coefficients")
    vs = p.add_subparsers(dest="vehicle_cmd", metavar="ACTION")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
    c = vs.add_parser("coefficients", help="hydrodynamic coefficients estimated from the geometry")
    c.add_argument("file", nargs="?", default=None, help="vehicle TOML (default: Pirajuba)")
    c.add_argument("--speed", type=float, default=1.0, help="straight-run speed for the quasi-linear terms, m/s")
    c.add_argument("--json", action="store_true")
    c.set_defaults(func=cmd_coefficients)
    c = vs.add_parser("check", help="validate a vehicle file")
    c.add_argument("file")
    c.set_defaults(func=cmd_check)

    p = sub.add_parser("maneuver", help="turning circle and zig-zag, in-process")
    ms = p.add_subparsers(dest="maneuver_cmd", metavar="MANEUVER")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
    t = ms.add_parser("turning", help="turning circles (IMO metrics)")
    t.add_argument("--rudder", type=float, nargs="+", default=[5, 10, 15, 20], metavar="DEG")
    t.add_argument("--speed", type=float, default=1.0, help="approach speed, m/s")
    t.add_argument("--vehicle", default=None, help="vehicle TOML (default: Pirajuba)")
    t.add_argument("--json", action="store_true")
    t.add_argument("--plot", metavar="FILE.png")
    t.set_defaults(func=cmd_turning)
    z = ms.add_parser("zigzag", help="zig-zag (IMO Z-test)")
    z.add_argument("--angle", type=float, nargs="+", default=[10.0], metavar="DEG")
    z.add_argument("--switch", type=float, default=None, metavar="DEG", help="heading switch angle (default: = angle)")
    z.add_argument("--speed", type=float, default=1.0)
    z.add_argument("--vehicle", default=None)
    z.add_argument("--json", action="store_true")
    z.add_argument("--plot", metavar="FILE.png")
    z.set_defaults(func=cmd_zigzag)

    b = bench.add_parser("dynamics", help="microseconds per RK4 step and the real-time factor of a 1 h run at 100 Hz")
    b.add_argument("--json", action="store_true")
    b.add_argument("--hours", type=float, default=1.0)
    b.set_defaults(func=cmd_bench_dynamics)
