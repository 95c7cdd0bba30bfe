"""The controller_proxy speaking the wire: sensor samples -> the profile's
messages, the controller's actuator messages -> topics.ACTUATOR_CMD.

:class:`WireProxy` is the bus-free core (used by the role, the tests and the
benchmark).  One control cycle ("tick") per simulator step:

1. every sensor sample received is turned into the messages of the endpoints
   that carry its topic (at most ``rate_hz`` of each, in simulation time) and
   sent at once;
2. at the step's clock sample the proxy sends the *tick message* (by default
   the actuator node's ``act_status``, built from the step's actuator state):
   the main unit's control cycle is paced by its actuator node;
3. the controller's ``act_cmd`` arriving after it is decoded, checked
   (:class:`~services.controller_proxy.wire_io.Inbox`) and becomes an
   ACTUATOR_CMD sample with ``k`` = the step of the latest tick sent and
   ``source = "wire"``.

Operator commands (topics.COMMAND) go to the controller over the base link
message when simulation time reaches their ``t`` (so lockstep runs repeat),
and the active one is repeated every ``command_repeat`` s of simulation time.
A command outside the vehicle's envelope, or one the base link message cannot
carry (a mode its enumeration lacks, a value that is not finite or beyond the
message's limits), is refused whole when it arrives
(:meth:`WireProxy.on_command`): counted as ``command``, logged, listed with
its reason in the role's config (``operator_refusals``, which the base reads)
and the previous command stays active.

:func:`run_wire` is the Zenoh loop of the role in wire mode; with
``controller = "stand_in"`` it starts the reference controller as its own
process (``python -m services.controller_proxy.wire_controller``) speaking
only the wire protocol; with ``controller = "external"`` it talks to a real
embedded computer at the addresses of the profile (or the config's
``[controller_proxy.wire.endpoints.NAME]`` overrides).  The stand-in is part
of the role: if it exits while the role runs (not in the role's own stop),
the role ends with :data:`EXIT_STAND_IN` and an error naming it and its exit
status, so that its supervisor sees the role die.
"""
from __future__ import annotations

import bisect
import json
import logging
import math
import os
import select
import signal
import subprocess
import sys
import time

from protocols import topics
from protocols.wire import Profile, WireError, load_profile
from .operator import OperatorLedger
from .wire_io import Counters, Inbox, PtySerial, RateLimitedLog, UdpEndpoint

log = logging.getLogger("hil.wire")


def command_fault(profile: Profile, m, sample: dict, temperature: float | None = None) -> str | None:
    """Why message `m` of `profile` (its base link message) cannot carry this operator
    command (None: it can).  The command is encoded once, as it would go out: a mode
    the profile's enumeration does not have, a value that is not finite or beyond the
    message's limits, a missing field..."""
    try:
        t = float(sample.get("t", 0.0))
        if not math.isfinite(t):
            return f"t = {sample.get('t')!r} is not finite"
        temp = float(profile.context.get("temperature", 20.0)) if temperature is None else temperature
        try:
            tc = profile.time_context(t)
        except (ValueError, OverflowError) as e:
            return f"t = {t!r} s: beyond what the profile's clock can carry ({e})"
        ctx = dict(tc, seq=0, temperature=temp, k=0)
        m.encode(m.from_sample(sample, ctx, saturate=False))    # as given or not at all
    except (WireError, ValueError, TypeError, OverflowError) as e:
        return str(e)
    return None


def command_message(profile: Profile, name: str = "cmd"):
    """The message `name` when an endpoint of `profile` sends it (the base link), else None."""
    for e in profile.endpoints.values():
        if name in e.send:
            return profile.messages[name]
    return None


