"""``hil recording info FILE``: duration, channels, message counts and seq gaps."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from .reading import Recording, missing_parts, recording_files
from .scan import NotMcap
from .writer import is_clock_key, sample_header


def info(path: str | Path) -> dict:
    """Summary of one recording (works on unfinished files too).

    ``late_start``: registry channels whose first sample is not seq 0, as (topic,
    first seq): that many samples were published before the recording began.

    Per channel: message count, seq range, ``gaps`` = samples missing between
    consecutive seq numbers (in receive order), ``gap_list`` = the first ones
    as (after_seq, missing), ``resets`` = times seq went backwards (a
    publisher restarted, or a replay looped), ``rate_hz`` over its span,
    ``t_range`` = [first, last] sample time t (s) or None.

    ``sim_time_s`` = the simulation time the recording covers, from the
    simulator's clock/state samples (``sim_time_from`` names the channels it
    is based on; without them, every registry sample's t, and
    ``sim_time_from`` is ``["all samples"]``); ``ahead`` = channels whose t
    goes past its end (samples sent ahead of the clock), as (topic, last t)."""
    rec = Recording(path)
    chans: dict[str, dict] = {}
    t_first = t_last = None
    n = 0
    for m in rec.messages():
        n += 1
        t_first = m.log_time if t_first is None else min(t_first, m.log_time)
        t_last = m.log_time if t_last is None else max(t_last, m.log_time)
        c = chans.get(m.topic)
        if c is None:
            c = chans[m.topic] = {"topic": m.topic, "encoding": m.encoding, "schema": m.schema, "count": 0,
                                  "rejected": 0, "first_seq": None, "last_seq": None, "gaps": 0, "resets": 0,
                                  "gap_list": [], "t0": None, "t1": None, "t_range": None, "_seq": None}
        if m.rejected:
            # a sample the recorder found not to validate: kept in the file, out of the seq, gap,
            # rate and sim-time figures (its seq and t are whatever it carried)
            c["rejected"] += 1
            continue
        if c["_seq"] is None:           # the first valid sample of the topic
            c.update(encoding=m.encoding, schema=m.schema, first_seq=m.sequence, t0=m.log_time,
                     # seq counts on a registry topic (it has a schema), and on any other
                     # whose first sample has our header (a recording made without schemas)
                     _seq=m.encoding == "msgpack" and (bool(m.schema) or sample_header(m.data) is not None))
        c["count"] += 1
        c["t1"] = m.log_time
        if c["_seq"]:
            last = c["last_seq"]
            if last is not None:
                if m.sequence > last + 1:
                    miss = m.sequence - last - 1
                    c["gaps"] += miss
                    if len(c["gap_list"]) < 20:
                        c["gap_list"].append((last, miss))
                elif m.sequence <= last:
                    c["resets"] += 1
            c["last_seq"] = m.sequence
            pt = m.publish_time
            # 0 is both t = 0 and "no readable t" (the writer's mark of an invalid sample)
            if pt or sample_header(m.data) is not None:
                tr = c["t_range"]
                c["t_range"] = [pt, pt] if tr is None else [min(tr[0], pt), max(tr[1], pt)]
    out_ch = []
    for c in sorted(chans.values(), key=lambda c: c["topic"]):
        span = (c["t1"] - c["t0"]) / 1e9 if c["t0"] is not None else 0.0
        c["rate_hz"] = (c["count"] - 1) / span if span > 0.5 and c["count"] > 2 else 0.0
        del c["t0"], c["t1"], c["_seq"]
        c["sim_rate_hz"] = None     # per second of simulation time (a lockstep run's wall rate is not)
        if c["t_range"] is not None:
            c["t_range"] = [c["t_range"][0] / 1e9, c["t_range"][1] / 1e9]
            sim_span = c["t_range"][1] - c["t_range"][0]
            if sim_span > 0.5 and c["count"] > 2:
                c["sim_rate_hz"] = (c["count"] - 1) / sim_span
        out_ch.append(c)
    timed = [c for c in out_ch if c["t_range"] is not None]
    clock = [c for c in timed if is_clock_key(c["topic"])]
    base = clock or timed
    sim_time = [min(c["t_range"][0] for c in base), max(c["t_range"][1] for c in base)] if base else None
    ahead = ([(c["topic"], c["t_range"][1]) for c in timed if c["t_range"][1] > sim_time[1] + 1e-9]
             if clock else [])
    series = [str(x) for x in recording_files(path)] if Path(path).is_file() else [str(path)]
    return {
        "file": str(rec.path),
        "complete": rec.complete,
        "problems": rec.problems,       # what reading an unfinished file left out
        "messages": n,
        "start_ns": t_first or 0,
        "duration_s": ((t_last - t_first) / 1e9) if n else 0.0,
        "sim_time_s": sim_time,
        "sim_time_from": [c["topic"] for c in clock] if clock else (["all samples"] if base else []),
        "ahead": ahead,
        "channels": out_ch,
        "gaps": sum(c["gaps"] for c in out_ch),
        # samples the recorder found not to validate against their topic's declaration (kept in
        # the file on channels of their own; not in count, gaps, rates nor sim time), per channel too
        "rejected": sum(c["rejected"] for c in out_ch),
        # registry channels whose first sample is not seq 0: that many were published before
        # the recording began (a recorder started after its publisher), as (topic, first seq);
        # none for the second and later files of a rotated recording (they continue the one before)
        "late_start": [] if _later_part(rec) else [(c["topic"], c["first_seq"]) for c in out_ch
                                                  if c["encoding"] == "msgpack" and c["schema"] and c["first_seq"]],
        "metadata": rec.metadata(),
        "attachments": [(name, mt, len(data)) for name, mt, data in rec.attachments()],
        # the rotated series this file begins (hil report and export read all of it; this is one part)
        "series": series,
        # parts of that series that are not there (their samples are in no figure of it)
        "missing_parts": [str(x) for x in missing_parts([Path(x) for x in series])],
    }


def _later_part(rec) -> bool:
    """A second or later file of a rotated recording (metadata ``file_index`` > 0)."""
    try:
        return int(rec.metadata().get("hil", {}).get("file_index", "0")) > 0
    except (TypeError, ValueError):
        return False


def format_info(d: dict) -> str:
    start = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(d["start_ns"] / 1e9)) if d["start_ns"] else "-"
    lines = [f"file:      {d['file']}" + ("" if d["complete"] else
                                          "   (UNFINISHED: no footer; `hil recording recover` makes it valid)"),
             *([f"series:    part 1 of {len(d['series'])} files ({', '.join(Path(x).name for x in d['series'][1:4])}"
                 f"{' ...' if len(d['series']) > 4 else ''} follow): the figures below are this file's; "
                 "hil report and export read the series"] if len(d.get("series", [])) > 1 else []),
             *[f"damaged:   {w}" for w in d.get("problems", [])],
             *([f"missing:   {len(d['missing_parts'])} part(s) of the series are not there "
                f"({', '.join(Path(x).name for x in d['missing_parts'][:4])}"
                f"{' ...' if len(d['missing_parts']) > 4 else ''}): their samples are in no figure"]
               if d.get("missing_parts") else []),
             f"start:     {start}",
             f"duration:  {d['duration_s']:.3f} s (receive time)"]
    if d["sim_time_s"]:
        frm = d.get("sim_time_from") or []
        basis = (f"t of {', '.join(frm)}" if frm != ["all samples"] else
                 "t of all samples: no simulator clock/state recorded")
        lines.append(f"sim time:  {d['sim_time_s'][0]:.3f} .. {d['sim_time_s'][1]:.3f} s ({basis})")
        for topic, t in d.get("ahead") or []:
            lines.append(f"           {topic}: t up to {t:.3f} s (sent ahead of the clock)")
    md = d["metadata"].get("hil", {})
    if md:
        lines.append(f"vehicle:   {md.get('vehicle', '')} {md.get('vehicle_file', '')}".rstrip())
        lines.append(f"recorded:  by {md.get('host', '?')}, auv-hil {md.get('project_version', '?')}"
                     + (f", scenario {md['scenario']}" if md.get("scenario") else ""))
    for name, mt, size in d["attachments"]:
        lines.append(f"attached:  {name} ({mt}, {size} bytes)")
    lines.append(f"messages:  {d['messages']} on {len(d['channels'])} channels, {d['gaps']} missing by seq"
                 + (f", {d['rejected']} rejected" if d.get("rejected") else ""))
    if d.get("rejected"):
        lines.append(f"           {d['rejected']} samples do not validate against their topic's declaration: kept "
                     "as received (channel metadata rejected=true), not in counts, gaps or sim time")
    late = d.get("late_start") or []
    if late:
        lines.append(f"           {len(late)} channels start after seq 0: {sum(n for _, n in late)} samples were "
                     "published before the recording began (not in the file)")
    w = max([len(c["topic"]) for c in d["channels"]] + [7])
    lines.append(f"  {'channel':<{w}}  {'count':>8}  {'Hz wall':>8}  {'Hz sim':>8}  {'seq':>17}  {'gaps':>6}  "
                 f"{'resets':>6}  {'rejected':>8}")
    for c in d["channels"]:
        seq = f"{c['first_seq']}..{c['last_seq']}" if c["last_seq"] is not None else "-"
        sim = f"{c['sim_rate_hz']:.1f}" if c.get("sim_rate_hz") is not None else "-"
        lines.append(f"  {c['topic']:<{w}}  {c['count']:>8}  {c['rate_hz']:>8.1f}  {sim:>8}  {seq:>17}  "
                     f"{c['gaps']:>6}  {c['resets']:>6}  {c.get('rejected', 0):>8}")
        if (c["topic"], c["first_seq"]) in set(map(tuple, d.get("late_start") or [])):
            lines.append(f"  {'':<{w}}    starts at seq {c['first_seq']}: {c['first_seq']} earlier not recorded")
        for after, miss in c["gap_list"][:5]:
            lines.append(f"  {'':<{w}}    gap: {miss} missing after seq {after}")
    return "\n".join(lines)


def cmd_info(args) -> int:
    rc = 0
    for f in args.files:
        try:
            d = info(f)
        except (FileNotFoundError, NotMcap) as e:
            print(f"hil recording info: {e}", file=sys.stderr)
            rc = 2
            continue
        if args.json:
            print(json.dumps(d, indent=1))
        else:
            print(format_info(d))
    return rc
