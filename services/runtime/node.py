"""A role on the bus: Zenoh session, publishers, subscribers, presence, config, health.

See docs/runtime-api.md.  Zenoh calls subscriber callbacks on its own threads:
they only decode, validate and enqueue; the role's loop takes the samples.
"""
from __future__ import annotations

import collections
import heapq
import itertools
import json
import logging
import os
import queue
import threading
import time
import weakref
from typing import Any, Callable, Iterable, NamedTuple

import msgspec
import zenoh

from protocols import topics
from protocols.schema import MAX_GAP, T_MAX, SampleError, Topic

from . import codec
from .health import HealthMeter
from .session import open_session, resolve_options

log = logging.getLogger("hil.runtime")
WAIT_FOR_ENV = "HIL_WAIT_FOR"   # roles a Node waits to see alive before it announces itself
WAIT_FOR_TIMEOUT = 10.0         # s
_PUT = zenoh.SampleKind.PUT


# One declaration for the health of every role outside ROLES (a supervisor, a replay):
# anybody can put on hil/V/ANY/health, so nothing is kept per role name (the fields are
# the same; a rejection names the sample's key, not this topic's role).
_OTHER_HEALTH = topics.health_topic("other")
MAX_SEQ_KEYS = 4096   # guest keys of one subscription whose seq is followed (beyond: the oldest forgotten)


def _topic_for_key(key: str) -> Topic | None:
    """The registry's topic of a key; the health topic of a role outside ROLES too."""
    t = topics.REGISTRY.for_key(key)
    if t is None:
        parts = key.split("/")
        if len(parts) == 4 and parts[0] == "hil" and parts[3] == "health":
            t = _OTHER_HEALTH
    return t


class KeyExprError(ValueError):
    """A key expression Zenoh refuses (given to subscribe, subscribe_raw or publisher)."""


def key_expr_problem(expr: str) -> str | None:
    """Why Zenoh refuses ``expr`` as a key expression (its reason, one line, without the
    Rust source location), or None for a valid one."""
    try:
        zenoh.KeyExpr(expr)
    except zenoh.ZError as e:
        return _zerror_reason(e, expr)
    except TypeError:
        return f"a key expression is a str, not a {type(expr).__name__}"
    return None


def _zerror_reason(e: Exception, expr: str) -> str:
    msg = " ".join(str(e).split())
    head = f"Invalid Key Expr `{expr}`: "
    if msg.startswith(head):
        msg = msg[len(head):]
    cut = msg.rfind(" at /")                  # "... at /root/.cargo/.../borrowed.rs:777."
    if cut > 0 and ".rs:" in msg[cut:]:
        msg = msg[:cut]
    return msg.rstrip(".") or type(e).__name__


def check_key_expr(expr: str) -> str:
    """``expr``, or KeyExprError (a ValueError) naming it and why Zenoh refuses it."""
    why = key_expr_problem(expr)
    if why is not None:
        raise KeyExprError(f"{expr!r} is not a valid key expression: {why}")
    return expr


class Received(NamedTuple):
    key: str
    sample: dict
    t_rx: float  # time.perf_counter() at decode


_convert = msgspec.convert
_MS_ERRORS = codec.MS_ERRORS
_received = tuple.__new__      # Received without the namedtuple's Python-level __new__
_pc = time.perf_counter


class RawSample(NamedTuple):
    key: str
    payload: bytes
    t_rx: float  # time.time() (wall clock) at receipt


class _Queue:
    """Bounded FIFO fed by Zenoh threads, taken by the role's loop (drop-oldest when full)."""

    def __init__(self, maxlen: int):
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._maxlen = int(maxlen)
        self.dropped = 0

    def push(self, item) -> None:
        q = self._q
        q.put(item)
        if q.qsize() > self._maxlen:
            try:
                q.get_nowait()
                self.dropped += 1
            except queue.Empty:
                pass

    def pop(self, timeout: float | None):
        try:
            if timeout is not None and timeout <= 0:
                return self._q.get_nowait()
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None

    def drain(self) -> list:
        out = []
        get = self._q.get_nowait
        try:
            while True:
                out.append(get())
        except queue.Empty:
            return out

    def __len__(self):
        return self._q.qsize()


BATCH_CHUNK = "@batch"       # the batch key of a key: KEY/@batch (a verbatim chunk: ** never matches it)
BATCH_MAX_ITEMS = 256        # samples in one batch at most
BATCH_MAX_BYTES = 48 * 1024  # payload bytes in one batch at most
encode_batch = msgspec.msgpack.Encoder().encode          # a msgpack array of bin payloads
decode_batch = msgspec.msgpack.Decoder(list[bytes]).decode


class BatchBuffer:
    """The payloads pending for one batch key: add() gives the encoded batch once one is
    due (``every`` s of wall time since the last, or BATCH_MAX_ITEMS / BATCH_MAX_BYTES
    pending), take() what is pending now (None: nothing), clear() drops it.  The runtime's
    Publisher and hil replay batch through it."""

    def __init__(self, every: float):
        self.every = every
        self._items: list[bytes] = []
        self._bytes = 0
        self._due = 0.0

    def __len__(self) -> int:
        return len(self._items)

    def add(self, payload: bytes) -> bytes | None:
        self._items.append(payload)
        self._bytes += len(payload)
        if len(self._items) >= BATCH_MAX_ITEMS or self._bytes >= BATCH_MAX_BYTES or self.due():
            return self.take()
        return None

    def due(self) -> bool:
        return time.perf_counter() >= self._due

    def take(self) -> bytes | None:
        if not self._items:
            return None
        items, self._items, self._bytes = self._items, [], 0
        self._due = time.perf_counter() + self.every
        return encode_batch(items)

    def clear(self) -> None:
        self._items, self._bytes = [], 0