class WireProxy:
    def __init__(self, profile: Profile, tick_message: str = "act_status", command_message: str = "cmd",
                 pty_links: dict | None = None, command_repeat: float = 1.0, logger=None, envelope=None):
        self.profile = profile
        self.counters = Counters()
        self.log = RateLimitedLog(logger or log)
        self.transports: dict[str, object] = {}
        self.inboxes: dict[str, Inbox] = {}
        self.trace = None
        try:
            for name, e in profile.endpoints.items():
                if e.transport == "pty":
                    self.transports[name] = PtySerial(e.baud, name, (pty_links or {}).get(name), self.counters)
                else:
                    try:
                        ep = UdpEndpoint(e.local, e.remote, e.allow, e.max_size, e.max_rate, name,
                                         self.counters, self.log)
                    except OSError as err:       # name the endpoint and the address it could not take
                        host, port = e.local if e.local else ("?", "?")
                        raise OSError(err.errno, f"endpoint {name!r}: cannot bind local {host}:{port}: "
                                                 f"{err.strerror or err}") from None
                    self.transports[name] = ep
                    if e.receive:
                        self.inboxes[name] = Inbox(profile, name, ep, "receive", self.counters, self.log)
        except Exception:
            self.close()
            raise
        # the UDP endpoints that only send: what arrives there is drained and counted (poll)
        self.send_only = [(n, tr) for n, tr in self.transports.items()
                          if n not in self.inboxes and isinstance(tr, UdpEndpoint)]
        self.routes: dict[str, list] = {}          # topic suffix -> [(endpoint, message)]
        self.tick = None
        self.command = None
        for name, e in profile.endpoints.items():
            for mn in e.send:
                m = profile.messages[mn]
                if mn == tick_message:
                    self.tick = (name, m)
                elif mn == command_message:
                    self.command = (name, m)
                elif m.topics:
                    self.routes.setdefault(m.topics[0], []).append((name, m))
        self.cache: dict[str, dict] = {}
        self.seq: dict[str, int] = {}
        self.last_t: dict[str, float] = {}
        self.k: int | None = None           # step of the latest tick sent
        self._tick_answered = False         # an actuator message came since the latest tick
        self.t: float | None = None
        self.t_tick = 0.0                   # perf_counter of the latest tick sent
        self.last_wait = 0.0
        self.temperature = float(profile.context.get("temperature", 20.0))
        self.pending_cmds: list[tuple[float, dict]] = []
        self.active_cmd: dict | None = None
        self.command_repeat = command_repeat
        self.envelope = envelope            # the vehicle's (services.base.scenario.Envelope), or None
        self.refusal: str | None = None     # why on_command refused the last command it refused
        self.t_cmd_sent: float | None = None
        self._time_ctx: tuple[float, dict] | None = None
        # HIL_WIRE_TRACE=FILE: every message sent and accepted, one line each (k, direction, endpoint, bytes)
        tr = os.environ.get("HIL_WIRE_TRACE")
        self.trace = open(tr, "w") if tr else None

    # -- outbound -----------------------------------------------------------
    def _ctx(self, name: str, t: float) -> dict:
        s = self.seq.get(name, 0)
        f = self.profile.messages[name].seq_field
        mod = int(f.max) + 1 if f is not None and f.max is not None else 1 << 16
        self.seq[name] = (s + 1) % mod
        tc = self._time_ctx
        if tc is None or tc[0] != t:          # one date-time computation per step, not per message
            tc = self._time_ctx = (t, self.profile.time_context(t))
        c = dict(tc[1])
        c.update(seq=s, temperature=self.temperature, k=self.k if self.k is not None else 0)
        return c

    def _send(self, endpoint: str, m, sample: dict, t: float) -> bool:
        try:
            data = m.encode(m.from_sample(sample, self._ctx(m.name, t)))
        except (WireError, ValueError, TypeError, OverflowError) as e:   # a sample the message cannot carry
            self.counters.add("encode_error")
            self.log.warn("encode_error", f"cannot encode {m.name!r} from the sample: {e}")
            return False
        tr = self.transports[endpoint]
        if self.trace:
            self.trace.write(f"{self.k} > {endpoint} {data!r}\n")
        return tr.send(data) if isinstance(tr, UdpEndpoint) else tr.write(data)

    def topics_in(self) -> list[str]:
        """The topics the profile's outbound messages are built from (the tick's too)."""
        out: list[str] = []
        for e in self.profile.endpoints.values():
            for mn in e.send:
                for tp in self.profile.messages[mn].topics:
                    if tp not in out:
                        out.append(tp)
        return out

    def on_sample(self, suffix: str, sample: dict) -> int:
        """A sample from the bus; returns how many messages went out."""
        self.cache[suffix] = sample
        return self._route(suffix, sample)

    def on_samples(self, batch: list[tuple[str, dict]]) -> int:
        """A step's samples, taken together: every one is cached first, so that a
        message built from several topics carries this step's value of each, then
        each is routed in order.  Returns how many messages went out."""
        for suffix, sample in batch:
            self.cache[suffix] = sample
        return sum(self._route(suffix, sample) for suffix, sample in batch)

    def _route(self, suffix: str, sample: dict) -> int:
        n = 0
        t = float(sample.get("t", self.t or 0.0))
        for endpoint, m in self.routes.get(suffix, ()):
            rate = self.profile.endpoints[endpoint].rate_hz
            key = f"{endpoint}/{m.name}"
            # paced in simulation time; a time earlier than the last one sent (a new run, a stale
            # sample from the last one) is not "too soon": it restarts the pacing
            if rate > 0 and key in self.last_t and 0.0 <= t - self.last_t[key] < 1.0 / rate - 1e-9:
                continue
            merged = {}
            for tp in reversed(m.topics):
                part = sample if tp == suffix else self.cache.get(tp)
                if part is None:
                    break
                merged.update(part)
            else:
                if self._send(endpoint, m, merged, t):
                    self.last_t[key] = t
                    n += 1
        return n

    def check_command(self, sample: dict) -> str | None:
        """Why the base link message cannot carry this operator command (None: it can).
        The command is encoded once, as it would go out: a mode the profile's
        enumeration does not have, a value that is not finite, a missing field..."""
        if self.envelope is not None:
            why = self.envelope.command_fault(sample)
            if why is not None:
                return f"outside the vehicle's envelope: {why}"
        if self.command is None:
            return None
        return command_fault(self.profile, self.command[1], sample, self.temperature)

    def on_command(self, sample: dict, key: str | None = None) -> bool:
        """An operator command; goes out when simulation time reaches its t.
        One the base link message cannot carry is refused whole (counted as
        ``command``, logged with what was wrong and ``key``, the sample's key
        expression): it never becomes the active command, the previous one stays."""
        why = self.refusal = self.check_command(sample)
        if why is not None:
            self.counters.add("command")
            self.log.warn("command", f"operator command refused ({key or topics.COMMAND.suffix}, "
                                     f"t={sample.get('t')!r}): {why}; the active command stays")
            return False
        self.pending_cmds.append((float(sample.get("t", 0.0)), dict(sample)))
        self.pending_cmds.sort(key=lambda x: x[0])
        return True

    def _flush_commands(self, t: float) -> None:
        if self.command is None:
            return
        due = False
        while self.pending_cmds and self.pending_cmds[0][0] <= t + 1e-9:
            self.active_cmd = self.pending_cmds.pop(0)[1]
            due = True
        if self.active_cmd is None:
            return
        if due or self.t_cmd_sent is None or t - self.t_cmd_sent >= self.command_repeat - 1e-9 or t < self.t_cmd_sent:
            if self._send(self.command[0], self.command[1], self.active_cmd, t):
                self.t_cmd_sent = t

    def new_operator_session(self) -> None:
        """A new operator (a base restarted): the old one's pending and active commands go."""
        self.pending_cmds.clear()
        self.active_cmd = None
        self.t_cmd_sent = None

    def new_run_at(self, t: float) -> bool:
        """True (and the last run's cached samples and pacing dropped) when simulation
        time `t` of the clock is earlier than the latest step's: a new run.  The Zenoh
        loop asks before it routes a step's samples, so that they are this run's."""
        if self.t is None or t >= self.t - 1e-9:
            return False
        self.log.logger.info(f"simulation time went back ({self.t:.3f} -> {float(t):.3f} s): a new run, the "
                             "cached samples of the last one dropped")
        self.cache.clear()
        self.last_t.clear()
        self.t = float(t)
        return True

    def step(self, k: int, t: float) -> bool:
        """The step's control cycle: operator command if due, then the tick message."""
        self.new_run_at(t)
        self.t = float(t)
        self._flush_commands(self.t)
        if int(k) != self.k:
            # the wire's messages carry no step number: an answer to the last tick that comes after
            # this one is taken as this one's, so the simulator cannot see it late; a tick with no
            # answer at all before the next one is counted here (one answering the tick before,
            # once per tick, cannot be told from one in time)
            if self.k is not None:           # the tick before this one: answered in time?
                self.counters.add("ticks")
                if not self._tick_answered:
                    self.counters.add("ticks_unanswered")
            self._tick_answered = False
        self.k = int(k)
        self.t_tick = time.perf_counter()
        if self.tick is None:
            return False
        endpoint, m = self.tick
        s = self.cache.get(m.topics[0]) if m.topics else {}
        if s is None:
            return False
        return self._send(endpoint, m, s, self.t)

    # -- inbound ------------------------------------------------------------
    def poll(self) -> list[dict]:
        """ACTUATOR_CMD samples (without t/seq) of every accepted actuator message."""
        out = []
        for name, tr in self.send_only:
            # an endpoint that only sends reads nothing: what arrives there is counted, not left to pile up
            # (a device's own writes, say a main unit configuring its compass at boot: counted, not an error)
            for _, addr, _ in tr.recv():
                if not self.counters.get("send_only"):
                    self.log.logger.info(f"endpoint {name!r} only sends: what arrives there (first from "
                                         f"{addr[0]}:{addr[1]}) is counted as send_only and not read")
                self.counters.add("send_only")
        for ib in self.inboxes.values():
            for a in ib.poll():
                if self.trace:
                    self.trace.write(f"{self.k} < {ib.endpoint} {a.message.name} {a.values!r}\n")
                if a.message.topics and a.message.topics[0] == topics.ACTUATOR_CMD.suffix:
                    s = {n: a.sample.get(n, 0.0) for n in ("delta_r", "delta_e", "delta_a", "prop_rps")}
                    if not all(math.isfinite(v) for v in s.values()):
                        self.counters.add("non_numeric")
                        continue
                    s["k"] = self.k if self.k is not None else 0
                    s["source"] = "wire"
                    out.append(s)
                    self._tick_answered = True
        return out

    def fds(self) -> list[int]:
        return [ib.transport.fileno() for ib in self.inboxes.values()]

    def wait(self, timeout: float) -> list[dict]:
        """Poll, waiting up to ``timeout`` s for the first actuator message."""
        self.last_wait = 0.0                # s spent blocked in select (not task execution time)
        got = self.poll()
        if got or timeout <= 0:
            return got
        deadline = time.perf_counter() + timeout
        fds = self.fds()
        while not got:
            left = deadline - time.perf_counter()
            if left <= 0:
                break
            t0 = time.perf_counter()
            r, _, _ = select.select(fds, [], [], left)
            self.last_wait += time.perf_counter() - t0
            if r:
                got = self.poll()
        return got

    def addresses(self) -> dict:
        """Where each endpoint is: {"udp": (host, port)} or {"pty": path}."""
        out = {}
        for n, tr in self.transports.items():
            out[n] = {"pty": tr.port} if isinstance(tr, PtySerial) else {"udp": list(tr.address)}
        return out

    def set_remote(self, endpoint: str, addr) -> None:
        tr = self.transports[endpoint]
        if isinstance(tr, UdpEndpoint):
            tr.remote = (addr[0], int(addr[1]))

    def close(self) -> None:
        for tr in self.transports.values():
            tr.close()
        if self.trace:
            self.trace.close()
            self.trace = None


