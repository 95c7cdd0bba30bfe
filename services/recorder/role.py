"""The ``recorder`` role: every sample on ``hil/{vehicle}/**`` into MCAP.

``python -m services.recorder [--out FILE | --dir DIR]`` (also ``hil run
recorder``, ``hil record``, ``hil up --record DIR``).  Samples reach
:class:`services.recorder.writer.McapRecorder` as raw payload + receive
time - nothing is decoded on the hot path.  Default ``--rx poll``: Zenoh
queues the samples (no Python call per sample on Zenoh's thread) and the
role's loop drains the queue every ``--drain-interval`` (2 ms), which costs
about a quarter less CPU than a callback per sample; the log time is then the
time the sample was drained (at most ~2 ms late).  ``--rx callback`` writes
from Zenoh's callback (log time = arrival).  The same loop closes chunks on
time (``--flush-interval``), writes the stats file and publishes the
recorder's health (``hil/{vehicle}/recorder/health``: ``samples_in``,
``rate_in``, ``gaps``, ``rejected`` = samples that do not validate against
their topic's declaration (or have no t/seq), TET = duration
of a drain with period = the drain interval, and ``cpu`` = the process's CPU
time / wall time over the health window, Zenoh's threads included).

SIGTERM / SIGINT finish the file (summary + footer).  A SIGKILLed recorder
leaves an unfinished file that ``hil recording recover`` repairs; it loses
at most the chunk in progress (``--flush-interval`` of data).  What was
flushed is fdatasynced at most once a second and when a file is finished, so
a power loss costs at most one second more (and no finished file); a sync
that fails is said once and counted (``sync_failures`` in ``--stats``).

``--count-file FILE``: an 8-byte little-endian counter of the samples
received, kept in a shared file-backed memory map and updated after every
drained batch (every sample with ``--rx callback``), so that a test (or a
person) can tell how much a killed recorder had taken in.
"""
from __future__ import annotations

import argparse
import json
import mmap
import os
import struct
import sys
import time
from collections import deque
from pathlib import Path

from protocols import topics
from protocols.schema import INT_MAX, T_MAX

ROLE = "recorder"
EXIT_CONFIG = 2
SIDE_LOOK = 0.3      # s to learn whether another recorder is alive (liveliness history)


def default_out(directory: str | Path, vehicle: str = "pirajuba") -> Path:
    """DIR/{vehicle}-YYYYmmdd-HHMMSS.mcap, with -2, -3, ... when a file of that second is there."""
    base = time.strftime(f"{vehicle}-%Y%m%d-%H%M%S", time.gmtime())
    p, n = Path(directory) / f"{base}.mcap", 1
    while p.exists():
        n += 1
        p = Path(directory) / f"{base}-{n}.mcap"
    return p


def start_recorder_args(directory: str | Path, *, flush_interval: float | None = None,
                        rotate_mb: float | None = None, rotate_min: float | None = None,
                        scenario: str | None = None) -> list[str]:
    """The recorder's own arguments for ``hil up --record DIR`` (the supervisor
    prepends ``python -m services.recorder --config ... --vehicle-name ...``)."""
    a = ["--dir", str(directory)]
    if flush_interval is not None:
        a += ["--flush-interval", str(flush_interval)]
    if rotate_mb is not None:
        a += ["--rotate-mb", str(rotate_mb)]
    if rotate_min is not None:
        a += ["--rotate-min", str(rotate_min)]
    if scenario:
        a += ["--scenario", str(scenario)]
    return a


def recorder_command(directory: str | Path, **kw) -> list[str]:
    """A complete argv that starts the recorder role writing into ``directory``."""
    return [sys.executable, "-m", "services.recorder", *start_recorder_args(directory, **kw)]


def build_parser(prog: str = "hil run recorder") -> argparse.ArgumentParser:
    from services.base.common import add_common_args

    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    add_common_args(p)
    add_record_args(p)
    return p


