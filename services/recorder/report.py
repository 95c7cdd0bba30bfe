"""``hil report FILE.mcap --out DIR``: PNG figures of a recorded run.

Writes ``trajectory.png``, ``heading_rudder.png``, ``depth_elevator.png``,
``speed_rpm.png``, ``cpu.png`` and ``tet.png`` (figures of ``dashboards/report_plots.py``)
and ``summary.json`` (what was plotted: sample counts and ranges, so a reader
or a test can check the pictures against the numbers).
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import msgpack
import numpy as np

from protocols.schema import SampleError
from services.runtime.codec import validate

from .reading import Recording, missing_parts, recording_files
from .scan import NotMcap


def load_series(path: str | Path, notes: dict | None = None) -> tuple[dict, dict]:
    """topic suffix -> field -> numpy array (receive order), plus ``_rx`` (s since
    the first sample) and ``_gaps`` (the indices after which samples are missing by
    seq: a figure leaves those spans blank); and the recording's ``hil`` metadata.

    ``notes`` (a dict), when given, gets what the figures cannot show: ``gaps``
    (suffix -> samples missing by seq and the spans of sim time they leave empty),
    ``other_format`` (suffix -> the declared fields its samples lack: a recording
    of an older format, left out of the figures; ``other_format_samples``: how
    many), ``complete`` (False for an unfinished file, as a killed recorder leaves
    it) and ``missing_files`` (parts of a rotated series that are not there)."""
    from protocols import topics

    cols: dict[str, dict[str, list]] = {}
    t0 = None
    files = recording_files(path)
    md = Recording(files[0]).metadata().get("hil", {})
    other: dict[str, list[str]] = {}
    other_n: dict[str, int] = {}       # how many samples of each such topic were not drawn
    refused: dict[str, int] = {}       # samples the declaration refuses (forged, broken), by topic
    undecodable: dict[str, int] = {}   # samples that are not a msgpack map with a t, by topic
    rejected: dict[str, int] = {}      # samples the recorder marked rejected (of those above), by topic
    types: dict = {}
    complete = True
    problems: list[str] = []           # what reading an unfinished file left out (damaged chunks ...)
    for f in files:
        rec = Recording(f)
        complete = complete and rec.complete
        problems += [f"{f}: {w}" for w in rec.problems]
        for m in rec.messages():
            if m.encoding != "msgpack" or not m.topic.startswith("hil/"):
                continue
            if m.rejected:   # (the reasons below say why each is not drawn, as for an older recording)
                sfx = m.topic.split("/", 2)[2] if m.topic.count("/") >= 2 else m.topic
                rejected[sfx] = rejected.get(sfx, 0) + 1
            try:
                s = msgpack.unpackb(m.data, raw=False)
            except Exception:
                s = None
            if not isinstance(s, dict) or "t" not in s:
                # not a msgpack map with a t (garbage bytes, an empty sample): nothing to draw, but said
                suffix = m.topic.split("/", 2)[2] if m.topic.count("/") >= 2 else m.topic
                undecodable[suffix] = undecodable.get(suffix, 0) + 1
                continue
            if t0 is None:
                t0 = m.log_time
            suffix = m.topic.split("/", 2)[2]
            tp = types.get(suffix)
            if tp is None:
                tp = types[suffix] = topics.REGISTRY.for_key(m.topic) or False
            c = cols.get(suffix)
            lacks = [fd.name for fd in tp.fields if not fd.optional and fd.name not in s] if tp else []
            if lacks:
                # judged sample by sample: one stray sample does not hide the topic's valid ones,
                # and what is not drawn is counted
                other.setdefault(suffix, lacks)
                other_n[suffix] = other_n.get(suffix, 0) + 1
                continue
            if tp:
                try:
                    s = validate(tp, s)         # the declaration's kinds: a forged sample is not drawn
                except SampleError:
                    refused[suffix] = refused.get(suffix, 0) + 1
                    continue
                for fd in tp.fields:            # an optional field left out: no value (a fault's field)
                    if fd.name not in s:
                        s[fd.name] = math.nan if fd.kind == "float" else None
            if c is None:
                c = cols[suffix] = {k: [] for k in s}
                c["_rx"] = []
            if set(s) | {"_rx"} != set(c):
                refused[suffix] = refused.get(suffix, 0) + 1
                continue        # a sample with other fields than the first: not mixed into the columns
            for k, v in s.items():
                c[k].append(v)
            c["_rx"].append((m.log_time - t0) / 1e9)
    out = {}
    gaps: dict[str, dict] = {}
    for suffix, c in cols.items():
        d = {}
        for k, v in c.items():
            try:
                d[k] = np.asarray(v, dtype=float) if not (v and isinstance(v[0], str)) else np.asarray(v, dtype=object)
            except (TypeError, ValueError):
                d[k] = np.asarray(v, dtype=object)
        seq = d.get("seq")
        after = np.array([], dtype=int)
        if seq is not None and seq.dtype != object and seq.size > 1:
            step = np.diff(seq)
            after = np.flatnonzero(step > 1)
            if after.size:
                t = d["t"]
                gaps[suffix] = {"missing": int(np.sum(step[after] - 1)),
                                "spans_t": [[float(t[i]), float(t[i + 1])] for i in after[:20]]}
        d["_gaps"] = after
        out[suffix] = d
    if notes is not None:
        notes.update(gaps=gaps, other_format=other, other_format_samples=other_n, complete=complete,
                     refused=refused, undecodable=undecodable, rejected=rejected,
                     missing_files=[str(f) for f in missing_parts(files)], problems=problems)
    return out, md


def _rng(a) -> list[float] | None:
    a = np.asarray(a, float)
    return [float(np.nanmin(a)), float(np.nanmax(a))] if a.size else None


def make_report(path: str | Path, out: str | Path, dpi: int = 120) -> dict:
    from dashboards import report_plots as rp

    notes: dict = {}
    series, md = load_series(path, notes)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sub = f"{Path(path).name}  ·  vehicle {md.get('vehicle', '?')}"
    if md.get("scenario"):
        sub += f"  ·  scenario {Path(md['scenario']).name}"
    if md.get("started_utc"):
        sub += f"  ·  {md['started_utc']}"
    files = {}
    for name, fn in rp.FIGURES.items():
        if name == "cpu":            # (Eq. 10 is CPU use in realtime, a budget share in lockstep)
            fig = fn(series, None, clock=md.get("clock"))
        else:
            fig = fn(series, None if name == "tet" else sub)
        p = out / f"{name}.png"
        fig.savefig(p, dpi=dpi)
        rp.plt.close(fig)
        files[name] = str(p)
    st = series.get("simulator/state", {})
    summary = {"file": str(path), "figures": files, "metadata": {k: v for k, v in md.items() if k != "config"},
               "topics": {k: int(len(v["_rx"])) for k, v in series.items()},
               "complete": notes["complete"], "missing_files": notes["missing_files"],
               "problems": notes["problems"], "gaps": notes["gaps"],
               "other_format": notes["other_format"], "other_format_samples": notes["other_format_samples"],
               "refused": notes["refused"], "undecodable": notes["undecodable"],
               "rejected_by_recorder": notes["rejected"]}
    if st:
        summary["state"] = {
            "samples": int(len(st["t"])), "t": _rng(st["t"]),
            "north_m": _rng(st["x"]), "east_m": _rng(st["y"]), "depth_m": _rng(st["z"]),
            "heading_deg": _rng(rp.heading_deg(st["psi"])), "rudder_deg": _rng(np.degrees(st["delta_r"])),
            "elevator_deg": _rng(np.degrees(st["delta_e"])), "speed_m_s": _rng(st["speed"]),
            "rpm": _rng(60.0 * st["prop_rps"]),
        }
    summary["cpu_pct"] = rp.cpu_summary(series)   # (health published while holding after the run left out)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def report_notes(summary: dict) -> list[str]:
    """What a reader of the figures must know: an unfinished file, samples missing by
    seq (blank spans in the figures), topics of another format (not drawn)."""
    out = []
    if not summary.get("complete", True):
        out.append(f"{summary['file']} is unfinished (no footer: the recorder was killed, or its disk filled); "
                   "the figures show what it holds")
    for k, g in summary.get("gaps", {}).items():
        spans = ", ".join(f"t={a:.2f}-{b:.2f} s" for a, b in g["spans_t"][:3])
        more = f" and {len(g['spans_t']) - 3} more" if len(g["spans_t"]) > 3 else ""
        out.append(f"{k}: {g['missing']} samples missing by seq ({spans}{more}): left blank in the figures")
    for k, n in summary.get("refused", {}).items():
        out.append(f"{k}: {n} samples its declaration refuses (forged or broken), or with other fields than "
                   "the first: not drawn")
    for k, n in summary.get("undecodable", {}).items():
        out.append(f"{k}: {n} samples are not a msgpack map with a t (garbage or empty): not drawn")
    rej = summary.get("rejected_by_recorder") or {}
    if rej:
        out.append(f"{sum(rej.values())} samples the recorder marked rejected (they do not validate against their "
                   "topic's declaration; " + ", ".join(f"{k} {n}" for k, n in sorted(rej.items())[:6])
                   + "): among those above")
    for w in summary.get("problems", []):
        out.append(f"{w} (the figures show the rest)")
    for gone in summary.get("missing_files", []):
        out.append(f"{gone} is missing from the rotated series: its samples are not in the figures")
    for k, lacks in summary.get("other_format", {}).items():
        n = summary.get("other_format_samples", {}).get(k)
        drawn = summary.get("topics", {}).get(k, 0)
        what = f"{', '.join(lacks[:6])}{' ...' if len(lacks) > 6 else ''}"
        if drawn and n:     # a few odd samples among valid ones (forged, or another tool's)
            out.append(f"{k}: {n} of its samples lack {what} (another format, or forged): not drawn; "
                       f"its other {drawn} are")
        else:
            out.append(f"{k}: its samples lack {what} (a recording of another format): not drawn")
    return out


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
    for line in report_notes(s):
        print(f"hil report: note: {line}", file=sys.stderr)
    print(f"  {'summary':<15} {Path(args.out) / 'summary.json'}  (what was plotted: counts and ranges)")
    print(f"report of {src} in {time.perf_counter() - t0:.1f} s -> {args.out}")
    return 0
