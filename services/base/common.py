"""What the HIL role processes share: command line, config, logging, signals.

Every role (``python -m services.<role>`` or ``hil run ROLE``) takes
``--config FILE`` (deploy TOML, default ``deploy/local.toml``) and the Zenoh
options of the runtime (``--zenoh/--listen/--connect``; ``HIL_ZENOH`` from a
supervisor).  With a lab config that has a ``[hosts]`` manifest, the role
listens on its host's address and connects to every other host.
"""
from __future__ import annotations

import argparse
import logging
import os
import queue
import signal
import sys
import time

from services.base.deploy import ConfigError, Deploy, HIL_ROLES, host_of, load_deploy, vehicle_name_error


EXIT_INTERNAL = 70     # EX_SOFTWARE: a role ended by an error of its own (a bug), never a verdict

# what the interactive base (its prompt) and `hil up --interactive --help` suggest typing: each
# must be taken as it stands by a fresh base, so a set-point command gives every set-point of its
# mode (the first command in a mode must; tests/unit/test_operator_examples.py checks them)
OPERATOR_EXAMPLES = ("auto depth=5 heading=90 speed=1", "manual rudder=5 elevator=-2 rps=12", "idle",
                     "fault gps dropout duration=10", "clear all", "status", "quit")


def call_role(main, role: str, *args) -> int:
    """``main(*args)`` of a role, an uncaught exception ending it with EXIT_INTERNAL and its
    traceback on stderr: Python's own status for one is 1, which for the base means "a
    criterion failed" — a crash must never read as a verdict."""
    try:
        return int(main(*args) or 0)
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException:
        import traceback
        print(f"{log_stamp(time.time())} {role} error: internal error (a bug in the {role} role; "
              f"exit {EXIT_INTERNAL}):\n{traceback.format_exc()}", file=sys.stderr, flush=True)
        return EXIT_INTERNAL


def run_main(main, role: str) -> None:
    """``python -m services.ROLE``: sys.exit(call_role(main, role))."""
    sys.exit(call_role(main, role))


class Throttled:
    """A warning at most once a second, with the count of those held back: bad input
    can arrive every step, the log must not grow with it."""

    def __init__(self, log, interval: float = 1.0):
        self.log, self.interval = log, interval
        self.last = -1e9
        self.held = 0

    def __call__(self, msg: str) -> None:
        now = time.monotonic()
        if now - self.last < self.interval:
            self.held += 1
            return
        extra = f" (+{self.held} more since the last message)" if self.held else ""
        self.last, self.held = now, 0
        self.log.warning(msg + extra)


def add_common_args(p: argparse.ArgumentParser) -> None:
    from services.runtime.session import add_zenoh_args

    p.add_argument("--config", metavar="FILE", default=None,
                   help="deployment config TOML (default deploy/local.toml)")
    p.add_argument("--vehicle-name", metavar="NAME", default=None,
                   help="key prefix hil/NAME/... (default: the config's vehicle)")
    p.add_argument("--vehicle-file", metavar="TOML", default=None,
                   help="vehicle TOML (default: the config's vehicle_file, or Pirajuba); hil up passes "
                        "a scenario's own vehicle to every role this way")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    add_zenoh_args(p)


def log_stamp(created: float) -> str:
    """A log record's wall time as ISO 8601 UTC with milliseconds (2026-12-13T06:22:27.123Z):
    the logs of roles on different lab machines sort and compare as text."""
    ms = int(created * 1000.0) % 1000
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(created)) + f".{ms:03d}Z"


def setup_logging(role: str, level: str = "INFO") -> logging.Logger:
    """Log lines carry the wall time (``log_stamp``) and the role, so that tests and
    people can tell who noticed something, and when."""
    import faulthandler
    try:
        faulthandler.register(signal.SIGUSR1, all_threads=True)   # `kill -USR1 PID`: where is it stuck?
    except (AttributeError, ValueError):
        pass
    h = logging.StreamHandler(sys.stderr)

    class _Fmt(logging.Formatter):
        def format(self, rec):
            line = f"{log_stamp(rec.created)} {role} {rec.levelname.lower()}: {rec.getMessage()}"
            if rec.exc_info:
                line += "\n" + self.formatException(rec.exc_info)
            return line

    h.setFormatter(_Fmt())
    root = logging.getLogger()
    root.handlers[:] = [h]
    root.setLevel(level)
    return logging.getLogger(f"hil.{role}")


