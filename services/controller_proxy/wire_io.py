"""Transports of the wire protocol and the robustness layer in front of the codec.

* :class:`UdpEndpoint` - a non-blocking UDP socket (bound to 127.0.0.1 by
  default) with an allow-list of senders, a size limit and a flood limit.
* :class:`PtySerial` - a pseudo-terminal the controller opens as a serial
  port (``/dev/pts/N``, optionally a symlink), output paced at the device's
  baud rate (8N1: 10 bits a byte).
* :class:`StreamFramer` - cuts a serial byte stream into messages.
* :class:`Inbox` - datagrams -> decoded, checked messages: allow-list, size,
  rate, decode, sequence (duplicates, reordering); every rejection counted by
  kind in a :class:`Counters` and logged with rate limiting.  A rejected
  datagram is dropped whole: nothing of it is ever applied.
"""
from __future__ import annotations

import collections
import errno
import ipaddress
import logging
import math
import os
import socket
import termios
import threading
import time
import tty
from dataclasses import dataclass

from protocols.wire import WireError, identify
from protocols.wire.codec import AsciiMessage, Message

log = logging.getLogger("hil.wire")


# kinds that are events, not rejections of what came in: traffic, and what the proxy itself did
# (a resync, a send that failed, a line-time queue that overflowed, simulator samples dropped
# for want of a clock step: said on the wire line, each by name, not in ``rejected``)
EVENTS = ("accepted", "sent", "resync", "send_error", "overflow", "send_only", "ticks", "ticks_unanswered",
          "ticks_skipped", "dropped", "mix_residual")
MIX_RESIDUAL = math.radians(0.5)   # rad (0.5 deg; a PWM microsecond is 0.1 deg): beyond, said


class Counters(dict):
    """Rejections (and a few events, EVENTS) by kind; a plain dict for the role's health."""

    def add(self, kind: str, n: int = 1) -> None:
        self[kind] = self.get(kind, 0) + n

    @property
    def rejected(self) -> int:
        return sum(v for k, v in self.items() if k not in EVENTS)


class RateLimitedLog:
    """At most one log line per kind per ``interval`` seconds, with the count suppressed."""

    def __init__(self, logger=log, interval: float = 1.0):
        self.logger = logger
        self.interval = interval
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warn(self, kind: str, text: str) -> bool:
        now = time.monotonic()
        if now - self._last.get(kind, -1e9) < self.interval:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1
            return False
        n = self._suppressed.pop(kind, 0)
        self._last[kind] = now
        self.logger.warning("%s%s", text, f" ({n} more {kind} suppressed)" if n else "")
        return True


class AllowList:
    """Senders accepted: IP addresses, networks ("192.168.0.0/24") or "*" for any."""

    def __init__(self, entries):
        self.any = False
        self.nets = []
        self._seen: dict[str, bool] = {}
        for e in entries or []:
            if e in ("*", "any"):
                self.any = True
                continue
            try:
                self.nets.append(ipaddress.ip_network(e, strict=False))
            except ValueError:
                # a host name: resolve once
                try:
                    self.nets.append(ipaddress.ip_network(socket.gethostbyname(e)))
                except OSError as err:
                    raise ValueError(f"allow entry {e!r}: the host name does not resolve ({err})") from None
        if not entries:
            self.any = True

    def __contains__(self, host: str) -> bool:
        if self.any:
            return True
        ok = self._seen.get(host)
        if ok is None:
            try:
                a = ipaddress.ip_address(host)
                ok = any(a in n for n in self.nets)
            except ValueError:
                ok = False
            if len(self._seen) < 4096:      # a flood of spoofed sources cannot grow it without bound
                self._seen[host] = ok
        return ok


MAX_SOURCES = 64    # senders an endpoint keeps a rate limit for, or trusts (the least recent are forgotten)
MAX_SEEN = 4096     # senders it remembers having heard from (each one's first datagram skips the shared limit)