# -- the stand-in controller process ------------------------------------------------
def start_stand_in(proxy: WireProxy, profile: str = "pirajuba", rate: float = 100.0, gains: dict | None = None,
                   vehicle_file: str | None = None, log_level: str = "WARNING", timeout: float = 60.0,
                   env: dict | None = None, extra: list[str] | None = None,
                   new_session: bool = False) -> subprocess.Popen:
    """Start ``python -m services.controller_proxy.wire_controller`` wired to
    ``proxy``'s sockets (it binds free ports and reports them on stdout).
    By default it stays in the caller's process group (a supervisor that
    kills the role's group ends it too) and it exits by itself when its
    parent goes away."""
    argv = [sys.executable, "-m", "services.controller_proxy.wire_controller",
            "--profile", str(profile), "--peer", json.dumps(proxy.addresses()), "--rate", str(rate),
            "--log-level", log_level]
    if gains:
        argv += ["--gains", json.dumps(gains)]
    if vehicle_file:
        argv += ["--vehicle-file", str(vehicle_file)]
    argv += extra or []
    p = subprocess.Popen(argv, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, env=env,
                         start_new_session=new_session, text=True)
    t0 = time.monotonic()
    line = ""
    while time.monotonic() - t0 < timeout:
        r, _, _ = select.select([p.stdout], [], [], 0.2)
        if r:
            line = p.stdout.readline()
            if line.startswith("WIRE-READY "):
                break
            if not line:
                break
        if p.poll() is not None:
            break
    if not line.startswith("WIRE-READY "):
        stop_process(p)
        raise RuntimeError(f"the wire controller did not start (exit {p.returncode}); last line {line!r}")
    for name, a in json.loads(line[len("WIRE-READY "):]).items():
        if "udp" in a:
            proxy.set_remote(name, a["udp"])
    return p