def load_config(args, role: str, log: logging.Logger) -> Deploy | None:
    try:
        d = load_deploy(args.config)
    except ConfigError as e:
        log.error(str(e))
        return None
    name = getattr(args, "vehicle_name", None)
    if name is not None:
        if vehicle_name_error(name):
            log.error(f"--vehicle-name {name!r}: {vehicle_name_error(name)}")
            return None
        d.vehicle = name
    if getattr(args, "vehicle_file", None):
        d.vehicle_file = os.path.abspath(args.vehicle_file)
    return d


def lab_options(d: Deploy, role: str):
    """Zenoh options from a [hosts] manifest: this role listens on its host
    (port + its index among the host's roles), connects to every other role;
    None for a role on no host."""
    from services.runtime.session import host_options

    if host_of(d, role) is None:
        return None
    return host_options(d.hosts, role, listen_any=False)


def zenoh_options(args, d: Deploy, role: str):
    from services.runtime.runs import detach
    from services.runtime.session import options_from_args, ENV_OPTIONS
    import os

    detach()       # (a run joined by an earlier call in this process is not this role's)

    explicit = (args.zenoh or args.listen is not None or args.connect is not None or getattr(args, "lab", None)
                or os.environ.get(ENV_OPTIONS))
    if not explicit and d.hosts:
        lab = lab_options(d, role)
        if lab is not None:
            return lab
        if role == "recorder":   # (on no host: it visits the lab, as the tools do with --lab)
            from services.runtime.session import host_options
            opts = host_options(d.hosts, role, visitor=True)
            print(f"hil: {role} connects to the roles of {d.path}: {', '.join(opts.connect)}", file=sys.stderr)
            return opts
        raise ValueError(f"{d.path}: hosts: no host runs {role} (it would listen on this machine's "
                         "well-known ports, where no role of the lab looks for it); add it to a host's roles, "
                         "or give --listen/--connect")
    # the recorder is also a tool (hil record): beside a hil up run, it joins it
    return options_from_args(args, role, attach=(role == "recorder"))


class Stopper:
    """SIGTERM / SIGINT -> a flag the role's loop checks.  The handler takes no
    lock (a threading.Event would: a second signal arriving inside the first
    handler's Event.set() deadlocks the process)."""

    def __init__(self):
        self.signal: int | None = None
        self.event = _StopEvent(self)   # Event-like: .wait(timeout), .is_set(), .set()
        for s in (signal.SIGTERM, signal.SIGINT):
            try:
                signal.signal(s, self._handler)
            except ValueError:      # not the main thread (tests calling main())
                pass

    def _handler(self, signum, frame):
        if self.signal is None:
            self.signal = signum

    @property
    def stop(self) -> bool:
        return self.signal is not None

    def wait(self, timeout: float) -> bool:
        """Sleep up to `timeout` s, waking early (within 10 ms) on a stop."""
        end = time.monotonic() + timeout
        while self.signal is None:
            rem = end - time.monotonic()
            if rem <= 0:
                break
            time.sleep(min(rem, 0.01))
        return self.signal is not None


class _StopEvent:
    """What roles used of threading.Event, without its lock."""

    def __init__(self, stopper: Stopper):
        self._s = stopper

    def is_set(self) -> bool:
        return self._s.signal is not None

    def set(self) -> None:
        if self._s.signal is None:
            self._s.signal = 0          # a stop asked for by code, not by a signal

    def wait(self, timeout: float | None = None) -> bool:
        if timeout is None:
            while self._s.signal is None:
                time.sleep(0.01)
            return True
        return self._s.wait(timeout)