def add_record_args(p: argparse.ArgumentParser) -> None:
    o = p.add_mutually_exclusive_group()
    o.add_argument("--out", metavar="FILE", default=None,
                   help="the MCAP file to write (an existing one only with --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="--out may name an existing file, which is replaced")
    o.add_argument("--dir", metavar="DIR", default=None,
                   help="write DIR/{vehicle}-YYYYmmdd-HHMMSS.mcap (default: ./recordings)")
    p.add_argument("--flush-interval", type=float, default=0.25, metavar="S",
                   help="close a chunk at least every S seconds: what a killed recorder can lose (default 0.25)")
    p.add_argument("--chunk-kb", type=float, default=512.0, help="close a chunk at this size, KiB (default 512)")
    p.add_argument("--rotate-mb", type=float, default=None, help="start a new file after this many MB")
    p.add_argument("--rotate-min", type=float, default=None, help="start a new file after this many minutes")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    p.add_argument("--foxglove-rate", type=float, default=50.0,
                   help="rate of the derived Foxglove /tf and /vehicle/pose messages, Hz (0: none)")
    p.add_argument("--key", default=None, help="key expression to record (default hil/{vehicle}/**)")
    p.add_argument("--scenario", default=None,
                   help="the run's scenario file: its name in the metadata, the file itself attached")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default=None,
                   help="the run's clock mode, for the metadata (default: config)")
    p.add_argument("--rate", type=float, default=None, help="the run's step rate, Hz, for the metadata (default: config)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--stats", metavar="FILE", default=None, help="write counters as JSON here, every 0.2 s")
    p.add_argument("--count-file", metavar="FILE", default=None,
                   help="8-byte LE count of samples received, updated on every sample (mmap)")
    p.add_argument("--health-interval", type=float, default=None, help="s between health samples (default: config)")
    p.add_argument("--rx", choices=("poll", "callback"), default="poll",
                   help="poll: Zenoh queues samples, the recorder drains them every --drain-interval (less CPU; "
                        "log time = when drained); callback: one Python call per sample on Zenoh's thread")
    p.add_argument("--drain-interval", type=float, default=0.002, metavar="S",
                   help="poll mode: s between drains (default 0.002)")


class _Counter:
    """Received count in a shared, file-backed memory map (survives SIGKILL)."""

    def __init__(self, path: str | None):
        self.mm = None
        if path:
            with open(path, "wb") as fh:
                fh.write(b"\0" * 8)
            self._fh = open(path, "r+b")
            self.mm = mmap.mmap(self._fh.fileno(), 8)

    def set(self, n: int) -> None:
        if self.mm is not None:
            struct.pack_into("<Q", self.mm, 0, n)


def read_count_file(path: str | Path) -> int:
    return struct.unpack("<Q", Path(path).read_bytes()[:8])[0]


def _write_json_atomic(path: str, obj: dict) -> None:
    tmp = f"{path}.tmp"
    with open(tmp, "w") as fh:
        json.dump(obj, fh)
    os.replace(tmp, path)


def _sync_words(rec, closing: bool) -> str:
    """What a failed fdatasync means (rec.sync_error: the first one)."""
    from .writer import SYNC_INTERVAL_S

    err = rec.sync_error
    why = f"{err.filename}: {err.strerror or err}"
    risk = ("what was written is in the file, but a power loss may cost more than "
            f"--flush-interval + {SYNC_INTERVAL_S:g} s of it, finished files included")
    if closing:
        n = rec.stats.sync_failures
        return f"fdatasync failed {n} time{'s' if n != 1 else ''} (first: {why}): {risk}"
    return (f"fdatasync failed ({why}): cannot make the recording durable; recording goes on: {risk} "
            "(failures counted in sync_failures)")


def main(argv: list[str] | None = None) -> int:
    return main_args(build_parser().parse_args(argv))


def main_args(args) -> int:
    from services.base.common import load_config, setup_logging, zenoh_options

    log = setup_logging(ROLE, args.log_level)
    d = load_config(args, ROLE, log)
    if d is None:
        return EXIT_CONFIG
    for name in ("flush_interval", "chunk_kb", "rotate_mb", "rotate_min", "duration", "health_interval",
                 "drain_interval"):
        v = getattr(args, name)
        if v is not None and not v > 0:
            log.error(f"--{name.replace('_', '-')} = {v!r}: expected a number > 0")
            return EXIT_CONFIG
    try:
        zopts = zenoh_options(args, d, ROLE)
    except ValueError as e:
        log.error(str(e))
        return EXIT_CONFIG
    return run(args, d, zopts, log)