def batch_key(key: str) -> str:
    """The key on which a batching publisher of ``key`` also sends its samples, many in one
    message (Publisher's ``batch``).  Zenoh's verbatim chunk: a wildcard subscriber
    (``hil/pirajuba/**``: the recorder, hil topic) never sees it, only one that names it."""
    return f"{key}/{BATCH_CHUNK}"


class Publisher:
    """Puts samples of one topic.  ``batch`` > 0 (topics.LOCKSTEP_BATCHED: the simulator's
    state and actuator states, the platform's pose): every sample also goes into a batch,
    and the batch goes out on batch_key(key) as one message, each sample in it as its own
    payload, once ``batch`` s of wall time have passed since the last one (or
    BATCH_MAX_ITEMS/BYTES are reached): a follower subscribed with ``batched=True`` (in
    lockstep) is woken once per batch, not per sample.  ``batch_always`` (lockstep): from
    the first sample, whoever subscribes (a follower whose subscription is still on its way
    misses none); else only while a subscriber of the batch key matches (a realtime
    publisher, nothing batched unless a follower in lockstep takes them).  flush() sends
    what is pending (the run's end; close() does too)."""

    _bpub = None                         # (no batches: also for a subclass that builds its own put path)
    _batching = False

    def __init__(self, node: "Node", topic: Topic, block: bool = False, express: bool = True,
                 batch: float = 0.0, batch_always: bool = False):
        self.topic = topic
        self.key = topic.key(node.vehicle)
        self.seq = 0
        self.sent = 0
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self._pub = node.session.declare_publisher(self.key, congestion_control=cc, express=express)
        self._encode = codec.Encoder(topic)
        self._put = self._pub.put
        self._fast = self._encode.fast   # (struct type, packer) of the C path, or None
        self.batch = max(0.0, float(batch))
        self.batches = 0                 # batches sent
        self._buf = BatchBuffer(self.batch)   # what is pending for the next batch
        self._batching = False           # a subscriber of the batch key matches (Zenoh's matching listener)
        self._bpub = (node.session.declare_publisher(batch_key(self.key), congestion_control=cc, express=False)
                      if self.batch > 0 else None)
        self._always = bool(batch_always)
        if self._bpub is not None:
            if self._always:
                self._batching = True
            else:
                self._blisten = self._bpub.declare_matching_listener(self._on_batch_matching)
                self._batching = bool(self._bpub.matching_status.matching)

    def _on_batch_matching(self, status) -> None:     # (Zenoh's thread: assignments only)
        on = bool(status.matching)
        if not on:       # nobody to send them to; a follower that comes later starts at its first batch
            self._buf.clear()
        self._batching = on

    def put(self, fields: dict, t: float) -> int:
        seq = self.seq
        # packed in the declared order (header first); the encoder raises SampleError: nothing sent
        fast = self._fast
        payload = None
        if fast is not None and type(t) is float and -T_MAX <= t <= T_MAX:   # the C path (every put)
            try:
                obj = _convert(fields, fast[0])
                obj.t = t
                obj.seq = seq
                payload = fast[1](obj)
            except (msgspec.ValidationError, OverflowError, TypeError):
                payload = None           # the declared path decides (Encoder.__call__)
        if payload is None:
            payload = self._encode({**fields, "t": t, "seq": seq})
        self._put(payload)
        self.seq = seq + 1
        self.sent += 1
        if self._batching:
            b = self._buf.add(payload)
            if b is not None:
                self._send_batch(b)
        return seq

    def flush(self, due_only: bool = False) -> None:
        """Send the pending batch now (``due_only``: only if ``batch`` s have passed since the
        last; nothing when none is pending or batch is 0)."""
        if self._bpub is None or (due_only and not self._buf.due()):
            return
        b = self._buf.take()
        if b is not None:
            self._send_batch(b)

    def _send_batch(self, b: bytes) -> None:
        try:
            self._bpub.put(b)
            self.batches += 1
        except Exception as e:          # (the session closed)
            log.debug("publisher %s: batch not sent: %s", self.key, e)

    @property
    def matching(self) -> bool:
        """True when at least one subscriber matches this publisher's key (Zenoh's
        matching status): wait on it before a put that must not be missed."""
        return bool(self._pub.matching_status.matching)

    def close(self) -> None:
        self.flush()
        for p in (getattr(self, "_blisten", None), self._pub, self._bpub):
            try:
                if p is not None:
                    p.undeclare()
            except Exception:
                pass


_WAKE = b"\x00hil-runtime-wake:"   # attachment of a session-local wake-up sample (never data)
_TOKENS = itertools.count(1)
MAX_MESSAGE = 1000    # characters of a rejection message kept (last_error, the log)
_RING_MIN = 1024


def _wake_token(zs) -> int | None:
    """The wait token of a wake-up sample, or None for a data sample."""
    att = zs.attachment
    if att is None:
        return None
    b = att.to_bytes()
    if not b.startswith(_WAKE):
        return None
    try:
        return int(b[len(_WAKE):])
    except ValueError:
        return 0