def presence_note(ts: float, t0: float, t_sim: float | None = None) -> str:
    """When a presence change was noticed, as a person reads it: the wall clock (UTC, as the
    log lines' own stamps), the seconds since this role started (``t0``, wall time) and, when
    known, the simulation time then (``t_sim``), e.g. ``22:41:13.224Z, 12.3 s after start,
    simulation t = 10.02 s``."""
    ms = int(ts * 1000.0) % 1000
    clock = time.strftime("%H:%M:%S", time.gmtime(ts)) + f".{ms:03d}Z"
    note = f"{clock}, {max(ts - t0, 0.0):.1f} s after start"
    if t_sim is not None:
        note += f", simulation t = {t_sim:.2f} s"
    return note


class PresenceLog:
    """Presence changes from Zenoh's thread to a queue; the role's loop logs
    them (``presence: ROLE lost (noticed at 22:41:13.224Z, 12.3 s after start,
    simulation t = 10.02 s)`` / ``presence: ROLE up (...)``, see presence_note).
    ``lost`` and ``outages`` keep the wall times (time.time()) for reports.

    It follows the simulator's health: once that says ``holding`` (the run is over, the
    simulator waits to be stopped), a role that goes (the base at the end of its scenario,
    the others as the run is stopped) is logged as gone, not lost (``run_over``)."""

    def __init__(self, node, log: logging.Logger, watch=HIL_ROLES):
        from protocols.topics import health_topic
        from services.runtime.codec import Decoder

        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.log = log
        self.t0 = time.time()     # this role's start, near enough: "s after start" in the log
        self.watch = set(watch) - {node.role}     # (its own token is no news)
        self.lost: dict[str, float] = {}
        self.outages: list[dict] = []    # every loss of a watched role: {role, lost, back (None: not back)}
        self.run_over = False            # the simulator's latest health says it holds after its run
        self.sim_health: dict | None = None   # the simulator's latest health sample
        # (current: a role up before this log began is said up too, not missed)
        node.on_presence(lambda role, alive: self.q.put((role, alive, time.time())), current=True)
        # on the session itself, not a Node subscription: not the role's input, so not in its
        # health's counts (a role that reads the simulator's health counts it, and its rejections,
        # in its own subscription)
        topic = health_topic("simulator")
        self._sim_decode = Decoder(topic)
        self._sim_sub = node.session.declare_subscriber(topic.key(node.vehicle), self._on_sim_health)

    def _on_sim_health(self, zs) -> None:     # (Zenoh's thread: a decode and assignments only)
        try:
            sample = self._sim_decode(zs.payload.to_bytes())
        except Exception:                     # (a forged sample: not news of the run)
            return
        self.sim_health = sample
        self.run_over = sample.get("holding") is True

    def poll(self, t_sim: float | None = None, run_over: bool | None = None) -> list[tuple[str, bool, float]]:
        """The changes since the last poll (role, alive, wall time noticed), each logged;
        ``t_sim``: the simulation time the role last saw, if it follows one (None: unknown);
        ``run_over``: the simulator's run has ended (None: as its health says, ``self.run_over``),
        so that a role going is news, not a warning."""
        if run_over is None:
            run_over = self.run_over
        out = []
        while True:
            try:
                role, alive, ts = self.q.get_nowait()
            except queue.Empty:
                return out
            if role not in self.watch:
                continue
            if alive:
                if self.lost.pop(role, None) is not None:
                    for o in reversed(self.outages):
                        if o["role"] == role and o["back"] is None:
                            o["back"] = ts
                            break
                self.log.info(f"presence: {role} up (noticed at {presence_note(ts, self.t0, t_sim)})")
            else:
                self.lost[role] = ts
                self.outages.append({"role": role, "lost": ts, "back": None})
                if run_over:
                    self.log.info(f"presence: {role} gone after the run's end (noticed at "
                                  f"{presence_note(ts, self.t0, t_sim)})")
                else:
                    self.log.warning(f"presence: {role} lost (noticed at {presence_note(ts, self.t0, t_sim)})")
            out.append((role, alive, ts))