def address_error(addr) -> str | None:
    """Why the UDP address (host, port) is not one of this network (None: it resolves)."""
    try:
        socket.getaddrinfo(addr[0], addr[1], type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as err:
        return str(err)
    return None


class TokenBucket:
    def __init__(self, rate: float, burst: float | None = None):
        self.rate = float(rate)
        self.burst = float(burst if burst is not None else max(20.0, rate / 10.0))
        self.tokens = self.burst
        self.t = time.monotonic()

    def take(self) -> bool:
        if self.rate <= 0:
            return True
        now = time.monotonic()
        self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class UdpEndpoint:
    """A UDP socket of the wire protocol.  ``recv()`` never blocks and returns
    only datagrams that passed the allow-list, size and flood checks."""

    def __init__(self, local=("127.0.0.1", 0), remote=None, allow=("127.0.0.1",), max_size=1024,
                 max_rate=0.0, name="udp", counters: Counters | None = None, logger: RateLimitedLog | None = None):
        self.name = name
        self.allow = AllowList(list(allow) if allow is not None else [])   # (ValueError: before any socket)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(tuple(local))
        self.sock.setblocking(False)
        self.remote = tuple(remote) if remote else None
        self.max_size = int(max_size)
        # the flood limit: a token bucket per sender (address and port), and one shared by every
        # sender that has not yet sent a good message (but for its very first datagram); a sender
        # that has (the real controller: Inbox.accept says so) is past the shared one.  A flood,
        # from one port or from many, is held to about max_rate in all without taking the
        # controller's datagrams with it.
        self.max_rate = float(max_rate or 0.0)
        self.buckets: collections.OrderedDict = collections.OrderedDict()
        self.trusted: collections.OrderedDict = collections.OrderedDict()
        self.seen: collections.OrderedDict = collections.OrderedDict()
        self.shared = TokenBucket(self.max_rate) if self.max_rate else None
        self._buf = bytearray(max(self.max_size + 1, 2048))
        self.counters = counters if counters is not None else Counters()
        self.log = logger or RateLimitedLog()

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, data: bytes, addr=None) -> bool:
        to = addr or self.remote
        if to is None:
            return False
        try:
            self.sock.sendto(data, to)
            self.counters.add("sent")
            return True
        except OSError as e:   # ECONNREFUSED from an earlier ICMP, ENOBUFS, EAGAIN
            self.counters.add("send_error")
            self.log.warn("send_error", f"{self.name}: send to {to[0]}:{to[1]} failed: {e}")
            return False

    def _reject(self, kind: str, text: str) -> None:
        self.counters.add(kind)
        self.log.warn(kind, f"{self.name}: rejected ({kind}): {text}")

    def trust(self, addr) -> None:
        """`addr` sent a message that decoded: its datagrams skip the shared flood limit."""
        self.trusted[addr] = True
        self.trusted.move_to_end(addr)
        if len(self.trusted) > MAX_SOURCES:
            self.trusted.popitem(last=False)

    def _admit(self, addr) -> bool:
        if not self._bucket(addr).take():
            return False
        if addr in self.trusted:
            return True
        if addr not in self.seen:        # a sender's first datagram: its chance to prove itself
            self.seen[addr] = True
            if len(self.seen) > MAX_SEEN:
                self.seen.popitem(last=False)
            return True
        return self.shared.take()

    def _bucket(self, addr) -> TokenBucket:
        b = self.buckets.get(addr)
        if b is None:
            b = self.buckets[addr] = TokenBucket(self.max_rate)
            if len(self.buckets) > MAX_SOURCES:      # the least recently heard from goes
                self.buckets.popitem(last=False)
        else:
            self.buckets.move_to_end(addr)
        return b

    def recv(self) -> list[tuple[bytes, tuple[str, int], float]]:
        out = []
        buf = self._buf
        while True:
            try:
                # MSG_TRUNC: the datagram's real length, also when it is longer than the buffer
                n, addr = self.sock.recvfrom_into(buf, len(buf), socket.MSG_TRUNC)
                data = bytes(buf[:min(n, len(buf))])
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue     # ICMP port unreachable of an earlier send
            except OSError as e:
                if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    break
                raise
            t_rx = time.perf_counter()
            if addr[0] not in self.allow:
                self._reject("sender", f"{addr[0]}:{addr[1]} is not on the allow-list")
                continue
            if n > self.max_size:
                self._reject("oversized", f"{n} bytes from {addr[0]}:{addr[1]}, at most {self.max_size}")
                continue
            if self.max_rate > 0 and not self._admit(addr):
                self._reject("rate_limited", f"more than {self.max_rate:g} datagrams/s from {addr[0]}:{addr[1]}")
                continue
            out.append((data, addr, t_rx))
        return out

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