def run(args, d, zopts, log) -> int:
    from services.base.common import Stopper
    from services.runtime.node import Node

    from .writer import McapRecorder, default_vehicle_file, run_metadata

    from services.runtime.runs import tool_vehicle

    # the key prefix: --vehicle-name, else (hil record beside a hil up run) the run's, else the deploy file's
    vehicle = d.vehicle = tool_vehicle(getattr(args, "vehicle_name", None), d.vehicle)
    out = Path(args.out) if args.out else default_out(args.dir or "recordings", vehicle)
    stale: list[Path] = []          # parts of an earlier series of --out, removed once recording begins
    if args.out:
        if out.is_dir():
            log.error(f"--out {out}: is a folder; --out names the file (--dir DIR writes a new file in it)")
            return EXIT_CONFIG
        # the file, and the parts of an earlier rotated series of it (STEM.001.mcap, ...), which
        # report, export and info would read as this recording's continuation
        from .reading import recording_files
        old = [p for p in recording_files(out) if p.exists()]
        if old and not getattr(args, "overwrite", False):
            log.error(f"--out {out}: {', '.join(map(str, old[:3]))}{' ...' if len(old) > 3 else ''} exist already; "
                      "nothing recorded (--overwrite replaces them, or name another file)")
            return EXIT_CONFIG
        stale = [p for p in old if p != out]
    from services.runtime.runs import attached_vehicle_file

    # the vehicle file: --vehicle-file, else (beside a hil up run) the run's, else the deploy file's
    run_vfile = None if getattr(args, "vehicle_name", None) else attached_vehicle_file()   # (the run's vehicle)
    vfile = args.vehicle_file or run_vfile or d.vehicle_file or default_vehicle_file()
    vtoml = None
    if vfile:
        try:
            vtoml = Path(vfile).read_bytes()
        except OSError as e:
            log.error(f"--vehicle-file {vfile}: {e}")
            return EXIT_CONFIG
    if args.clock:
        d.clock = args.clock         # the run's, as the supervisor started the simulator
    if args.rate:
        d.rate = args.rate
    attach = []
    if args.scenario and Path(args.scenario).is_file():
        try:                         # the scenario itself: commands, criteria, environment, faults
            attach.append((Path(args.scenario).name, "application/toml", Path(args.scenario).read_bytes()))
        except OSError as e:
            log.error(f"--scenario {args.scenario}: {e.strerror or e}")
            return EXIT_CONFIG
    md = run_metadata(vehicle=vehicle, vehicle_file=vfile, config=d.as_dict(), scenario=args.scenario,
                      extra={"config_file": str(d.path), "argv": sys.argv, "clock": d.clock, "rate": d.rate})
    try:
        rec = McapRecorder(out, metadata=md, vehicle_toml=vtoml, attachments=attach,
                           vehicle_toml_name=Path(vfile).name if vfile else "vehicle.toml",
                           chunk_bytes=int(args.chunk_kb * 1024), flush_interval=args.flush_interval,
                           rotate_bytes=int(args.rotate_mb * 1e6) if args.rotate_mb else None,
                           rotate_seconds=args.rotate_min * 60 if args.rotate_min else None,
                           foxglove_rate=args.foxglove_rate, compression=args.compression)
    except (OSError, ValueError) as e:
        log.error(f"cannot write {out}: {e}")
        return EXIT_CONFIG
    for p in stale:                     # --overwrite, every check passed and the new file open:
        p.unlink(missing_ok=True)       # no part of the earlier series is left to mix in
    counter = _Counter(args.count_file)
    stopper = Stopper()
    key = args.key or f"hil/{vehicle}/**"
    config = {"out": str(rec.path), "key": key, "flush_interval": args.flush_interval}
    try:
        node = Node(ROLE, vehicle=vehicle, zenoh=zopts, config=config, announce="later")
    except Exception as e:               # a listen port taken, a bad endpoint: said, not a traceback
        log.error(f"cannot open the Zenoh session: {e}")
        rec.close()
        if rec.path.exists() and rec.stats.received == 0:
            rec.path.unlink()            # (an empty file of a recording that never began)
        return EXIT_CONFIG
    # a recorder already on this bus (hil record beside hil up --record): this one records as a
    # tool, without a liveliness token or health of its own, whose keys would be the other's
    # (two seq counters on one health key read as gaps; one token going would read as "lost")
    side = node.wait_for([ROLE], SIDE_LOOK)
    if side:
        log.info("another recorder is alive on this bus: this one records beside it, without a "
                 "liveliness token or health samples of its own")
    import gc

    gc.freeze()                      # the objects made so far are never collected: less GC work per sample
    gc.set_threshold(50000, 20, 20)  # the hot path makes no reference cycles; collect rarely
    n_rx = [0]
    write = rec.write
    write_batch = rec.write_batch
    cset = counter.set
    time_ns = time.time_ns
    import numpy as np
    import zenoh

    PUT = zenoh.SampleKind.PUT

    def on_sample(zs) -> None:
        # hot path: raw payload + receive time to the writer, nothing decoded
        if zs.kind != PUT:
            return
        n_rx[0] += 1
        cset(n_rx[0])
        write(str(zs.key_expr), zs.payload.to_bytes(), time_ns())

    def drain() -> None:
        # poll mode: Zenoh queued the samples without the GIL; take them all in one go.
        # (A DELETE has an empty payload: not a sample, skipped.  An empty PUT is kept.)
        batch = []
        add = batch.append
        try:
            while True:
                zs = try_recv()
                if zs is None:
                    break
                payload = zs.payload.to_bytes()
                if payload or zs.kind == PUT:   # (an empty PUT is recorded, counted as without t/seq)
                    add((str(zs.key_expr), payload))
        finally:
            if batch:
                n_rx[0] += len(batch)       # received, whether or not the file takes them
                cset(n_rx[0])
                write_batch(batch, time_ns())

    health_iv = args.health_interval or d.health_interval
    # blocking, as every role's health (services/runtime/health.py): the closing sample, with the
    # final counters the supervisor's report reads, must not be dropped under congestion
    hpub = node.publisher(topics.HEALTH[ROLE], block=True)
    poll = args.rx == "poll"
    tets: deque[float] = deque(maxlen=2000)   # drain durations: the TET of the poll loop
    cpu0, wall0, rx0 = time.process_time(), time.monotonic(), 0
    tet_max_run = [0.0]

    def publish_health(now: float) -> None:
        nonlocal cpu0, wall0, rx0
        cpu1, wall1 = time.process_time(), now
        dt = max(wall1 - wall0, 1e-9)
        snap = rec.snapshot()
        cpu = (cpu1 - cpu0) / dt
        tt = np.fromiter(tets, float) if tets else np.zeros(1)
        tets.clear()
        tet_max_run[0] = max(tet_max_run[0], float(tt.max()))
        p50, p99 = (float(v) for v in np.percentile(tt, [50, 99]))
        try:
            hpub.put({"period": args.drain_interval if poll else health_iv,
                      # poll: a drain every drain interval of wall time; callback: as samples come
                      "pace": "wall" if poll else "input",
                      "tet_p50": p50, "tet_p99": p99, "tet_max": float(tt.max()),
                      "cpu": cpu, "cpu_max": cpu, "proc_cpu": cpu, "tet_max_run": tet_max_run[0],
                      "overruns": 0, "steps": snap["chunks"],  # cpu: process CPU / wall
                      "rate_in": (snap["received"] - rx0) / dt, "rate_out": 0.0,
                      "samples_in": snap["received"], "samples_out": hpub.sent,
                      "gaps": min(snap["gaps"], INT_MAX), "rejected": min(snap["bad"], INT_MAX)},
                     t=max(-T_MAX, min(T_MAX, rec.last_t_ns / 1e9)))   # (a forged seq or t must not silence it)
        except Exception as e:   # never let the health sample stop the recording
            log.warning(f"health: {e}")
        cpu0, wall0, rx0 = cpu1, wall1, snap["received"]

    failure: Exception | None = None
    try:
        if poll:
            sub = node.session.declare_subscriber(key, zenoh.handlers.FifoChannel(200_000))
            try_recv = sub.try_recv
        else:
            sub = node.session.declare_subscriber(key, on_sample)
        if not side:
            node.announce()  # alive once subscribed: a run that waits for the recorder loses nothing
        log.info(f"recording {key} -> {rec.path}")
        rot_said = [None]

        def say_rotation() -> None:
            # the next file of a rotation could not be opened: said once per episode, not per attempt
            err = rec.rotate_error
            if err is not None and rot_said[0] is None:
                rot_said[0] = err
                log.warning(f"cannot start the next file {err.filename}: {err.strerror or err}; recording goes on "
                            f"into {rec.path} (nothing is lost; it grows past --rotate-mb/--rotate-min), "
                            "trying again every 5 s")
            elif err is None and rot_said[0] is not None:
                rot_said[0] = None
                log.info(f"rotation works again: recording into {rec.path}")
        sync_said = [False]

        def say_sync() -> None:
            # an fdatasync failed (EIO, or a file system without it): said once, recording goes on
            err = rec.sync_error
            if err is not None and not sync_said[0]:
                sync_said[0] = True
                log.warning(_sync_words(rec, closing=False))
        last_house = 0.0
        t_start = time.monotonic()
        last_stats = last_health = 0.0
        try:
            while not stopper.stop:
                if poll:
                    t_d = time.perf_counter()
                    drain()
                    tets.append(time.perf_counter() - t_d)
                    stopper.event.wait(args.drain_interval)
                else:
                    stopper.event.wait(0.05)
                now = time.monotonic()
                if now - last_house < 0.05:
                    continue
                last_house = now
                rec.tick()
                say_rotation()
                say_sync()
                if args.stats and now - last_stats >= 0.2:
                    last_stats = now
                    snap = rec.snapshot()
                    snap["subscriber_received"] = n_rx[0]
                    snap["wall"] = time.time()
                    _write_json_atomic(args.stats, snap)
                if now - last_health >= health_iv and not side:
                    publish_health(now)
                    last_health = now
                if args.duration and now - t_start >= args.duration:
                    break
            if poll:
                drain()
        except OSError as e:         # the disk is full, the file too large, the device gone ...
            failure = e
        sub.undeclare()
    finally:
        finished = False
        try:
            rec.close()
            finished = True
        except Exception as e:       # (OSError: the disk; anything else is said, not a traceback)
            failure = failure or e
        if not side:
            publish_health(time.monotonic())   # the final counters (a failure too), for the supervisor's report
        node.close()
    snap = rec.snapshot()
    if rec.sync_error is not None:
        log.warning(_sync_words(rec, closing=True))
    if failure is not None:
        where = getattr(failure, "filename", None) or rec.path
        why = getattr(failure, "strerror", None) or failure
        lost = snap["not_written"]
        done = snap["finished_files"]
        complete = (f"complete: {', '.join(done)}" if done else "no file is complete")
        if rec.dead is not None:
            # the next file of a rotation was created but could not be written (the old one is finished)
            then = (f"the recording stopped there; {complete} ({snap['flushed']} samples, sim time up to "
                    f"{rec.on_disk_t_ns / 1e9:.3f} s); {lost} samples received after that could not be written")
        elif finished:
            then = (f"the recording stopped there and is complete up to that moment: {snap['received']} "
                    f"samples, sim time up to {rec.last_t_ns / 1e9:.3f} s, in {', '.join(snap['files'])}")
        else:
            unf = rec._unfinished or rec.path
            earlier = [f for f in done if f != str(unf)]
            then = (f"{snap['flushed']} of {snap['received']} samples are in closed chunks on disk (sim time up "
                    f"to {rec.on_disk_t_ns / 1e9:.3f} s), {lost} could not be written; "
                    + (f"complete: {', '.join(earlier)}; " if earlier else "")
                    + f"{unf} is unfinished: `hil recording recover {unf}` keeps its complete chunks")
        log.error(f"cannot write {where}: {why}; {then}")
        return 1
    if args.stats:
        snap["closed"] = True
        _write_json_atomic(args.stats, snap)
    late = snap["late_start"]
    log.info(f"recorded {snap['received']} samples on {snap['channels']} channels "
             f"({snap['rejected']} rejected, {snap['invalid']} without t/seq, {snap['gaps']} missing by seq) "
             f"-> {', '.join(snap['files'])}")
    rej = snap["rejected_by_key"]
    if rej:
        log.warning(f"{snap['rejected']} samples do not validate against their topic's declaration: kept in the "
                    "file on a channel of their own (metadata rejected=true), not counted in seq gaps: "
                    + ", ".join(f"{k} {n}" for k, n in sorted(rej.items())[:8]) + (" ..." if len(rej) > 8 else ""))
    if rec.rotate_failures:
        err = rec.rotate_error
        log.warning(f"rotation failed {rec.rotate_failures} times"
                    + (f" (last: {err.filename}: {err.strerror or err})" if err is not None else "")
                    + f"; every sample is in {', '.join(snap['files'])}, the last file past the rotation size")
    if late:
        log.info(f"{len(late)} channels start after seq 0 ({sum(n for _, n in late)} samples were published "
                 "before the recorder subscribed, and are not in the file): "
                 + ", ".join(f"{k} from seq {n}" for k, n in late[:8]) + (" ..." if len(late) > 8 else ""))
    return 0