def stop_process(p: subprocess.Popen | None, grace: float = 3.0) -> None:
    if p is None or p.poll() is not None:
        return
    own_group = os.getpgid(p.pid) == p.pid if p.poll() is None else False

    def sig(s):
        try:
            os.killpg(p.pid, s) if own_group else p.send_signal(s)
        except ProcessLookupError:
            pass
    sig(signal.SIGTERM)
    try:
        p.wait(grace)
    except subprocess.TimeoutExpired:
        sig(signal.SIGKILL)
        p.wait(2.0)
    if p.stdout:
        p.stdout.close()


# -- the role's loop in wire mode ---------------------------------------------------
WIRE_KEYS = {"profile", "controller", "endpoints", "tick_message", "command_message", "pty_links",
             "answer_wait", "command_repeat", "sources"}


# sensors a [controller_proxy.wire] sources entry may name: the simulated ones, and those
# the motion platform carries for real (platform/sensors/NAME topics)
SIMULATED_SENSORS = tuple(sorted(t.suffix.rsplit("/", 1)[-1] for t in topics.REGISTRY.topics.values()
                                 if t.role == "simulator" and t.suffix.startswith("simulator/sensors/")))
PLATFORM_SENSORS = tuple(sorted(t.suffix.rsplit("/", 1)[-1] for t in topics.REGISTRY.topics.values()
                                if t.role == "platform" and t.suffix.startswith("platform/sensors/")))


def check_messages(prof, w: dict, where: str) -> None:
    """The tick and command messages [controller_proxy.wire] names are ones the profile's
    endpoints send (a wrong one left the operator's commands unsent, unsaid)."""
    sent = sorted({mn for e in prof.endpoints.values() for mn in e.send})
    for key, default in (("tick_message", "act_status"), ("command_message", "cmd")):
        name = w.get(key, default)
        if name not in sent:
            raise ValueError(f"{where}: controller_proxy.wire.{key} = {name!r}: no endpoint of profile "
                             f"{prof.name!r} sends it; expected one of {', '.join(sent)}")