class PtySerial:
    """A pseudo-terminal serial device.  The controller opens ``port`` (or the
    ``link`` symlink) like a serial port; what we ``write`` leaves at the baud
    rate (10 bits a byte, 8N1).  Messages that would queue more than
    ``max_queue_s`` of line time are dropped whole (the device's UART would
    overrun) and counted as ``overflow``."""

    def __init__(self, baud: int = 9600, name: str = "pty", link: str | None = None,
                 counters: Counters | None = None, max_queue_s: float = 1.0):
        self.name = name
        self.baud = int(baud)
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        attrs = termios.tcgetattr(self.slave)
        speed = getattr(termios, f"B{self.baud}", None)
        if speed is not None:
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(self.slave, termios.TCSANOW, attrs)
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self.slave)
        self.link = link
        if link:
            try:
                os.unlink(link)
            except FileNotFoundError:
                pass
            os.symlink(self.port, link)
        self.counters = counters if counters is not None else Counters()
        self.max_queue = max(64, int(max_queue_s * self.baud / 10)) if self.baud else 1 << 20
        self._q: collections.deque[bytes] = collections.deque()
        self._queued = 0
        self._cv = threading.Condition()
        self._stop = False
        self._th = threading.Thread(target=self._pump, name=f"pty-{name}", daemon=True)
        self._th.start()

    def write(self, data: bytes) -> bool:
        with self._cv:
            if self._queued + len(data) > self.max_queue:
                self.counters.add("overflow")
                return False
            self._q.append(bytes(data))
            self._queued += len(data)
            self._cv.notify()
        return True

    def _pump(self):
        t_next = time.perf_counter()
        while True:
            with self._cv:
                while not self._q and not self._stop:
                    self._cv.wait(0.5)
                if self._stop:
                    return
                data = self._q.popleft()
                self._queued -= len(data)
            if self.baud:
                now = time.perf_counter()
                t_next = max(t_next, now)
                if t_next > now:
                    time.sleep(t_next - now)
                t_next += len(data) * 10.0 / self.baud     # 8N1: start + 8 data + stop bits
            try:
                n = os.write(self.master, data)
                self.counters.add("sent")
                if n < len(data):
                    self.counters.add("overflow")
            except BlockingIOError:
                self.counters.add("overflow")   # nobody reads the port: the bytes are lost, as on a wire
            except OSError:
                if self._stop:
                    return
                self.counters.add("send_error")

    def read(self) -> bytes:
        """What the controller wrote to the device (commands), non-blocking."""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def pending(self) -> int:
        with self._cv:
            return self._queued

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._th.join(timeout=2.0)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link:
            try:
                os.unlink(self.link)
            except OSError:
                pass


class StreamFramer:
    """Cut a serial byte stream into messages of ``messages`` (ASCII by the end
    marker, binary by the sync word and the frame length).  Bytes before a
    known message head are skipped and counted as ``unknown_message``."""

    def __init__(self, messages: list[Message], max_buffer: int = 4096, counters: Counters | None = None):
        self.messages = messages
        self.buf = bytearray()
        self.max_buffer = max_buffer
        self.counters = counters if counters is not None else Counters()
        self.heads = sorted({m.ident[:1] for m in messages if m.ident})

    def feed(self, data: bytes) -> list[bytes]:
        self.buf += data
        out = []
        while self.buf:
            starts = [i for i in (self.buf.find(h) for h in self.heads) if i >= 0]
            if not starts:
                self.counters.add("unknown_message") if len(self.buf) else None
                self.buf.clear()
                break
            i = min(starts)
            if i:
                self.counters.add("unknown_message")
                del self.buf[:i]
            try:
                m = identify(self.messages, bytes(self.buf))
            except WireError as e:
                if e.kind == "truncated":
                    break
                del self.buf[:1]
                self.counters.add("unknown_message")
                continue
            if isinstance(m, AsciiMessage):
                j = self.buf.find(m.end.encode(), len(m.ident))
                if j < 0:
                    if len(self.buf) > m.max_length:
                        del self.buf[:1]
                        self.counters.add("oversized")
                        continue
                    break
                n = j + len(m.end)
            else:
                n = m.size
                if len(self.buf) < n:
                    break
            out.append(bytes(self.buf[:n]))
            del self.buf[:n]
        if len(self.buf) > self.max_buffer:
            self.counters.add("oversized")
            self.buf.clear()
        return out


