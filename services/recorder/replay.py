"""``hil replay FILE``: a recording back onto the bus, with its original timing.

Each recorded sample is put, byte for byte, on its original key; the gap
between two puts is the gap between their receive (log) times divided by
``--speed``.  ``--only KEY...`` keeps the keys matching any of these key
expressions (a suffix like ``simulator/sensors/**`` means
``hil/{vehicle}/simulator/sensors/**``); ``--replace ROLE`` keeps everything
that ROLE published off the bus, so that a live ROLE can take its place (for
instance the sensors of a recorded run into a new controller, with the
recorded controller's output withheld).  The recorder's own topics and the
derived Foxglove channels are never replayed.  ``--loop`` starts again at
the end (the samples' seq then restarts, which subscribers count as a reset).
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from .reading import Msg, Recording, missing_parts, recording_files
from .scan import NotMcap


@dataclass
class ReplayStats:
    published: int = 0
    skipped: int = 0
    rejected: int = 0         # of the skipped: samples the recorder marked rejected (never replayed)
    loops: int = 0
    late_max: float = 0.0     # s, the worst lateness of a put against its schedule
    keys: dict = field(default_factory=dict)


def _matcher(only: Iterable[str] | None, vehicle: str) -> Callable[[str], bool]:
    if not only:
        return lambda key: True
    import zenoh

    exprs = []
    for k in only:
        full = k if k.startswith("hil/") else f"hil/{vehicle}/{k.lstrip('/')}"
        try:
            exprs.append(zenoh.KeyExpr(full))
        except Exception as e:
            raise ValueError(f"--only {k!r}: not a valid key expression ({e})") from None
    cache: dict[str, bool] = {}

    def match(key: str) -> bool:
        r = cache.get(key)
        if r is None:
            try:
                ke = zenoh.KeyExpr(key)
                r = any(e.intersects(ke) for e in exprs)
            except Exception:
                r = False
            cache[key] = r
        return r
    return match


PRESENCE_LOOK = 1.0   # s for the liveliness of roles whose topics a replay puts


def selected_key(topic: str, encoding: str, match: Callable[[str], bool], replace: set[str],
                 include_recorder: bool = False) -> bool:
    """Whether samples of this recorded channel go back on the bus."""
    if encoding != "msgpack" or not topic.startswith("hil/"):
        return False
    parts = topic.split("/")
    role = parts[2] if len(parts) > 2 else ""
    if role in replace or (role == "recorder" and not include_recorder):
        return False
    return match(topic)


def selected(msg: Msg, match: Callable[[str], bool], replace: set[str], include_recorder: bool = False) -> bool:
    return selected_key(msg.topic, msg.encoding, match, replace, include_recorder)


def replay_keys(files: list[Path], *, only: Iterable[str] | None = None, replace: Iterable[str] = (),
                vehicle: str = "pirajuba", include_recorder: bool = False) -> list[str]:
    """The keys a replay of ``files`` puts samples on (from the recordings' channels)."""
    match = _matcher(only, vehicle)
    rep = set(replace)
    keys = {topic for f in files for topic, enc, _ in Recording(f).channels().values()
            if selected_key(topic, enc, match, rep, include_recorder)}
    return sorted(keys)


class _Batches:
    """The lockstep followers' view of a replay: the samples of the topics a lockstep run
    batches (topics.LOCKSTEP_BATCHED: state, actuator states, pose) also go out on their
    batch keys (KEY/@batch, as the runtime's batching Publisher sends them), so that a
    platform, dashboard or base started in lockstep (subscribed batched) follows a replay
    as one in realtime does.  No wildcard sees a batch key: nothing is seen twice."""

    def __init__(self, put_pub):
        from protocols import topics
        from services.runtime.clock import FOLLOWER_TAKE_INTERVAL

        self._put_pub = put_pub
        self._suffixes = {t.suffix for t in topics.LOCKSTEP_BATCHED}
        self._keys: dict[str, str | None] = {}       # key -> its batch key, or None (not batched)
        self._every = FOLLOWER_TAKE_INTERVAL
        self._bufs: dict = {}                        # batch key -> its BatchBuffer

    def batch_key(self, key: str) -> str | None:
        """KEY/@batch for a key of a batched topic (hil/{any vehicle}/simulator/state, ...), else None."""
        if key not in self._keys:
            from services.runtime.node import batch_key

            parts = key.split("/", 2)
            self._keys[key] = (batch_key(key) if len(parts) == 3 and parts[0] == "hil"
                               and parts[2] in self._suffixes else None)
        return self._keys[key]

    def add(self, key: str, payload: bytes) -> None:
        from services.runtime.node import BatchBuffer

        bkey = self.batch_key(key)
        if bkey is None:
            return
        buf = self._bufs.get(bkey)
        if buf is None:
            buf = self._bufs[bkey] = BatchBuffer(self._every)
        b = buf.add(payload)
        if b is not None:
            self._put_pub(bkey).put(b)

    def flush(self) -> None:
        for bkey, buf in self._bufs.items():
            b = buf.take()
            if b is not None:
                self._put_pub(bkey).put(b)


def replay(files: list[Path], put: Callable[[str, bytes], None], *, speed: float = 1.0,
           only: Iterable[str] | None = None, replace: Iterable[str] = (), loop: bool = False,
           vehicle: str = "pirajuba", stop: threading.Event | None = None,
           include_recorder: bool = False) -> ReplayStats:
    """Replay ``files`` (one run, in order) through ``put(key, payload)``.
    ``speed`` <= 0 or inf: as fast as possible."""
    match = _matcher(only, vehicle)
    rep = set(replace)
    st = ReplayStats()
    fast = not (speed > 0) or speed == float("inf")
    stop = stop or threading.Event()
    while not stop.is_set():
        wall0 = None
        log0 = None
        for f in files:
            for m in Recording(f).messages():
                if stop.is_set():
                    return st
                if m.rejected:              # a sample the recorder found not to validate: not put back
                    st.skipped += 1
                    st.rejected += 1
                    continue
                if not selected(m, match, rep, include_recorder):
                    st.skipped += 1
                    continue
                if wall0 is None:
                    wall0, log0 = time.perf_counter(), m.log_time
                if not fast:
                    due = wall0 + (m.log_time - log0) / 1e9 / speed
                    now = time.perf_counter()
                    if due - now > 0.0005:
                        stop.wait(due - now)
                        if stop.is_set():
                            return st
                    else:
                        st.late_max = max(st.late_max, now - due)
                put(m.topic, m.data)
                st.published += 1
                st.keys[m.topic] = st.keys.get(m.topic, 0) + 1
        st.loops += 1
        if not loop or st.published == 0:
            break
    return st


def add_replay_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="recording (.mcap; a rotated series STEM.mcap, STEM.001.mcap ... is followed)")
    p.add_argument("--speed", type=float, default=1.0, help="time scale (2: twice as fast; 0: as fast as possible)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--only", nargs="+", metavar="KEY", default=None,
                   help="replay only keys matching these key expressions (suffixes allowed: simulator/sensors/**)")
    p.add_argument("--beside-live", action="store_true",
                   help="replay a role's topics even while that role is alive on the bus (both then publish them)")
    p.add_argument("--replace", nargs="+", metavar="ROLE", default=[],
                   help="keep the recorded output of these roles off the bus (a live role replaces it; "
                        "'tools': the hil fault commands recorded)")
    p.add_argument("--vehicle-name", default=None, help="vehicle prefix for --only suffixes (default: the recording's)")
    p.add_argument("--wait-for", nargs="+", metavar="ROLE", default=[],
                   help="wait until these roles are alive before starting")
    p.add_argument("--wait-timeout", type=float, default=30.0)
    p.add_argument("--settle", type=float, default=0.0,
                   help="s to wait before the first put (after --wait-for's roles are alive); this "
                        "testbench's roles are alive only once subscribed, so only other processes need it "
                        "(default 0)")
    p.add_argument("--match-timeout", type=float, default=2.0,
                   help="then at most this many s for a subscriber to match every replayed key; the keys "
                        "still without one are named and replayed anyway (default 2)")