def _wake_key(expr: str) -> str | None:
    """A concrete key inside key expression `expr` (wildcard chunks made concrete), or None."""
    chunks = []
    for c in expr.split("/"):
        if c in ("*", "**"):
            c = "_hil_wake_"
        elif "$*" in c:
            c = c.replace("$*", "") or "_hil_wake_"
        chunks.append(c)
    key = "/".join(chunks)
    try:
        return key if zenoh.KeyExpr(expr).includes(zenoh.KeyExpr(key)) else None
    except Exception:
        return None


class _Waker:
    """One daemon thread per Node that ends Subscriber waits at their deadline.

    A Subscriber's loop blocks in the Rust channel's recv() (no Python on
    Zenoh's threads, no second thread hop); recv() has no timeout, so at the
    deadline this thread puts an empty, session-local wake-up sample (attachment
    ``_WAKE + token``) on a key of the subscription.

    A wait does not take this thread's lock: it writes its deadline and token on
    the Subscriber, and arms (one heap entry, under the lock) only when the
    Subscriber has no entry due at or before that deadline (``_armed_at``).  When
    an entry falls due, this thread reads the Subscriber's current wait: none,
    the entry is dropped; a later deadline, the entry moves there; otherwise the
    wait is woken.  A role waiting in a loop with the same timeout therefore arms
    once per timeout, not once per sample.  The order that makes this safe (under
    the GIL): a wait writes ``_deadline`` then ``_waiting`` and only then reads
    ``_armed_at``; this thread clears ``_armed_at`` before it reads ``_waiting``
    and ``_deadline``.  Either it sees the new wait, or the wait sees no entry and
    arms one (a second entry is harmless: the stale one finds its wait ended).
    """

    def __init__(self, session):
        self._session = session
        self._cv = threading.Condition(threading.Lock())
        self._heap: list = []
        self._n = 0
        self._target: float | None = None
        self._thread: threading.Thread | None = None
        self._closed = False

    def arm(self, deadline: float, sub: "Subscriber") -> bool:
        """An entry for `sub` due at `deadline` (False once closed)."""
        with self._cv:
            if self._closed:
                return False
            self._push(deadline, sub)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="hil-runtime-waker", daemon=True)
                self._thread.start()
            elif self._target is None or deadline < self._target:
                self._cv.notify()
        return True

    def _push(self, deadline: float, sub: "Subscriber") -> None:   # holding the lock
        self._n += 1
        heapq.heappush(self._heap, (deadline, self._n, sub))
        at = sub._armed_at
        if at is None or deadline < at:
            sub._armed_at = deadline

    def _run(self) -> None:
        cv, heap, pc = self._cv, self._heap, time.perf_counter
        with cv:
            while not self._closed:
                now = pc()
                fire = []
                while heap and heap[0][0] <= now:
                    d, _, sub = heapq.heappop(heap)
                    if sub._armed_at == d:
                        sub._armed_at = None         # before reading the wait (see the class doc)
                    tok = sub._waiting
                    if tok is None:                  # no wait in progress
                        continue
                    dl = sub._deadline
                    if dl <= now:
                        fire.append((sub, tok))
                    else:                            # a later wait: its entry moves to its deadline
                        self._push(dl, sub)
                if fire:
                    cv.release()
                    try:
                        for sub, tok in fire:
                            sub._wake(tok)
                    finally:
                        cv.acquire()
                    continue
                self._target = heap[0][0] if heap else None
                cv.wait(None if self._target is None else self._target - now)
                self._target = None

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._heap.clear()
            self._cv.notify()


PROBE_INTERVAL = 0.02   # s between the probe's looks at ring subscribers that have taken no sample yet
PROBE_FOR = 5.0         # s after its subscription a subscriber is looked at at most (a topic never
                        # published, e.g. the faults, does not keep a thread waking in a realtime role)


class _Probe:
    """One daemon thread per Node that takes the first sample of each ring subscriber.

    A ring channel drops its oldest sample silently when full: a subscriber knows what it
    lost only from the seq of the sample it takes after the last it took.  Before its first
    take there is no last one, so a ring that overflowed then would hide how much (a loop
    slow to start, a tool that subscribes and takes later).  Every PROBE_INTERVAL this
    thread pumps (as a counter read does: decoded, kept in order for the loop) the ring
    subscribers that have counted no sample yet, so that each has a seq to follow before
    its ring could fill (more than 1024 samples in PROBE_INTERVAL would be needed); a
    subscriber leaves the probe at its first sample (nothing per sample, ever), or PROBE_FOR
    after it subscribed (the joining is over: a publisher that starts later starts at seq 0),
    and the thread ends when none is left.  What overflows before even that is counted from
    the publisher's first sample, seq 0 (Subscriber._count)."""

    def __init__(self):
        self._cv = threading.Condition(threading.Lock())
        self._subs: list = []
        self._thread: threading.Thread | None = None
        self._closed = False

    def add(self, sub: "Subscriber") -> None:
        with self._cv:
            if self._closed:
                return
            self._subs.append(sub)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="hil-runtime-probe", daemon=True)
                self._thread.start()

    def _run(self) -> None:
        cv = self._cv
        with cv:
            try:
                while not self._closed and self._subs:
                    subs = list(self._subs)
                    cv.release()
                    try:
                        done = [s for s in subs if s._probe()]
                    finally:
                        cv.acquire()
                    if done:
                        self._subs = [s for s in self._subs if not any(s is d for d in done)]
                    if self._subs and not self._closed:
                        cv.wait(PROBE_INTERVAL)
            finally:
                self._thread = None

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._subs.clear()
            self._cv.notify()