def wire_config(rc_cfg: dict, where: str) -> dict:
    """Check ``[controller_proxy.wire]``; raise ValueError naming the key."""
    w = rc_cfg.get("wire", {})
    if not isinstance(w, dict):
        raise ValueError(f"{where}: controller_proxy.wire = {w!r}: expected a table")
    extra = set(w) - WIRE_KEYS
    if extra:
        raise ValueError(f"{where}: controller_proxy.wire: unknown keys {sorted(extra)}; expected {sorted(WIRE_KEYS)}")
    c = w.get("controller", "stand_in")
    if c not in ("stand_in", "external"):
        raise ValueError(f"{where}: controller_proxy.wire.controller = {c!r}: expected 'stand_in' or 'external'")
    for key, hi in (("answer_wait", 10.0), ("command_repeat", 3600.0)):
        if key in w:
            v = w[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v <= hi:
                raise ValueError(f"{where}: controller_proxy.wire.{key} = {v!r}: expected a number of seconds "
                                 f"in [0, {hi:g}]")
    if "profile" in w and not (isinstance(w["profile"], str) and w["profile"]):
        raise ValueError(f"{where}: controller_proxy.wire.profile = {w['profile']!r}: expected a profile name "
                         "or a path")
    eps = w.get("endpoints", {})
    if not isinstance(eps, dict) or any(not isinstance(v, dict) for v in eps.values()):
        raise ValueError(f"{where}: controller_proxy.wire.endpoints = {eps!r}: expected tables "
                         "[controller_proxy.wire.endpoints.NAME] with local, remote, allow")
    for key in ("tick_message", "command_message"):
        if key in w and not (isinstance(w[key], str) and w[key]):
            raise ValueError(f"{where}: controller_proxy.wire.{key} = {w[key]!r}: expected a message name of the profile")
    pl = w.get("pty_links", {})
    if not isinstance(pl, dict) or any(not isinstance(v, str) for v in pl.values()):
        raise ValueError(f"{where}: controller_proxy.wire.pty_links = {pl!r}: expected a table endpoint = "
                         "\"/path/of/a/link\"")
    src = w.get("sources", {})
    if not isinstance(src, dict) or any(v not in ("simulator", "platform") for v in src.values()):
        raise ValueError(f"{where}: controller_proxy.wire.sources = {src!r}: expected a table "
                         "sensor = 'simulator' | 'platform' (e.g. imu = 'platform')")
    for name, v in src.items():
        if v == "platform" and name not in PLATFORM_SENSORS:
            raise ValueError(f"{where}: controller_proxy.wire.sources.{name} = 'platform': the platform has no "
                             f"{name}; its real sensors are {', '.join(PLATFORM_SENSORS)}")
        if name not in SIMULATED_SENSORS:
            raise ValueError(f"{where}: controller_proxy.wire.sources.{name}: unknown sensor; expected one of "
                             f"{', '.join(SIMULATED_SENSORS)}")
    return w


def run_wire(args, d, log_, rc_cfg: dict) -> int:
    """The controller_proxy role with ``transport = "wire"`` (called by role.main)."""
    from protocols.wire import ProfileError
    from services.base.common import Stopper, zenoh_options
    from services.base.scenario import Envelope, ScenarioError
    from services.runtime.node import Node

    try:
        w = wire_config(rc_cfg, d.path)
    except ValueError as e:
        log_.error(str(e))
        return 2
    try:
        prof = load_profile(w.get("profile", "pirajuba"), overrides=w.get("endpoints"))
        check_messages(prof, w, str(d.path))
    except (ValueError, ProfileError) as e:      # as hil up's check says it: the file and the table
        log_.error(f"{d.path}: controller_proxy.wire: {e}" if "controller_proxy.wire" not in str(e) else str(e))
        return 2
    stand_in = w.get("controller", "stand_in") == "stand_in"
    if not stand_in:
        # an external controller with some endpoints moved off loopback and others left at the
        # profile's 127.0.0.1: those messages go to this machine, not to the embedded computer
        loop = [n for n, e in prof.endpoints.items() if e.remote and str(e.remote[0]).startswith("127.")]
        if loop and len(loop) < len(prof.endpoints):
            log_.warning(f"controller = 'external': endpoint(s) {', '.join(loop)} still send to "
                         f"{', '.join(sorted({f'{e.remote[0]}:{e.remote[1]}' for n, e in prof.endpoints.items() if n in loop}))} "
                         f"(the profile's loopback defaults) while the others go to the embedded computer; "
                         f"set controller_proxy.wire.endpoints.NAME.remote in {d.path} for each")
    if stand_in:
        # the stand-in runs on this machine: every socket on free loopback ports
        for e in prof.endpoints.values():
            e.local = ("127.0.0.1", 0)
    dt = 1.0 / d.rate
    answer_wait = float(w.get("answer_wait", min(0.02, 0.5 * dt) if d.clock == "realtime" else 0.05))
    try:
        envelope = Envelope.of(d.vehicle_file)      # operator commands outside it are refused whole
    except ScenarioError as e:
        log_.error(str(e))
        return 2
    try:
        proxy = WireProxy(prof, w.get("tick_message", "act_status"), w.get("command_message", "cmd"),
                          w.get("pty_links"), float(w.get("command_repeat", 1.0)), log_, envelope=envelope)
    except OSError as e:
        log_.error(f"cannot open the wire endpoints of profile {prof.name!r}: {e.strerror or e} (the profile's "
                   f"[endpoints.NAME] local, or controller_proxy.wire.endpoints.NAME.local in {d.path})")
        return 2
    except ValueError as e:          # an allow entry that does not resolve
        log_.error(f"cannot open the wire endpoints of profile {prof.name!r}: {e} (the profile's "
                   f"[endpoints.NAME] allow, or controller_proxy.wire.endpoints.NAME.allow in {d.path})")
        return 2
    child = None
    stopper = Stopper()
    try:
        if stand_in:
            try:
                child = start_stand_in(proxy, w.get("profile", "pirajuba"), d.rate, rc_cfg.get("gains"),
                                       d.vehicle_file, "INFO")
            except RuntimeError as e:
                log_.error(str(e))
                return 2
            log_.info(f"stand-in wire controller started (pid {child.pid})")
        for n, a in proxy.addresses().items():
            rem = getattr(proxy.transports[n], "remote", None)
            log_.info(f"wire endpoint {n}: {a} -> {rem if rem else '-'}")
        base_cfg = {"controller": "wire-stand-in" if stand_in else "wire-external", "profile": prof.name,
                    "dt": dt, "endpoints": proxy.addresses()}
        try:
            node = Node(role="controller_proxy", vehicle=d.vehicle, zenoh=zenoh_options(args, d, "controller_proxy"),
                        config={**base_cfg, **OperatorLedger().config(), "wire": dict(proxy.counters)},
                        announce="later")
        except Exception as e:
            log_.error(f"cannot open the Zenoh session: {e}")
            return 2
        with node:
            return _loop(node, proxy, d, stopper, base_cfg, answer_wait, child, log_,
                         sources=w.get("sources", {}))
    finally:
        stop_process(child)
        proxy.close()


PENDING_MAX = 10000
QUIET_AFTER = 1.0          # s of wall time without an answer, ticks going out -> a warning


class Silence:
    """One warning when the controller stops answering while ticks go out, one line
    when it answers again (the failsafe and the counters say it too, later)."""

    def __init__(self, log_, who: str, what: str, hint=None):
        self.log, self.who, self.what = log_, who, what
        self.hint = hint            # () -> str: what else to say (datagrams dropped by the allow-list)
        self.t_first = 0.0          # the first tick since the last answer
        self.t_tick = 0.0           # the latest tick
        self.n = 0
        self.warned = False

    def ticked(self) -> None:
        now = time.monotonic()
        if self.n == 0 or now - self.t_tick > QUIET_AFTER:   # (after an idle spell: from this tick)
            self.t_first = now
            self.n = 0
            self.warned = False
        self.t_tick = now
        self.n += 1
        if not self.warned and now - self.t_first > QUIET_AFTER:
            self.warned = True
            extra = self.hint() if self.hint is not None else ""
            self.log.warning(f"{self.who} has not answered for {now - self.t_first:.1f} s ({self.n} {self.what}): "
                             "is it running, and sending to this proxy's endpoints?" + (f" {extra}" if extra else ""))

    def answered(self) -> None:
        if self.warned:
            self.log.info(f"{self.who} answers again, after {time.monotonic() - self.t_first:.1f} s")
        self.warned = False
        self.n = 0
class Chatter:
    """One warning a while when the controller sends more actuator commands than it gets
    control cycles (each is published and taken by the simulator: a controller looping on
    its own clock ran the vehicle on 20 commands a step, unsaid).  Counted over a window,
    not cycle by cycle: an answer late for its cycle lands in the next one and is no extra."""

    EVERY = 10.0               # s between warnings
    SLACK = 2                  # answers beyond the cycles that a window forgives (late ones at its edges)

    def __init__(self, log_):
        self.log = log_
        self.ticks = 0
        self.answers = 0
        self.t0 = time.monotonic()     # the window's start
        self.t_said = -1e9

    def tick(self) -> None:
        self.ticks += 1
        now = time.monotonic()
        if self.answers - self.ticks > max(self.SLACK, 0.1 * self.ticks) and now - self.t_said >= self.EVERY:
            self.log.warning(f"the controller sent {self.answers} actuator commands for {self.ticks} control "
                             "cycles: each is published and applied; it should answer each act_status once")
            self.t_said = now
        elif now - self.t0 < self.EVERY:
            return
        self.t0, self.ticks, self.answers = now, 0, 0

    def answer(self) -> None:
        self.answers += 1


CHILD_CHECK = 0.1          # s between looks at the stand-in controller process
STOP_GRACE = 0.3           # s to wait for the role's own stop signal once the stand-in is gone
EXIT_STAND_IN = 3          # the role's exit status when its stand-in controller died under it


def _status(rc: int) -> str:
    """A child's exit status as a person reads it: '-9 (SIGKILL)', '1'."""
    if rc is not None and rc < 0:
        try:
            return f"{rc} ({signal.Signals(-rc).name})"
        except ValueError:
            pass
    return str(rc)


def split_by_step(items: list[tuple[str, dict]], clock_ts: list[float]):
    """Group (topic, sample) items by the step they belong to: the first clock time
    at or after the sample's ``t`` (a sensor's t is its measurement time, never
    after its step's).  Returns the groups in step order (empty ones left out)
    and the items later than every clock, in their order."""
    cts = sorted(float(t) for t in clock_ts)
    groups: list[list] = [[] for _ in cts]
    rest = []
    for item in items:
        i = bisect.bisect_left(cts, float(item[1].get("t", 0.0)) - 1e-9)
        if i < len(cts):
            groups[i].append(item)
        else:
            rest.append(item)
    return [g for g in groups if g], rest


def clocks_skipped(ks, last_k: int | None, tick_k: int) -> int:
    """How many steps go unticked when the proxy ticks `tick_k` after `last_k` (its latest
    tick): in one run, every step between the two, whether its clock sample is among the
    ones taken at once (`ks`, their step numbers: a loop that fell behind ticks only the
    newest) or never came (a realtime clock sample dropped under the same load); a step
    re-sent (lockstep) is none.  The first tick, or the first of a new run (the step went
    back), counts the ones in `ks` before it, past the state shown before the start (k 0,
    whose answers are not the run's).  The simulator runs those steps on an older command;
    the proxy counts them as ``ticks_skipped``."""
    if last_k is not None and last_k <= tick_k:
        return tick_k - last_k - 1 if tick_k > last_k else 0
    return len({int(k) for k in ks if 0 < int(k) < tick_k})


IDLE_CONFIG_AFTER = 0.05   # s without a clock (plus two steps) before the config's wire counters are refreshed


def _loop(node, proxy: WireProxy, d, stopper, base_cfg, answer_wait, child, log_,
          retick_after: float = 1.0, sources: dict | None = None) -> int:
    """One tick per simulator step; a step re-sent by the simulator is ticked
    again only if its answer is ``retick_after`` s overdue (a lost datagram),
    so that the controller runs one control cycle per step (lockstep repeats).
    ``sources``: {sensor: "platform"} takes that sensor from the platform's
    real one (``platform/sensors/NAME``) instead of the simulated one."""
    from services.base.common import PresenceLog

    presence = PresenceLog(node, log_)
    from_platform = {n for n, v in (sources or {}).items() if v == "platform"}
    # One wake-up per step: the role blocks on the clock only.  The simulator publishes
    # a step's samples before its clock sample, over one session, so they are in their
    # subscriptions' channels by the time the clock is; they are taken then, together.
    # Only the topics the profile's messages are built from are subscribed to.
    clock_sub = node.subscribe(topics.CLOCK, maxlen=10000)
    data_subs = []
    for suffix in proxy.topics_in():
        tp = topics.REGISTRY.topics.get(suffix)
        if tp is None or tp.role != "simulator" or tp is topics.CLOCK:
            continue
        if suffix.startswith("simulator/sensors/") and suffix.rsplit("/", 1)[-1] in from_platform:
            continue                            # that sensor is the platform's real one
        data_subs.append((suffix, node.subscribe(tp, maxlen=10000)))
    psub = node.subscribe(f"hil/{d.vehicle}/platform/sensors/**", maxlen=10000) if from_platform else None
    op_sub = node.subscribe(topics.COMMAND, maxlen=256)
    pub = node.publisher(topics.ACTUATOR_CMD, block=True)
    node.announce()          # alive once subscribed
    h = node.health
    h.period = 1.0 / d.rate
    # what paces the loop (its health's pace, and so what its cpu is): in lockstep one tick per
    # simulation step ("steps": Eq. (10), a real-time budget share); in realtime it ticks the
    # newest clock and skips the steps it is behind on ("input": not once per period, so its cpu
    # is its busy share of wall time, sum of TET / wall; Eq. (10) counted each tick against one
    # period and read past 100 % at 2 kHz).  The clock samples say the mode; until one has come,
    # the deploy's clock.
    h.pace = "steps" if d.clock == "lockstep" else "input"
    ledger = OperatorLedger()              # operator commands taken / refused, in the config for the base
    def dropped_senders() -> str:
        n = proxy.counters.get("sender", 0)
        return (f"({n} datagrams came from senders not on an endpoint's allow-list and were dropped: "
                "give the endpoint's allow in the deploy file)" if n else "")
    quiet = Silence(log_, "the controller", "clock samples meanwhile", hint=dropped_senders)   # says when it stops answering
    chatter = Chatter(log_)                 # says when it answers a control cycle more than once
    answered: dict | None = None       # the last command published, for a re-sent step
    rejected_seen = 0
    n = 0
    t_child = time.monotonic() + CHILD_CHECK
    pending: list[tuple[str, dict]] = []   # simulator samples not yet routed (their step's clock not seen)
    shown_k = None                         # the latest tick's step when the config was last set
    tick_sent = False                      # whether the latest step's tick message went out
    idle_after = IDLE_CONFIG_AFTER + 2.0 / d.rate

    def config() -> dict:
        nonlocal shown_k
        shown_k = proxy.k
        # wire: the counters; last_tick_k: the step they cover up to (hil up's report waits for the run's last)
        return {**base_cfg, **ledger.config(), "wire": dict(proxy.counters), "last_tick_k": proxy.k}

    while not stopper.stop:
        t_begin = time.perf_counter()       # TET: the whole iteration, less its waits
        clocks = clock_sub.drain_items()
        if not clocks:
            it = clock_sub.get_item(timeout=0.01)
            clocks = [it] if it is not None else []
            t_begin = time.perf_counter()   # (the wait for a clock is not work)
        proxy.last_wait = 0.0
        tick = clocks[-1].sample if clocks else None
        if clocks:
            h.pace = "steps" if tick.get("mode") == "lockstep" else "input"
            proxy.new_run_at(float(clocks[0].sample["t"]))   # before this run's samples are routed
            # fallen behind (only the newest step is ticked) or a clock sample lost: the ones between go unasked
            skipped = clocks_skipped([c.sample["k"] for c in clocks] if len(clocks) > 1 else (), proxy.k,
                                     int(tick["k"]))
            if skipped:
                proxy.counters.add("ticks_skipped", skipped)
        if psub is not None:                    # the platform's real sensors stand for the simulated ones
            named = ((it.key.rsplit("/", 1)[-1], it.sample) for it in psub.drain_items())
            real = [(f"simulator/sensors/{name}", s) for name, s in named if name in from_platform]
            if real:
                proxy.on_samples(real)
        for suffix, s in data_subs:
            for it in s.drain_items():
                pending.append((suffix, it.sample))
        if clocks and pending:
            # step by step: a message never carries a later step's value, and what
            # arrived after the latest clock waits for its own
            groups, pending = split_by_step(pending, [c.sample["t"] for c in clocks])
            for g in groups:
                proxy.on_samples(g)
        if len(pending) > PENDING_MAX:          # no clock for a long while: keep the newest
            proxy.log.warn("dropped", f"{len(pending) - PENDING_MAX} simulator samples without a clock step dropped")
            proxy.counters.add("dropped", len(pending) - PENDING_MAX)
            pending = pending[-PENDING_MAX:]
        for it in op_sub.drain_items():
            c = it.sample
            if ledger.new_session(c, valid=proxy.check_command(c) is None):   # a refused one changes nothing
                log_.info(f"operator commands from a new session ({it.key} seq went back to {c['seq']}): "
                          "the last session's commands dropped")
                proxy.new_operator_session()
            if ledger.known(c):
                node.set_config(config())
                continue                        # the operator re-sends its plan until acknowledged
            if proxy.on_command(c, it.key):
                ledger.take(c)                  # acknowledged (operator_commands) only when taken
            else:
                ledger.refuse(c, proxy.refusal or "refused")   # counted and logged once, never taken
            node.set_config(config())
        asked = tick is not None                # a step the controller owes an answer
        if tick is not None:
            k, t = int(tick["k"]), float(tick["t"])
            if answered is not None and answered["k"] == k:
                pub.put(answered, t)            # the simulator re-sent a step it had an answer for
                asked = False                   # (nothing asked of the controller: no silence of its)
            elif proxy.k == k and time.perf_counter() - proxy.t_tick < retick_after:
                asked = tick_sent               # re-sent step, its answer is on its way: one control cycle per step
            else:
                chatter.tick()
                # owed an answer only when the tick went out (none before the tick message's sample
                # has come: a simulator waiting for the operator publishes its clock alone)
                asked = tick_sent = proxy.step(k, t)
                for c in proxy.wait(answer_wait):
                    pub.put(c, t)
                    answered = c
                    quiet.answered()
                    chatter.answer()
            # TET of the step: the proxy's own work from the clock's arrival (taking the simulator's
            # samples, encoding and sending them, the operator's commands, the tick and the answer),
            # not the wait for the controller's answer
            tet = time.perf_counter() - t_begin - proxy.last_wait
            h.record(tet)
        else:
            for c in proxy.poll():              # late answers (realtime): stamped with the latest step
                pub.put(c, proxy.t or 0.0)
                answered = c
                quiet.answered()
                chatter.answer()
        if asked:
            quiet.ticked()
        rj = proxy.counters.rejected
        if rj != rejected_seen:
            h.add_rejected(rj - rejected_seen)
            rejected_seen = rj
        n += 1
        if child is not None and time.monotonic() >= t_child:
            t_child = time.monotonic() + CHILD_CHECK
            if child.poll() is not None:
                # a stop of the role's process group ends the stand-in too: give the
                # role's own stop signal a moment to show before calling it a death
                stopper.wait(STOP_GRACE)
            if child.returncode is not None and not stopper.stop:
                # the stand-in is part of this role: without it the role cannot do its job,
                # so the role ends and its supervisor sees it die (a stop of the role's own,
                # which reaches the stand-in too, is not this)
                log_.error(f"the stand-in wire controller (pid {child.pid}) exited with status "
                           f"{_status(child.returncode)} while the role was running; "
                           "the controller_proxy role stops")
                return EXIT_STAND_IN
        if n % 50 == 0:
            presence.poll()
        if h.publish_if_due(proxy.t or 0.0, d.health_interval):     # (cheap: a clock read when not due)
            node.set_config(config())
        elif (not clocks and proxy.k != shown_k and time.perf_counter() - proxy.t_tick > idle_after):
            node.set_config(config())          # the clock stopped (the run's end, a stop): the counters now
    return 0