def wait_matched(pubs: dict, timeout: float, stop: threading.Event, poll: float = 0.01,
                 also: dict | None = None) -> list[str]:
    """Wait up to ``timeout`` s until every publisher in ``pubs`` (key -> zenoh
    publisher) has a matching subscriber, on its key or on the one in ``also`` (key ->
    the publisher of its batch key); the keys still without one."""
    also = also or {}
    end = time.monotonic() + max(0.0, timeout)
    while True:
        left = sorted(k for k, p in pubs.items() if not p.matching_status.matching
                      and not (k in also and also[k].matching_status.matching))
        if not left or stop.is_set() or time.monotonic() >= end:
            return left
        stop.wait(poll)


def cmd_replay(args) -> int:
    import zenoh

    from services.runtime.node import Node
    from services.runtime.session import options_from_args
    from protocols.topics import ROLES

    path = Path(args.file)
    if not path.is_file():
        print(f"hil replay: {path}: no such file", file=sys.stderr)
        return 2
    from protocols.topics import TOOLS

    # --replace also takes the tools' keys (hil fault's tools/fault), which no role answers for
    for opt, names, known in (("--replace", args.replace, (*ROLES, TOOLS)), ("--wait-for", args.wait_for, ROLES)):
        for r in names:
            if r not in known:
                print(f"hil replay: {opt} {r!r}: unknown role; expected one of {', '.join(known)}", file=sys.stderr)
                return 2
    for name in ("settle", "match_timeout"):
        v = getattr(args, name)
        if not (v >= 0):
            print(f"hil replay: --{name.replace('_', '-')} {v}: expected >= 0 s", file=sys.stderr)
            return 2
    if args.speed < 0:
        print(f"hil replay: --speed {args.speed}: expected >= 0", file=sys.stderr)
        return 2
    files = recording_files(path)
    try:
        rec0 = Recording(files[0])
    except NotMcap as e:
        print(f"hil replay: {e}", file=sys.stderr)
        return 2
    vehicle = args.vehicle_name or rec0.metadata().get("hil", {}).get("vehicle") or "pirajuba"
    for gone in missing_parts(files):
        print(f"hil replay: {gone} is missing from the rotated series of {files[0]}: its samples are not "
              "replayed (the rest are)", file=sys.stderr)
    for f in files:
        part = Recording(f)
        if not part.complete:
            print(f"hil replay: {f} is unfinished (no footer: its recorder was killed or its disk filled): "
                  "replaying the samples of its complete chunks; `hil recording recover` makes it a valid file",
                  file=sys.stderr)
        for w in part.problems:
            print(f"hil replay: {f}: {w}", file=sys.stderr)
    try:
        _matcher(args.only, vehicle)
    except ValueError as e:
        print(f"hil replay: {e}", file=sys.stderr)
        return 2
    keys = replay_keys(files, only=args.only, replace=args.replace, vehicle=vehicle)
    if not keys:             # before any session or wait: nothing to do is said at once
        what = " and ".join(w for w in ((f"--only {' '.join(args.only)}" if args.only else ""),
                                        (f"--replace {' '.join(args.replace)}" if args.replace else "")) if w)
        what = (f"{what} {'leave' if ' and ' in what else 'leaves'} none of its keys" if what
                else "it holds no sample to replay")
        print(f"hil replay: {path}: {what} (`hil recording info {path}` lists them)", file=sys.stderr)
        return 2
    try:
        zopts = options_from_args(args, "replay", attach=True)
    except ValueError as e:
        print(f"hil replay: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()
    import signal

    for s in (signal.SIGTERM, signal.SIGINT):
        try:
            signal.signal(s, lambda *a: stop.set())
        except ValueError:
            pass
    node = Node("replay", vehicle=vehicle, zenoh=zopts, config={"file": str(path)})
    pubs: dict[str, object] = {}

    def put_pub(key: str):
        p = pubs.get(key)
        if p is None:
            p = pubs[key] = node.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, express=True)
        return p

    batches = _Batches(put_pub)

    def put(key: str, payload: bytes) -> None:
        put_pub(key).put(payload)
        batches.add(key, payload)

    try:
        if args.wait_for and not node.wait_for(args.wait_for, args.wait_timeout):
            print(f"hil replay: roles {sorted(set(args.wait_for) - node.alive())} not alive after "
                  f"{args.wait_timeout} s", file=sys.stderr)
            return 1
        keys = replay_keys(files, only=args.only, replace=args.replace, vehicle=vehicle)
        # a role alive on this bus whose topics the replay would put: two sources of one topic
        # (a hil up run's base took a replayed state for the live one and judged its criteria on it)
        owners = sorted({k.split("/")[2] for k in keys if k.count("/") >= 3} - {"recorder"})
        node.wait_for(owners, PRESENCE_LOOK)                    # (their tokens, if they are up)
        live = [r for r in owners if r in node.alive()]
        if live and not args.beside_live:
            print(f"hil replay: {', '.join(live)} {'is' if len(live) == 1 else 'are'} alive on this bus and the "
                  f"recording holds {'its' if len(live) == 1 else 'their'} topics: two sources would mix on them. "
                  f"Replay into a bus without {'it' if len(live) == 1 else 'them'}, keep them off with --replace "
                  f"{' '.join(live)} or --only, or give --beside-live", file=sys.stderr)
            return 2
        for k in keys:
            put_pub(k)
        # a key whose batches a follower takes (one in lockstep) has its subscriber there
        also = {k: put_pub(b) for k in keys if (b := batches.batch_key(k)) is not None}
        stop.wait(args.settle)
        node.settle_links()      # linked to the tools beside the run (a hil record) before the first put
        unmatched = wait_matched({k: pubs[k] for k in keys}, args.match_timeout, stop, also=also)
        if unmatched and not stop.is_set():
            print(f"hil replay: no subscriber for {len(unmatched)} of {len(keys)} keys "
                  f"({', '.join(unmatched[:3])}{', ...' if len(unmatched) > 3 else ''}): replaying them anyway",
                  file=sys.stderr)
        t0 = time.perf_counter()
        st = replay(files, put, speed=args.speed, only=args.only, replace=args.replace, loop=args.loop,
                    vehicle=vehicle, stop=stop)
        batches.flush()
        wall = time.perf_counter() - t0
        time.sleep(0.2)   # let the last puts leave
    finally:
        try:
            batches.flush()          # (a replay cut short: what is pending still goes)
        except Exception:
            pass
        for p in pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass
        node.close()
    print(f"replayed {st.published} samples on {len(st.keys)} keys in {wall:.2f} s "
          f"({st.skipped} skipped{f', of them {st.rejected} the recorder rejected' if st.rejected else ''}, "
          f"{st.loops} pass(es), worst lateness {st.late_max * 1e3:.1f} ms)")
    return 0