class Subscriber:
    """Decoded, validated samples of one topic (or a key expression of registry topics).

    Queue mode (no callback): Zenoh hands each sample to a Rust ring channel
    (no Python runs on Zenoh's threads); the consumer's thread takes it with
    get/get_item/drain/latest and decodes + validates it there, before it is
    delivered.  A sample a blocking get_item waited for is counted (and its seq
    checked) at the next call or counter read, so that the loop has it sooner;
    every other sample is counted before it is delivered.  Callback mode: decoded
    on Zenoh's thread, then callback(sample).
    """

    def __init__(self, node: "Node", what: Topic | str, maxlen: int = 1024,
                 callback: Callable[[dict], Any] | None = None, batched: bool = False):
        if isinstance(what, Topic):
            self.topic: Topic | None = what
            self.key = what.key(node.vehicle)
        else:
            self.topic = None
            self.key = str(what)
        if batched and (self.topic is None or callback is not None):
            raise ValueError(f"subscriber {self.key}: batched takes a declared topic, in queue mode (no callback)")
        # batched: the topic's batches (Publisher's batch), each sample of one taken as if it came alone
        self.batched = bool(batched)
        zkey = batch_key(self.key) if batched else self.key
        self._callback = callback
        self._received = 0
        self._rejected = 0
        self._gaps = 0
        self._resets = 0
        self._dropped = 0
        self._last_error: str | None = None
        self._last_seq: dict[str, int] = {}
        self._forgotten = 0                 # guest keys dropped from _last_seq (MAX_SEQ_KEYS)
        self._guests: dict[str, None] = {}  # keys of no declared topic of this vehicle, oldest first
        self._home = f"hil/{node.vehicle}/"
        self._last_log = 0.0
        self._last_jump_log = -1e9
        self._suppressed = 0
        self._lock = threading.Lock()       # counters / log throttle
        self._maxlen = int(maxlen)
        self._buf: collections.deque = collections.deque()
        self._take = threading.Lock()       # one consumer of the channel at a time
        self._waiting: int | None = None    # token of the blocking wait in progress
        self._deadline = 0.0                # its deadline (time.perf_counter()), when it has one
        self._armed_at: float | None = None # the earliest waker entry for this subscriber (_Waker)
        self._overflow = False              # the batch _pump is decoding followed a full ring
        self._overflow_seen: set[str] = set()   # keys counted since (their first sample said the loss)
        self._closed = False
        self._node = node
        self._decoder = codec.Decoder(self.topic) if self.topic is not None else None
        self._decoders: dict[int, codec.Decoder] = {}
        # (map header, payload -> dict) of the decoder's C path, or None (see codec._dict_path)
        self._fast = self._decoder.fast_dict if self._decoder is not None and not batched else None
        self._unsettled: tuple[str, int] | None = None   # see get_item's hot path
        self._wake_key = None if callback is not None else _wake_key(zkey)
        if batched:
            self._decode = self._decode_batch
        if callback is not None or self._wake_key is None:
            # callback mode, or a key expression no wake-up key fits: decode on Zenoh's thread
            self._ring = None
            self._queue = _Queue(maxlen)
            self._sub = node.session.declare_subscriber(zkey, self._on_sample)
        else:
            self._queue = None
            self._cap = max(self._maxlen, _RING_MIN)
            self._ring = node.session.declare_subscriber(zkey, zenoh.handlers.RingChannel(self._cap))
            self._sub = self._ring
            self._try_recv = self._ring.try_recv
            self._recv = self._ring.recv
            self._made = time.monotonic()
            node._probe.add(self)      # a first sample taken soon, its seq followed (see _Probe)

    # counters (reading one first takes what the channel holds, so they are current)
    @property
    def received(self) -> int:
        self._pump_nowait()
        return self._received

    @property
    def rejected(self) -> int:
        self._pump_nowait()
        return self._rejected

    @property
    def gaps(self) -> int:
        self._pump_nowait()
        return self._gaps

    @property
    def resets(self) -> int:
        self._pump_nowait()
        return self._resets

    @property
    def dropped(self) -> int:
        if self._queue is not None:
            return self._queue.dropped
        self._pump_nowait()
        return self._dropped

    @property
    def last_error(self) -> str | None:
        self._pump_nowait()
        return self._last_error

    # decode + validate (Zenoh's thread in callback mode, the consumer's otherwise)
    def _decode(self, zs, b: bytes | None = None):
        """The Received of a data sample; None when rejected (counted) or not a PUT;
        the token (an int) of a wake-up sample.  ``b``: the payload's bytes, when the
        caller has them already."""
        try:
            if b is None:
                b = zs.payload.to_bytes()
            if not b:   # a wake-up, a DELETE (never has a payload), or an empty PUT (rejected below)
                w = _wake_token(zs)
                if w is not None:
                    return w
                if zs.kind != _PUT:
                    return None
            dec = self._decoder
            if dec is None:
                key = str(zs.key_expr)
                topic = _topic_for_key(key)
                if topic is None:
                    self._reject(f"{key}: no topic declared for this key")
                    return None
                dec = self._decoders.get(id(topic))      # (one per topic, not per key: keys are many)
                if dec is None or dec.topic is not topic:
                    dec = self._decoders[id(topic)] = codec.Decoder(topic)
            else:
                key = self.key
                topic = self.topic
            try:
                fast = dec.fast_dict     # Decoder.__call__'s C path, inlined (every received sample)
                if fast is not None and b.startswith(fast[0]):
                    try:
                        sample = fast[1](b)
                    except _MS_ERRORS:
                        sample = dec(b)
                else:
                    sample = dec(b)
            except SampleError as e:
                msg = str(e)
                pre = topic.suffix + ": "
                self._reject(f"{key}: {msg[len(pre):] if msg.startswith(pre) else msg}")
                return None
            # a key of this vehicle's declared topics is followed always; others (another role name's
            # health, another vehicle's keys: anybody can put them) are guests, at most MAX_SEQ_KEYS
            self._count(key, sample["seq"], topic is _OTHER_HEALTH or not key.startswith(self._home))
            return _received(Received, (key, sample, _pc()))
        except Exception as e:  # never let an error vanish silently
            self._reject(f"{self.key}: error handling a sample: {type(e).__name__}: {e}")
            return None

    def _decode_batch(self, zs, b: bytes | None = None):
        """A batched subscriber's _decode: a batch's samples as a list of Received, each
        decoded, validated and counted as _decode does one that came alone (a rejected one
        is counted and left out, the rest kept); a batch that is not a msgpack array of
        payloads is rejected whole, by name; a wake-up token or a non-PUT as _decode."""
        if b is None:
            try:
                b = zs.payload.to_bytes()
            except Exception:
                b = None
        if not b:
            return Subscriber._decode(self, zs, b)
        try:
            payloads = decode_batch(b)
        except Exception as e:           # (msgspec's DecodeError, ValidationError)
            self._reject(f"{self.key}/{BATCH_CHUNK}: not a batch of samples (a msgpack array of payloads): "
                         f"{type(e).__name__}: {e}")
            return None
        out = []
        one = Subscriber._decode
        for p in payloads:
            it = one(self, zs, p) if p else None
            if it is None:
                if not p:
                    self._reject(f"{self.key}/{BATCH_CHUNK}: an empty payload in a batch")
                continue
            if type(it) is not int:
                out.append(it)
        return out or None

    def _count(self, key: str, seq: int, guest: bool = False) -> None:
        """Count a delivered sample and check its sequence number against the last one
        (``guest``: a key of no declared topic of this vehicle, see _decode).  After the
        ring overflowed, each key's first sample of the batch says what the ring threw
        away of that key (a subscription over several keys loses some of each)."""
        last_seq = self._last_seq
        last = last_seq.get(key)
        self._received += 1
        over = self._overflow and key not in self._overflow_seen
        if over:
            self._overflow_seen.add(key)
        if last is not None:
            if seq != last + 1:
                self._seq_jump(seq, last, over)
        else:
            if over and 0 < seq <= MAX_GAP:
                # the ring overflowed before this key's first sample was taken: what it threw away
                # were this publisher's samples before this one (counted from its first, seq 0; the
                # probe takes a first sample soon after it comes, so that a subscriber that joined a
                # publisher already running rarely gets here, see _Probe)
                self._dropped += seq
            if guest:
                guests = self._guests
                if len(guests) >= MAX_SEQ_KEYS:
                    self._forget_key()
                guests[key] = None
        last_seq[key] = seq

    def _forget_key(self) -> None:
        """A key expression matched more guest keys than MAX_SEQ_KEYS (forged samples, or a
        wildcard over many vehicles): stop following the guest seen first (said once)."""
        old = next(iter(self._guests))
        del self._guests[old]
        del self._last_seq[old]
        self._forgotten += 1
        if self._forgotten == 1:
            log.warning("%s: samples from more than %d keys of no declared topic of this vehicle (another "
                        "role name's health, another vehicle); the seq of the oldest of them is no longer "
                        "followed (their gaps are not counted)", self.key, MAX_SEQ_KEYS)

    def _seq_jump(self, seq: int, last: int, overflow: bool = False) -> None:
        """Count a sequence number that does not follow the last one (``overflow``: the
        first of its key after the ring overflowed: the samples missing were lost here)."""
        if seq > last + 1 + MAX_GAP:
            # more samples than a publisher sends in a quarter of an hour at 1 kHz, lost
            # between two of them: not a loss but another publisher (or a forged sample)
            self._resets += 1
            now = time.monotonic()
            if now - self._last_jump_log >= 1.0:      # at most once a second (forged samples can be many)
                self._last_jump_log = now
                log.warning("%s: seq jumped from %d to %d: counted as a new publisher, not as %d lost samples",
                            self.key, last, seq, seq - last - 1)
        elif seq > last + 1:
            if overflow:             # the ring channel was full: lost here, not upstream
                self._dropped += seq - last - 1
            else:
                self._gaps += seq - last - 1
        else:
            self._resets += 1

    def _on_sample(self, zs) -> None:        # callback mode, on Zenoh's thread
        with self._lock:
            it = self._decode(zs)
        if it is None or type(it) is int:
            return
        if self._callback is not None:
            try:
                self._callback(it.sample)
            except Exception as e:
                with self._lock:
                    self._reject(f"{self.key}: error handling a sample: {type(e).__name__}: {e}")
        elif type(it) is list:                  # (a batch's samples)
            for x in it:
                self._queue.push(x)
        else:
            self._queue.push(it)

    def _reject(self, msg: str) -> None:
        if len(msg) > MAX_MESSAGE:           # a bad sample's values quoted, not a flood of the log
            msg = f"{msg[:MAX_MESSAGE]}... ({len(msg)} characters)"
        self._rejected += 1
        self._last_error = msg
        now = time.monotonic()
        if now - self._last_log >= 1.0:
            extra = f" (+{self._suppressed} more rejected since the last message)" if self._suppressed else ""
            self._last_log = now
            self._suppressed = 0
            log.warning("rejected sample: %s%s", msg, extra)
        else:
            self._suppressed += 1

    # queue mode: the channel -> self._buf (holding self._take) ------------------
    def _keep(self, it: Received) -> None:
        buf = self._buf
        if len(buf) >= self._maxlen:
            if self._maxlen <= 0:
                self._dropped += 1
                return
            try:
                buf.popleft()
            except IndexError:   # the consumer took it meanwhile
                pass
            else:
                self._dropped += 1
        buf.append(it)

    def _pump(self) -> None:
        u = self._unsettled
        if u is not None:                # the sample the last blocking get_item returned uncounted
            self._unsettled = None
            self._count(*u)
        try_recv = self._try_recv
        cap = self._cap
        try:
            zs = try_recv()
            if zs is None:
                return
            got = []
            while zs is not None:
                got.append(zs)
                if len(got) >= cap:      # a ring's worth a call: a flood faster than the loop cannot hold it
                    break
                zs = try_recv()
        except Exception as e:           # the session closed
            log.debug("subscriber %s: %s", self.key, e)
            return
        if len(got) >= cap:
            self._overflow = True        # (for this batch: each key's first sample in it, see _count)
        try:
            for zs in got:
                it = self._decode(zs)
                if it is not None and type(it) is not int:   # not rejected, not a wake-up
                    if type(it) is list:                     # a batch's samples (batched)
                        for x in it:
                            self._keep(x)
                    else:
                        self._keep(it)
        finally:
            if self._overflow:
                self._overflow = False
                self._overflow_seen.clear()

    def _probe(self) -> bool:
        """The probe's look (_Probe): True once this subscriber follows a seq, is closed, or was
        made PROBE_FOR ago."""
        if self._closed or self._last_seq or time.monotonic() - self._made > PROBE_FOR:
            return True
        self._pump_nowait()
        return self._closed or bool(self._last_seq)

    def _pump_nowait(self) -> None:
        if self._ring is not None and self._take.acquire(blocking=False):
            try:
                self._pump()
            except Exception as e:
                log.debug("subscriber %s: %s", self.key, e)
            finally:
                self._take.release()

    def _wake(self, token: int) -> None:     # the waker's thread: end the wait `token`
        try:
            self._node.session.put(self._wake_key, b"", attachment=_WAKE + str(token).encode(),
                                   allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except Exception as e:
            log.debug("subscriber %s: wake-up failed: %s", self.key, e)

    # role thread ----------------------------------------------------------
    def get_item(self, timeout: float | None = None) -> Received | None:
        if self._ring is None:
            return self._queue.pop(timeout)
        buf = self._buf
        if buf:                                  # already decoded (a counter was read)
            try:
                return buf.popleft()
            except IndexError:
                pass
        if timeout is None:
            ok = self._take.acquire()
        else:
            t_end = time.perf_counter() + timeout
            ok = self._take.acquire(blocking=timeout > 0, timeout=timeout if timeout > 0 else -1)
        if not ok:
            return None
        try:
            self._pump()
            if buf:
                return buf.popleft()
            if timeout is not None and timeout <= 0:
                return None
            tok = next(_TOKENS)
            if timeout is not None:              # (a wait without one is not the waker's)
                self._deadline = t_end           # then the token, then _armed_at: see _Waker
                self._waiting = tok
                at = self._armed_at
                if (at is None or t_end < at) and not self._node._waker.arm(t_end, self):
                    return None
            recv = self._recv
            head, fast = self._fast or (None, None)
            while True:
                try:
                    zs = recv()                  # GIL released while blocked
                except Exception:                # session closed
                    return None
                try:
                    b = zs.payload.to_bytes()
                except Exception:
                    b = None                     # _decode names it
                if b and fast is not None and b.startswith(head):   # (a wake-up or a DELETE has no payload)
                    # the hot path: a clean sample of the one topic, counted (and its seq
                    # checked) on the next call, before anything else is taken from the
                    # channel, so that the loop has it a few statements after the wake-up
                    try:
                        sample = fast(b)
                    except Exception:            # a refused payload: _decode decides
                        pass
                    else:
                        key = self.key
                        self._unsettled = (key, sample["seq"])
                        return _received(Received, (key, sample, _pc()))
                it = self._decode(zs, b)
                if it is not None:
                    if type(it) is list:         # a batch's samples (batched): the first now, the rest next
                        for x in it[1:]:
                            self._keep(x)
                        return it[0]
                    if type(it) is not int:
                        return it
                    if it == tok:                # our deadline
                        return None
                    continue                     # someone else's (or a stale) wake-up
                if timeout is not None and time.perf_counter() >= t_end:
                    return None
        finally:
            self._waiting = None
            self._take.release()

    def get(self, timeout: float | None = None) -> dict | None:
        it = self.get_item(timeout)
        return None if it is None else it.sample

    def drain_items(self) -> list[Received]:
        if self._ring is None:
            return self._queue.drain()
        self._pump_nowait()
        buf = self._buf
        out = []
        try:
            while True:
                out.append(buf.popleft())
        except IndexError:
            return out

    def drain(self) -> list[dict]:
        return [it.sample for it in self.drain_items()]

    def latest(self) -> dict | None:
        items = self.drain_items()
        return items[-1].sample if items else None

    def pending(self) -> int:
        if self._ring is None:
            return len(self._queue)
        self._pump_nowait()
        return len(self._buf)

    def close(self) -> None:
        self._closed = True
        try:
            self._sub.undeclare()
        except Exception:
            pass


class RawSubscriber:
    def __init__(self, node: "Node", key_expr: str, callback=None, maxlen: int = 100000):
        self.key = key_expr
        self._queue = _Queue(maxlen)
        self._callback = callback
        self.received = 0
        self.rejected = 0
        self._sub = node.session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, zs) -> None:
        if zs.kind != _PUT or (zs.attachment is not None and _wake_token(zs) is not None):
            return
        item = RawSample(str(zs.key_expr), zs.payload.to_bytes(), time.time())
        self.received += 1
        if self._callback is not None:
            try:
                self._callback(item)
            except Exception as e:
                log.warning("raw subscriber %s: callback failed: %s: %s", self.key, type(e).__name__, e)
        else:
            self._queue.push(item)

    @property
    def dropped(self) -> int:
        return self._queue.dropped

    def get(self, timeout: float | None = None) -> RawSample | None:
        return self._queue.pop(timeout)

    def drain(self) -> list[RawSample]:
        return self._queue.drain()

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass


