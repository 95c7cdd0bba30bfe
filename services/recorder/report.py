"""``hil report FILE.mcap --out DIR``: PNG figures of a recorded run.

Writes ``trajectory.png``, ``heading_rudder.png``, ``depth_elevator.png``,
``speed_rpm.png`` and ``cpu.png`` (figures of ``dashboards/report_plots.py``)
and ``summary.json`` (what was plotted: sample counts and ranges, so a reader
or a test can check the pictures against the numbers).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import msgpack
import numpy as np

from .reading import Recording, recording_files
from .scan import NotMcap


def load_series(path: str | Path) -> tuple[dict, dict]:
    """topic suffix -> field -> numpy array (receive order), plus ``_rx`` (s since
    the first sample); and the recording's ``hil`` metadata."""
    cols: dict[str, dict[str, list]] = {}
    t0 = None
    files = recording_files(path)
    md = Recording(files[0]).metadata().get("hil", {})
    for f in files:
        for m in Recording(f).messages():
            if m.encoding != "msgpack" or not m.topic.startswith("hil/"):
                continue
            try:
                s = msgpack.unpackb(m.data, raw=False)
            except Exception:
                continue
            if not isinstance(s, dict) or "t" not in s:
                continue
            if t0 is None:
                t0 = m.log_time
            suffix = m.topic.split("/", 2)[2]
            c = cols.get(suffix)
            if c is None:
                c = cols[suffix] = {k: [] for k in s}
                c["_rx"] = []
            if set(s) | {"_rx"} != set(c):
                continue        # a sample with other fields than the first: not mixed into the columns
            for k, v in s.items():
                c[k].append(v)
            c["_rx"].append((m.log_time - t0) / 1e9)
    out = {}
    for suffix, c in cols.items():
        d = {}
        for k, v in c.items():
            try:
                d[k] = np.asarray(v, dtype=float) if not (v and isinstance(v[0], str)) else np.asarray(v, dtype=object)
            except (TypeError, ValueError):
                d[k] = np.asarray(v, dtype=object)
        out[suffix] = d
    return out, md


def _rng(a) -> list[float] | None:
    a = np.asarray(a, float)
    return [float(np.nanmin(a)), float(np.nanmax(a))] if a.size else None


def make_report(path: str | Path, out: str | Path, dpi: int = 120) -> dict:
    from dashboards import report_plots as rp

    series, md = load_series(path)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sub = f"{Path(path).name}  ·  vehicle {md.get('vehicle', '?')}"
    if md.get("scenario"):
        sub += f"  ·  scenario {Path(md['scenario']).name}"
    if md.get("started_utc"):
        sub += f"  ·  {md['started_utc']}"
    files = {}
    for name, fn in rp.FIGURES.items():
        fig = fn(series, None if name == "cpu" else sub)
        p = out / f"{name}.png"
        fig.savefig(p, dpi=dpi)
        rp.plt.close(fig)
        files[name] = str(p)
    st = series.get("simulator/state", {})
    summary = {"file": str(path), "figures": files, "metadata": {k: v for k, v in md.items() if k != "config"},
               "topics": {k: int(len(v["_rx"])) for k, v in series.items()}}
    if st:
        summary["state"] = {
            "samples": int(len(st["t"])), "t": _rng(st["t"]),
            "north_m": _rng(st["x"]), "east_m": _rng(st["y"]), "depth_m": _rng(st["z"]),
            "heading_deg": _rng(rp.heading_deg(st["psi"])), "rudder_deg": _rng(np.degrees(st["delta_r"])),
            "elevator_deg": _rng(np.degrees(st["delta_e"])), "speed_m_s": _rng(st["speed"]),
            "rpm": _rng(60.0 * st["prop_rps"]),
        }
    summary["cpu_pct"] = {k.split("/")[0]: {"mean": float(100 * np.mean(v["cpu"])), "max": float(100 * np.max(v["cpu"])),
                                            "samples": int(len(v["cpu"]))}
                          for k, v in series.items() if k.endswith("/health") and len(v.get("cpu", []))}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def cmd_report(args) -> int:
    src = Path(args.file)
    if not src.is_file():
        print(f"hil report: {src}: no such file", file=sys.stderr)
        return 2
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"hil report: --out {out}: is a file; --out takes a folder for the figures", file=sys.stderr)
        return 2
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"hil report: --out {out}: cannot make the folder ({e.strerror or e})", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        s = make_report(src, args.out, dpi=args.dpi)
    except NotMcap as e:
        print(f"hil report: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"hil report: cannot write the figures into {out}: {e.strerror or e}", file=sys.stderr)
        return 1
    for name, p in s["figures"].items():
        print(f"  {name:<15} {p}")
    print(f"  {'summary':<15} {Path(args.out) / 'summary.json'}  (what was plotted: counts and ranges)")
    print(f"report of {src} in {time.perf_counter() - t0:.1f} s -> {args.out}")
    return 0
