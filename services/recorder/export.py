"""``hil export FILE.mcap --rrd OUT.rrd``: a recording as a Rerun recording.

The msgpack channels are decoded and drawn by the live dashboard's own
:class:`services.interface.dashboard.Dashboard` (vehicle mesh and pose,
fins, trajectory, time histories, health of every role) under the
blueprint of ``dashboards/blueprint.py``, on the ``sim_time`` timeline, so a
recording opens in Rerun exactly as the live view looked.  The vehicle drawn
is the one attached to the recording (its TOML), else Pirajuba.
``--all-fields`` also logs every numeric field of every topic as a time
series under ``recording/{role}/{topic}/{field}`` (SI units, as on the bus).

A sample that does not decode or does not match its declaration is skipped
and counted (the export never stops on one).
"""
from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import msgpack
import numpy as np

from .reading import Recording, missing_parts, recording_files
from .scan import NotMcap


def _vehicle_of(rec: Recording):
    for name, mt, data in rec.attachments():
        if name.endswith(".toml"):
            try:
                return tomllib.loads(data.decode())
            except (UnicodeDecodeError, tomllib.TOMLDecodeError):
                return None
    return None


def export_rrd(path: str | Path, out: str | Path, *, all_fields: bool = False, flush_every: int = 20000) -> dict:
    import rerun as rr

    from services.interface.dashboard import Dashboard

    files = recording_files(path)
    first = Recording(files[0])
    md = first.metadata().get("hil", {})
    vehicle = _vehicle_of(first)
    rec = rr.RecordingStream("hil_interface", recording_id=f"{Path(path).stem}")
    rec.save(str(out))
    try:
        dash = Dashboard(rec, vehicle=vehicle, max_rate=None)
    except Exception:
        dash = Dashboard(rec, vehicle=None, max_rate=None)    # an attached vehicle the mesh code cannot draw
    dash.send_blueprint(None)
    n = bad = 0
    fields: dict[str, tuple[list, list]] = {}
    unfinished, problems = [], []
    for f in files:
        part = Recording(f)
        if not part.complete:
            unfinished.append(str(f))
        problems += [f"{f}: {w}" for w in part.problems]
        for m in part.messages():
            if m.encoding != "msgpack":
                continue
            if m.rejected:                  # the recorder found it does not validate: counted, not drawn
                bad += 1
                continue
            try:
                s = msgpack.unpackb(m.data, raw=False)
            except Exception:
                bad += 1
                continue
            if not isinstance(s, dict):
                bad += 1
                continue
            if dash.log_sample(m.topic, s):
                n += 1
            if all_fields and isinstance(s.get("t"), (int, float)):
                parts = m.topic.split("/", 2)
                suffix = parts[2] if len(parts) == 3 else m.topic
                for k, v in s.items():
                    if k in ("t", "seq") or isinstance(v, bool) or not isinstance(v, (int, float)):
                        continue
                    ts, vs = fields.setdefault(f"recording/{suffix}/{k}", ([], []))
                    ts.append(float(s["t"]))
                    vs.append(float(v))
            if (n + 1) % flush_every == 0:
                dash.flush()
    from dashboards.blueprint import TIMELINE

    for p, (ts, vs) in fields.items():
        rec.send_columns(p, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(ts))],
                         columns=rr.Scalars.columns(scalars=np.asarray(vs)))
    if md:
        rec.log("recording/metadata", rr.TextDocument(
            "\n".join(f"{k}: {v}" for k, v in md.items() if k != "config")), static=True)
    dash.close()
    rec.flush()
    try:
        rec.disconnect()
    except Exception:
        pass
    st = dash.stats
    return {"drawn": st.samples, "rejected": st.rejected + bad, "ignored": st.ignored,
            "rows": st.rows, "fields": len(fields), "out": str(out),
            "unfinished": unfinished, "problems": problems,
            "missing_parts": [str(x) for x in missing_parts(files)]}


def cmd_export(args) -> int:
    src = Path(args.file)
    if not src.is_file():
        print(f"hil export: {src}: no such file", file=sys.stderr)
        return 2
    if args.rrd is not None:
        out = Path(args.rrd)
        if out.is_dir():
            print(f"hil export: --rrd {out}: is a folder; give a file, e.g. {out / (src.stem + '.rrd')}",
                  file=sys.stderr)
            return 2
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            print(f"hil export: --rrd {out}: cannot make its folder ({e.strerror or e})", file=sys.stderr)
            return 2
    try:
        r = export_rrd(src, args.rrd, all_fields=args.all_fields)
    except NotMcap as e:
        print(f"hil export: {e}", file=sys.stderr)
        return 2
    except (OSError, RuntimeError) as e:       # (rerun's file sink raises RuntimeError)
        print(f"hil export: cannot write {args.rrd or 'the .rrd'}: {e}", file=sys.stderr)
        return 1
    for f in r["unfinished"]:
        print(f"hil export: {f} is unfinished (no footer: its recorder was killed or its disk filled): exported "
              "the samples of its complete chunks; `hil recording recover` makes it a valid file", file=sys.stderr)
    for w in r["problems"]:
        print(f"hil export: {w}", file=sys.stderr)
    for f in r["missing_parts"]:
        print(f"hil export: {f} is missing from the rotated series: its samples are not exported", file=sys.stderr)
    print(f"exported {r['drawn']} samples ({r['rejected']} rejected, {r['ignored']} not drawn) -> {r['out']}")
    return 0