_OPEN_NODES: "weakref.WeakSet[Node]" = weakref.WeakSet()
_exit_hook_installed = False


def _close_open_nodes() -> None:
    for n in list(_OPEN_NODES):
        try:
            n.close()
        except Exception:
            pass


def _install_exit_hook() -> None:
    # Zenoh runs Python callbacks on non-daemon threads that live as long as the
    # session: an interpreter exiting with a session open would wait for them
    # forever.  threading's exit hooks run before those threads are joined.
    global _exit_hook_installed
    if _exit_hook_installed:
        return
    _exit_hook_installed = True
    reg = getattr(threading, "_register_atexit", None)
    if reg is not None:
        reg(_close_open_nodes)
    else:  # pragma: no cover
        import atexit
        atexit.register(_close_open_nodes)


class Node:
    """One role's presence on the bus."""

    def __init__(self, role: str, vehicle: str = "pirajuba", zenoh: Any = None,
                 config: dict | None = None, health_window: int = 1000, announce: bool | str = True):
        if not role or "/" in role or "*" in role:
            raise ValueError(f"role name {role!r} must be non-empty without '/' or '*'")
        self.role = role
        self.vehicle = vehicle
        self.config = dict(config or {})
        try:
            self._config_json = json.dumps(self.config)
        except (TypeError, ValueError) as e:
            raise ValueError(f"role {role}: config is not JSON-serialisable: {e}") from None
        self.zenoh_options = resolve_options(zenoh, role)
        self.health_topic = topics.HEALTH.get(role) or topics.health_topic(role)
        self._subs: list = []
        self._pubs: list[Publisher] = []
        self._presence_cbs: list[Callable[[str, bool], Any]] = []
        self._alive: set[str] = set()
        self._alive_cv = threading.Condition()
        self._odd_said: dict[str, float] = {}     # role -> when its odd config was last said
        self._closed = False
        self.health = HealthMeter(window=health_window, node=self)
        _install_exit_hook()
        self.session = open_session(self.zenoh_options)
        self._waker = _Waker(self.session)
        self._probe = _Probe()
        _OPEN_NODES.add(self)
        try:
            prefix = f"hil/{vehicle}/alive/"
            self._prefix = prefix
            self._live_sub = self.session.liveliness().declare_subscriber(
                prefix + "*", self._on_liveliness, history=True)
            self._token = self._queryable = None
            if announce is True:  # tools (topic echo, bench) stay invisible to the presence monitor
                self.announce()
            elif announce not in (False, "later"):
                raise ValueError(f"role {role}: announce={announce!r}: expected True, False or 'later'")
        except Exception:
            self.session.close()
            raise

    def announce(self) -> None:
        """Declare this role's config queryable and liveliness token (once).  A role
        made with ``announce="later"`` calls this when it has declared its
        subscriptions: whoever sees it alive may publish to it at once (Zenoh
        delivers one session's declarations in order)."""
        if self._token is not None:
            return
        if self._closed:
            raise RuntimeError(f"role {self.role}: announce() after close()")
        # HIL_WAIT_FOR=ROLE[,ROLE]: those first (hil up --record names the recorder).  Seeing a
        # role alive means this session knows its subscriptions (declared before its token, on
        # the same link), so every sample from here on reaches it.
        first = [r for r in os.environ.get(WAIT_FOR_ENV, "").split(",") if r and r != self.role]
        if first and not self.wait_for(first, WAIT_FOR_TIMEOUT):
            log.warning(f"role {self.role}: {', '.join(sorted(set(first) - self.alive()))} not alive after "
                        f"{WAIT_FOR_TIMEOUT:g} s ({WAIT_FOR_ENV}); announcing anyway")
        with self._alive_cv:
            twice = self.role in self._alive
        if twice:   # (seen once the links are up: a check at best, not a lock)
            log.warning(f"role {self.role}: another process on this bus holds it already "
                        f"({topics.alive_key(self.vehicle, self.role)}); two processes in one role confuse "
                        "every role's presence monitor (one going reads as the role lost): stop one, or give "
                        "this one another bus or vehicle name")
        # the queryable first: whoever sees the token can query at once
        self._queryable = self.session.declare_queryable(
            topics.config_key(self.vehicle, self.role), self._on_config_query)
        self._token = self.session.liveliness().declare_token(topics.alive_key(self.vehicle, self.role))
        with self._alive_cv:
            self._alive.add(self.role)

    # -- context manager ----------------------------------------------------
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- pub/sub -----------------------------------------------------------
    def publisher(self, topic: Topic, block: bool = False, express: bool = True, batch: float = 0.0,
                  batch_always: bool = False) -> Publisher:
        check_key_expr(topic.key(self.vehicle))      # KeyExprError (a ValueError), not Zenoh's ZError
        p = Publisher(self, topic, block=block, express=express, batch=batch, batch_always=batch_always)
        self._pubs.append(p)
        return p

    def flush_batches(self) -> None:
        """Send every batching publisher's pending batch (Publisher.flush)."""
        for p in self._pubs:
            p.flush()

    def subscribe(self, what: Topic | str, maxlen: int = 1024, callback=None, batched: bool = False) -> Subscriber:
        check_key_expr(what.key(self.vehicle) if isinstance(what, Topic) else str(what))
        s = Subscriber(self, what, maxlen=maxlen, callback=callback, batched=batched)
        self._subs.append(s)
        return s

    def subscribe_raw(self, key_expr: str, callback=None, maxlen: int = 100000) -> RawSubscriber:
        check_key_expr(key_expr)
        s = RawSubscriber(self, key_expr, callback=callback, maxlen=maxlen)
        self._subs.append(s)
        return s

    # -- presence ------------------------------------------------------------
    def _on_liveliness(self, zs) -> None:
        key = str(zs.key_expr)
        if not key.startswith(self._prefix):
            return
        role = key[len(self._prefix):]
        up = zs.kind == zenoh.SampleKind.PUT
        with self._alive_cv:
            changed = (role in self._alive) != up
            if up:
                self._alive.add(role)
            else:
                self._alive.discard(role)
            self._alive_cv.notify_all()
            cbs = list(self._presence_cbs)
        if changed:
            for cb in cbs:
                try:
                    cb(role, up)
                except Exception as e:
                    log.warning("presence callback failed: %s: %s", type(e).__name__, e)

    def alive(self) -> set[str]:
        with self._alive_cv:
            return set(self._alive)

    def wait_for(self, roles: Iterable[str], timeout: float) -> bool:
        want = set(roles)
        with self._alive_cv:
            return self._alive_cv.wait_for(lambda: want <= self._alive, timeout)

    def settle_links(self, quiet: float = 0.15, limit: float = 1.5) -> int:
        """Wait until this session's set of peers has not changed for ``quiet`` s (at most
        ``limit`` s) and return how many it has.  A tool beside a run links to the other
        tools there (hil record, hil topic echo) by gossip, a moment after it joined: no
        peer relays between two others.  One that puts once (hil fault) or from its start
        (hil replay) waits for those links first, so that they see what it puts."""
        info = self.session.info
        pc = time.monotonic
        end = pc() + limit
        last = set(map(str, info.peers_zid()))
        since = pc()
        while pc() < end:
            time.sleep(0.02)
            now = set(map(str, info.peers_zid()))
            if now != last:
                last, since = now, pc()
            elif pc() - since >= quiet:
                break
        return len(last)

    def wait_gone(self, roles: Iterable[str], timeout: float) -> bool:
        """Wait until none of `roles` is alive."""
        want = set(roles)
        with self._alive_cv:
            return self._alive_cv.wait_for(lambda: not (want & self._alive), timeout)

    def on_presence(self, callback: Callable[[str, bool], Any], current: bool = False) -> None:
        """callback(role, up) at every change of a role's presence (on Zenoh's thread).
        ``current``: first callback(role, True) for each role up now, under the lock the
        changes take, so that a role that came up before the callback was given (a token
        that reached the session as it opened) is not missed, nor told out of order.  The
        callback must not block (a queue put, an assignment): it runs on Zenoh's thread,
        and for ``current`` under that lock."""
        with self._alive_cv:
            self._presence_cbs.append(callback)
            if current:
                for role in sorted(self._alive):
                    try:
                        callback(role, True)
                    except Exception as e:
                        log.warning("presence callback failed: %s: %s", type(e).__name__, e)

    # -- config ------------------------------------------------------------
    def _on_config_query(self, query) -> None:
        try:
            query.reply(topics.config_key(self.vehicle, self.role), self._config_json)
        except Exception as e:
            log.warning("config query: reply failed: %s", e)

    def set_config(self, config: dict) -> None:
        js = json.dumps(config)  # raises before anything changes
        self.config = dict(config)
        self._config_json = js

    def query_config(self, role: str, timeout: float = 2.0) -> dict | None:
        replies = self.session.get(topics.config_key(self.vehicle, role), timeout=timeout)
        for reply in replies:
            ok = reply.ok
            if ok is None:
                continue
            try:
                cfg = json.loads(ok.payload.to_bytes())
            except ValueError as e:
                self._odd_config(role, f"is not JSON: {e}")
                return None
            if not isinstance(cfg, dict):        # a config is an object: anything else is not one
                self._odd_config(role, f"is a JSON {type(cfg).__name__}, expected an object")
                return None
            return cfg
        return None

    def _odd_config(self, role: str, what: str) -> None:
        """A peer's config that is not one: said at most once a second a role (asked every 50 ms)."""
        now = time.monotonic()
        if now - self._odd_said.get(role, -1e9) >= 1.0:
            self._odd_said[role] = now
            log.warning("config of %s %s: taken as no config", role, what)

    # -- lifetime ------------------------------------------------------------
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for p in self._pubs:              # what batching publishers hold: out before the session goes
            p.flush()
        try:
            self.health.publish_final()   # final counters, for a supervisor's report
        except Exception as e:
            log.debug("final health: %s", e)
        self._waker.close()
        self._probe.close()
        try:
            self.session.close()
        except Exception as e:
            log.debug("session close: %s", e)

    @property
    def closed(self) -> bool:
        return self._closed