class SeqTracker:
    """Duplicates and reordering of a sequence number that wraps at ``modulus``.

    A seq a few behind the last (at most ``reorder``) was reordered by the network. One far
    behind is a sender that restarted when it is near 0 (below ``restart``: a controller
    counts from 0 again), or when the next message follows it (a restart from anywhere);
    otherwise it is an old datagram come late, refused as reordered like the rest (before,
    any jump back of more than 64 was taken as a restart, so a datagram a second old was
    applied as the newest command)."""

    def __init__(self, modulus: int, restart: int = 64, reorder: int = 8):
        self.mod = int(modulus)
        self.restart = restart
        self.reorder = reorder
        self.last = None
        self.last_seen = None       # the seq before the last resync
        self.pending = None         # a far-back seq not near 0: a restart if the next one follows it

    def check(self, seq: int) -> str | None:
        if self.last is None:
            self.last = seq
            return None
        d = (seq - self.last) % self.mod
        if d == 0:
            return "duplicate"
        if d > self.mod // 2:
            pending, self.pending = self.pending, None
            if self.mod - d <= self.reorder:
                return "reordered"
            if seq < self.restart or (pending is not None and (seq - pending) % self.mod == 1):
                self.last_seen = self.last
                self.last = seq
                return "resync"
            self.pending = seq
            return "reordered"
        self.pending = None
        self.last = seq
        return None


@dataclass
class Accepted:
    message: Message
    values: dict          # wire values
    sample: dict          # sample fields (SI)
    addr: tuple
    t_rx: float


class Inbox:
    """Every check between a socket and the bus, for one endpoint."""

    def __init__(self, profile, endpoint: str, transport: UdpEndpoint, direction: str = "receive",
                 counters: Counters | None = None, logger: RateLimitedLog | None = None):
        self.profile = profile
        self.endpoint = endpoint
        self.transport = transport
        self.direction = direction
        self.counters = counters if counters is not None else transport.counters
        self.log = logger or transport.log
        self.seq: dict[tuple, SeqTracker] = {}
        self.last_error: str | None = None

    def _reject(self, kind: str, text: str):
        self.counters.add(kind)
        self.last_error = text
        self.log.warn(kind, f"{self.endpoint}: rejected ({kind}): {text}")

    def accept(self, data: bytes, addr=("127.0.0.1", 0), t_rx: float | None = None) -> Accepted | None:
        try:
            m, values = self.profile.decode(self.endpoint, data, self.direction)
            sample = m.to_sample(values)
        except WireError as e:
            self._reject(e.kind, f"{str(e)} (from {addr[0]}:{addr[1]})")
            return None
        if m.mix_residual > MIX_RESIDUAL:
            # taken (the nearest command the mix can give), but not all of it: counted and said
            self.counters.add("mix_residual")
            self.log.warn("mix_residual", f"message {m.name!r}: its {', '.join(m.mix_out)} are no "
                                          f"{', '.join(m.mix_in)} the mix can give (up to {m.mix_residual:.3g} rad, "
                                          f"{math.degrees(m.mix_residual):.1f} deg, off): the nearest, "
                                          f"by least squares, applied (from {addr[0]}:{addr[1]})")
        if m.seq_field is not None:
            f = m.seq_field
            mod = int(f.max) + 1 if f.max is not None else 1 << 16
            # per sending host, not per (host, port): the same seq from a second port is a duplicate
            tr = self.seq.setdefault((m.name, addr[0]), SeqTracker(mod))
            r = tr.check(int(values[f.name]))
            if r in ("duplicate", "reordered"):
                self._reject(r, f"message {m.name!r} seq {values[f.name]} after {tr.last} (from {addr[0]}:{addr[1]})")
                return None
            if r == "resync":
                self.counters.add("resync")
                self.log.warn("resync", f"message {m.name!r} seq {values[f.name]} after {tr.last_seen}: a jump "
                                        f"back, taken as the sender restarting (from {addr[0]}:{addr[1]})")
        self.counters.add("accepted")
        trust = getattr(self.transport, "trust", None)
        if trust is not None:
            trust(addr)                  # a sender of good messages: past the shared flood limit from now on
        return Accepted(m, values, sample, addr, t_rx if t_rx is not None else time.perf_counter())

    def poll(self) -> list[Accepted]:
        out = []
        for data, addr, t_rx in self.transport.recv():
            a = self.accept(data, addr, t_rx)
            if a is not None:
                out.append(a)
        return out
