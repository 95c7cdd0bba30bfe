"""``hil up``: every role on this machine, each a supervised process.

The supervisor wires the roles through Zenoh on free loopback ports (one
``Mesh`` of the runtime: each role gets its own ``HIL_ZENOH``), starts each
as ``python -m services.<role> ...`` in its own process group, waits until
all of them are alive (liveliness tokens), lets the base role run the
scenario, and stops every process on the scenario's end, Ctrl-C or SIGTERM
(SIGTERM to each group, SIGKILL after the grace period; no orphans).  It
follows every role's health topic and writes the report JSON:

``roles``        per role: ``alive``, ``exit_code``, ``samples_in``, ``samples_out``, ``health``
``final_state``  the vehicle's state at the end (the last STATE the base saw)
``scenario``     the criteria and whether each passed

Exit status: 0 when every role stayed up and every criterion passed;
1 a criterion failed; 2 bad configuration; 3 a role died; 4 roles did not
come up; 130/143 interrupted.
"""
from __future__ import annotations

import json
import logging
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from services.base.deploy import Deploy, HIL_ROLES
from services.base.common import EXIT_INTERNAL
from services.runtime import runs
from services.runtime.health import PACES
from services.runtime.node import WAIT_FOR_ENV

REPO = Path(__file__).resolve().parents[2]
log = logging.getLogger("hil.up")

EXIT_FAILED, EXIT_CONFIG, EXIT_DIED, EXIT_NOT_UP = 1, 2, 3, 4
LOOP_ROLES = ("simulator", "controller_proxy")   # the closed loop's critical path
RECORDER_NICE_MAX = 5     # the recorder's niceness at most (supervisor.nice_followers: the others')


def scenario_vehicle(path: str | None) -> str | None:
    """The vehicle TOML a scenario file names (resolved beside it), or None."""
    if not path:
        return None
    try:
        from services.base.scenario import load_scenario

        v = load_scenario(path).vehicle
    except Exception:          # hil up checked it; a role says what is wrong with it
        return None
    return os.path.abspath(v) if v else None


RUN_DIR_PREFIX = "hil-up-"
KEEP_RUN_DIRS = 20     # default run dirs (logs, the dashboard's .rrd) kept in the temp dir


def prune_run_dirs(keep: int = KEEP_RUN_DIRS, tmp: str | None = None) -> list[Path]:
    """Remove all but the newest `keep` default run dirs (``<tmp>/hil-up-*``) of
    earlier ``hil up`` runs, never one a live run still uses; the removed ones."""
    import shutil

    base = Path(tmp or tempfile.gettempdir())
    live = {str(Path(r.get("run_dir", "")).resolve()) for r in runs.live_runs()}
    try:
        dirs = [d for d in base.glob(RUN_DIR_PREFIX + "*") if d.is_dir() and not d.is_symlink()
                and d.stat().st_uid == os.getuid()]
        dirs.sort(key=lambda d: d.stat().st_mtime, reverse=True)
    except OSError:
        return []
    gone = []
    for d in dirs[keep:]:
        if str(d.resolve()) in live or _owner_alive(d):
            continue
        shutil.rmtree(d, ignore_errors=True)
        gone.append(d)
    return gone


OWNER_FILE = "supervisor.pid"    # in a default run dir: the pid of the hil up that uses it


def _owner_alive(d: Path) -> bool:
    """True while the hil up that made run dir `d` runs (its pid in OWNER_FILE is a live
    process): a run of another HIL_RUNS_DIR (another user of the machine, a test) is not
    in our run files, and its dir must not go from under it."""
    try:
        pid = int((d / OWNER_FILE).read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


PLACEHOLDER = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)\}")


def fill_run_dir(arg, run_dir) -> str:
    """A role argument of the deploy file with ``{run_dir}`` filled in; any other
    brace is literal (a JSON argument), see check_role_args."""
    return str(arg).replace("{run_dir}", str(run_dir))


def check_role_args(d: Deploy) -> str | None:
    """An unknown ``{name}`` in a ``[ROLE] args`` / ``headless_args`` entry (only
    ``{run_dir}`` is filled in), or None."""
    for role in HIL_ROLES + ("recorder",):
        cfg = d.role(role)
        for key in ("args", "headless_args"):
            for i, x in enumerate(cfg.get(key, []) or []):
                for name in PLACEHOLDER.findall(str(x)):
                    if name != "run_dir":
                        return (f"{d.path}: {role}.{key}[{i}] = {x!r}: unknown placeholder {{{name}}} "
                                f"(the one filled in is {{run_dir}})")
            given = [str(x) for x in cfg.get(key, []) or []]
            bad = _role_parse_error(role, [fill_run_dir(x, "/tmp") for x in given]) if given else None
            if bad:
                return f"{d.path}: {role}.{key} = {given!r}: {bad}"
    return None


def _role_parse_error(role: str, args: list[str]) -> str | None:
    """What the role's own command line says of `args` (None: it takes them)."""
    import contextlib
    import importlib
    import io

    try:
        parser = importlib.import_module(f"services.{role}.role").build_parser()
    except (ImportError, AttributeError):
        return None
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            parser.parse_args(args)
    except SystemExit as e:
        if e.code:
            lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
            return lines[-1].split(": error: ", 1)[-1] if lines else "refused by the role"
    return None


@dataclass
class Proc:
    role: str
    popen: subprocess.Popen
    log_path: Path
    started: float
    exit_code: int | None = None
    died: bool = False           # exited while the run was going

    def alive(self) -> bool:
        return self.popen.poll() is None


def _pump_lines(src, dst, close: bool) -> threading.Thread:
    """Copy lines from `src` (our stdin) to the binary pipe `dst` in a daemon thread, as
    bytes: a byte that is not UTF-8 goes to the base as typed, whose parser refuses the
    line naming it (decoded here, it would raise, and end the operator's input as if
    Ctrl-D was typed); close `dst` at the end of `src` (the operator's Ctrl-D: the base
    quits)."""
    src = getattr(src, "buffer", src)      # (a text stream's bytes underneath it)

    def run():
        try:
            for line in src:
                dst.write(line if isinstance(line, bytes) else line.encode(errors="surrogateescape"))
                dst.flush()
        except (OSError, ValueError):
            pass
        finally:
            if close:
                try:
                    dst.close()
                except OSError:
                    pass
    t = threading.Thread(target=run, name="hil-up-operator-in", daemon=True)
    t.start()
    return t


def _tee(src, log_file, terminal) -> threading.Thread:
    """Copy the binary pipe `src` into `log_file` (then closed) and to `terminal`, a daemon thread."""
    def run():
        try:
            for chunk in iter(lambda: src.readline(), b""):
                log_file.write(chunk)
                log_file.flush()
                try:
                    terminal.write(chunk.decode(errors="replace"))
                    terminal.flush()
                except (OSError, ValueError):
                    pass
        finally:
            log_file.close()
    t = threading.Thread(target=run, name="hil-up-operator-log", daemon=True)
    t.start()
    return t


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the supervisor dies, even by
    SIGKILL (Linux prctl PR_SET_PDEATHSIG), so that no role is orphaned."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)   # PR_SET_PDEATHSIG = 1
    except Exception:
        pass


def kill_group(p: subprocess.Popen, grace: float) -> int | None:
    """SIGTERM to the process group, SIGKILL after `grace` s; reap; return the exit code."""
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            p.wait(timeout=grace) if grace > 0 else p.wait(timeout=0.001)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait(timeout=5)
    # children of the role that outlived it (same group): none may remain
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    return p.returncode


def stop_all(procs: list[subprocess.Popen], grace: float) -> None:
    """SIGTERM every group at once, SIGKILL what is left after `grace` s."""
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for p in procs:
        kill_group(p, 0.0)


class _Flag:
    """An Event without a lock (safe to set from a signal handler, even twice)."""

    def __init__(self):
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not self._set and time.monotonic() < end:
            time.sleep(min(0.01, max(0.0, end - time.monotonic())))
        return self._set


# what the interface says about where its dashboard goes (services/interface/role.py)
_DASHBOARD_NEWS = ("saving the recording", "streaming to the viewer", "spawned the Rerun viewer",
                   "web viewer:", "connect a viewer with:", "nothing will be shown")


# health samples of roles this run did not start (hil/{vehicle}/<any name>/health: a role of
# another machine, a tool, or forged ones): at most this many names are kept, the rest counted
OTHER_HEALTH_KEPT = 8
OTHER_HEALTH_NAMED = 3      # names of the ones not kept, said in the warning and the report
CLOSING_WAIT = 2.0          # s for a simulator stopped mid-run to say its run's end (simulator.role.CLOSING_HOLD)


def _cut(name: str, n: int = 60) -> str:
    """A role name from the bus, cut short for a log line or the report."""
    return name if len(name) <= n else name[:n - 3] + "..."


# a process's CPU share can reach its threads' count of cores, never more: a figure past
# this is a forged or broken sample, not taken into the run's mean
_PROC_CPU_MAX = 2.0 * (os.cpu_count() or 1)


class RunCpu:
    """Each started role's process CPU over the run (the report's ``proc_cpu_run``): its CPU
    time over wall time from the run's start (every role alive) to its end (the base ended),
    every health window weighted by its length, none of a hold (``holding``: the run was over
    for the role), none before the start (the roles' own start-up, a loop waiting for its first
    step) but for the part of the first window that lies inside the run.

    A window is the span between two samples of one role: with the health's ``wall_s`` and
    ``proc_cpu_s`` (its process's clock and CPU time) exactly d(proc_cpu_s) / d(wall_s) over
    d(wall_s); without them (older roles, the recorder's own health) the sample's ``proc_cpu``
    over the time since the role's previous sample came.  A role's first sample (no window
    before it: its proc_cpu is 0.0) counts nothing.  Two numbers a role, whatever its rate."""

    def __init__(self):
        self._prev: dict[str, tuple] = {}   # role -> (arrival, (wall_s, proc_cpu_s) | None)
        self._acc: dict[str, list] = {}     # role -> [CPU s, wall s] of the run's windows

    @staticmethod
    def _clock(sample) -> tuple[float, float] | None:
        w, c = sample.get("wall_s"), sample.get("proc_cpu_s")
        if isinstance(w, float) and isinstance(c, float) and math.isfinite(w) and math.isfinite(c):
            return w, c
        return None

    def add(self, role: str, sample: dict, now: float, t_start: float | None, t_end: float | None) -> None:
        """A health sample of `role` that came at `now` (time.monotonic(), as the run's bounds)."""
        prev = self._prev.get(role)
        clock = self._clock(sample)
        self._prev[role] = (now, clock)
        if (prev is None or t_start is None or now <= t_start or t_end is not None
                or sample.get("holding") is True):
            return
        a0, clock0 = prev
        gap = now - a0
        if gap <= 0:
            return
        wall = share = None
        if clock is not None and clock0 is not None:
            dw, dc = clock[0] - clock0[0], clock[1] - clock0[1]
            # the same process (its CPU time did not go back) and a span the arrivals bear out
            if 0 < dw <= 2 * gap + 0.5 and dc >= 0:
                wall, share = dw, dc / dw
        if wall is None:
            pc = sample.get("proc_cpu")
            if not isinstance(pc, float):
                return
            wall, share = gap, pc
        if not 0.0 <= share <= _PROC_CPU_MAX:
            return
        w = wall * min(1.0, (now - t_start) / gap)      # the part inside the run
        acc = self._acc.setdefault(role, [0.0, 0.0])
        acc[0] += share * w
        acc[1] += w

    def share(self, role: str) -> float | None:
        acc = self._acc.get(role)
        return acc[0] / acc[1] if acc and acc[1] > 0 else None

    def __contains__(self, role: str) -> bool:
        return role in self._acc




def _ms(x) -> str:
    return f"{x * 1e3:.3f}" if isinstance(x, float) and math.isfinite(x) else "-"


def timing_text(h: dict, clock: str, proc_cpu_run=None) -> str:
    """A role's timing in the summary, each figure named for what it is: the TET of the
    health's window (the last steps, not the run) beside the run's worst; Eq. (10) as what
    it is for the loop's pace (wall: TET/T_TS of a wall-clock period, and overruns, missed
    deadlines, with the wake-up lateness that makes most of them; steps, lockstep: TET/T_TS of
    the simulated step, a share of the real-time budget, and the steps over it; input: the
    loop's busy share of wall time); and the process's CPU over the run."""
    period = h.get("period")
    pace = h.get("pace")
    if pace not in PACES:       # a health from before pace: by its period and the run's clock
        pace = "input" if not period else "steps" if clock == "lockstep" else "wall"
    n = h.get("window_steps")
    if not _count(n):
        steps = h.get("steps")
        n = min(steps, 1000) if _count(steps) else None
    last = f"last {n} steps" if n is not None else "last steps"
    over = h.get("overruns")
    over = over if _count(over) else "-"
    parts = [f"TET p99 {_ms(h.get('tet_p99'))} ms ({last}; run max {_ms(h.get('tet_max_run'))} ms)"]
    if pace == "wall":
        late = ""
        if isinstance(h.get("late_p99"), float):
            late = f" (wake-up late p99 {_ms(h['late_p99'])} ms, max {_ms(h.get('late_max'))} ms; {last})"
        parts += [f"overruns {over}{late}", f"Eq. (10) TET/T_TS {_pct(h.get('cpu'))}"]
    elif pace == "steps":
        parts += [f"budget share {_pct(h.get('cpu'))} (Eq. (10) of the simulated step, not the machine's load)",
                  f"steps over the budget {over}"]
    else:
        parts.append(f"busy {_pct(h.get('cpu'))} of wall time")
        if period:
            parts.append(f"steps over the period {over}")
    parts.append(f"process CPU {_pct(proc_cpu_run)} over the run")
    return ", ".join(parts)


def low_latency_line(sim_cfg) -> str | None:
    """What the simulator's low-latency mode got (its config's low_latency), when it was on."""
    ll = (sim_cfg or {}).get("low_latency") if isinstance(sim_cfg, dict) else None
    if not isinstance(ll, dict) or ll.get("low_latency") is not True:
        return None
    got = "; ".join(f"{k} {v}" for k, v in ll.items() if k != "low_latency" and isinstance(v, str))
    return f"simulator low-latency mode: {got}" if got else None


def _pct(x) -> str:
    """A share as a percentage, '-' for none (an optional health field absent, or NaN)."""
    return f"{100 * x:.1f} %" if isinstance(x, float) and math.isfinite(x) else "-"


def _count(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= 0


def _n(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def deadline_line(cl) -> str | None:
    """The summary's line on the controller's deadline in realtime, from the simulator's
    ``command_lateness`` (services/simulator/role.py CommandDeadline), or None (none, or not
    one: a config from the bus).  The steps add up: the ones on the command for the state
    before them, the ones on an older one (its command late, or never come) and the first."""
    if not isinstance(cl, dict) or not _count(cl.get("commands")) or not _count(cl.get("late")):
        return None
    n, late = cl["commands"], cl["late"]
    worst = cl.get("max_steps_late")
    lates = (f"{late} of {n} commands came after the next step had begun (the worst "
             f"{_n(worst, 'step') if _count(worst) else '?'} late)")
    cmds = lates if late else f"all {n} commands in time for the next step"
    steps, stale = cl.get("steps"), cl.get("stale_steps")
    if not (_count(steps) and steps > 0 and _count(stale) and stale < steps):
        # (a simulator that counts the commands only)
        if not n:
            return "controller: no command reached the simulator during the run"
        return f"controller: {cmds}"
    if not n:
        return (f"controller: no command reached the simulator during the run (its {_n(steps, 'step')} ran on "
                "the command it started with, or the failsafe's)")
    fresh = steps - 1 - stale
    if not stale:
        head = f"controller: {cmds}"
        if steps == 1:
            return head + "; its one step was the first, on the command the run started with"
        return head + f"; each of the {steps} steps but the first ran on the command for the state before it"
    sl = cl.get("stale_late")
    why = ("" if not (_count(sl) and sl <= stale) else " (that command came late)" if sl == stale else
           " (that command never came)" if not sl else f" (for {sl} that command came late, for {stale - sl} "
                                                       "it never came)")
    return (f"controller: {fresh} of {steps} steps ran on the command for the state before them, {stale} on an "
            f"older one{why} and the first on the command the run started with; {cmds}")


# the wire proxy's counters of what it lost on its own side (services/controller_proxy/wire_io.py,
# wire_proxy.py), said in the wire line when not zero: (counter, one of it, many of it, why)
_WIRE_LOST = (
    ("overflow", "write to a serial port was", "writes to a serial port were",
     "lost (its queue full, or nobody reading the port: the bytes lost, as on a wire)"),
    ("send_error", "datagram send", "datagram sends", "failed (the controller's address refused it, or the "
                                                      "socket's buffer was full)"),
    ("dropped", "simulator sample was", "simulator samples were",
     "dropped by the proxy unsent (no clock step came for them for a long while: the newest kept)"),
    ("mix_residual", "command had", "commands had", "a part its mix cannot give (four fins set in no rudder, "
                                                    "elevator and roll): the nearest was applied, the rest left out"),
)


def wire_line(wire) -> str | None:
    """The summary's line on the wire proxy's ticks (its config's ``wire`` counters) and what it
    lost on its side (``overflow``, ``send_error``, ``dropped``), or None when every tick was
    answered, none skipped and nothing lost."""
    if not isinstance(wire, dict):
        return None
    un, sk, ticks = wire.get("ticks_unanswered"), wire.get("ticks_skipped"), wire.get("ticks")
    un = un if _count(un) else 0
    sk = sk if _count(sk) else 0
    lost = [(wire[k], one, many, why) for k, one, many, why in _WIRE_LOST if _count(wire.get(k)) and wire[k]]
    # the datagrams it refused, by kind (protocols/wire/errors.py; every key that is not an event)
    from services.controller_proxy.wire_io import EVENTS
    refused = sorted(((k, v) for k, v in wire.items() if isinstance(k, str) and k not in EVENTS and _count(v) and v
                      and len(k) <= 40), key=lambda kv: -kv[1])
    if not un and not sk and not lost and not refused:
        return None
    parts = []
    if refused:
        n = sum(v for _, v in refused)
        parts.append(f"{n} refused whole (" + ", ".join(f"{k} {v}" for k, v in refused[:8])
                     + (", ..." if len(refused) > 8 else "")
                     + ": datagrams from the controller by kind, and the operator commands and samples it could "
                       "not send; each kind said in the controller_proxy's log)")
    if sk:
        parts.append(f"{sk} clock step{'s were' if sk != 1 else ' was'} never ticked (the proxy had fallen "
                     "behind and ticked only the newest of those waiting, or the step's clock sample never came)")
    if un:
        parts.append(f"{un} of {ticks if _count(ticks) else '?'} ticks had no answer before the next tick "
                     "(the wire's messages carry no step number: an answer that came later was taken as the "
                     "next step's)")
    for n, one, many, why in lost:
        parts.append(f"{n} {one if n == 1 else many} {why}")
    return "controller (wire): " + "; ".join(parts)


_DROPPED_ON_MAX = 1000    # characters of a health sample's dropped_on read (it comes from the bus)


def dropped_counts(h) -> tuple[int, dict[str, int]]:
    """A role's samples dropped by its own subscribers' buffers, from its health sample
    (``dropped``, ``dropped_on``: services/runtime/health.py), as (count, {topic: count});
    (0, {}) when it has none or they are not counts (an older role, a forged sample)."""
    if not isinstance(h, dict) or not _count(h.get("dropped")) or not h["dropped"]:
        return 0, {}
    on: dict[str, int] = {}
    text = h.get("dropped_on")
    if isinstance(text, str):
        for part in text[:_DROPPED_ON_MAX].split(", "):
            name, _, n = part.rpartition(" ")
            if name and n.isdigit() and not name.startswith("+"):
                on[_cut(name)] = on.get(_cut(name), 0) + int(n)
    return h["dropped"], on


def dropped_line(dropped, dropped_on=None) -> str | None:
    """The summary's line on samples thrown away by the receiving role's own subscriber
    buffer (it fell behind its input: not lost on the bus, which the seq gaps count), naming
    each role, its topics and their counts; None when there were none."""
    if not isinstance(dropped, dict):
        return None
    by = {r: n for r, n in dropped.items() if _count(n) and n}
    if not by:
        return None
    dropped_on = dropped_on if isinstance(dropped_on, dict) else {}
    each = []
    for r, n in sorted(by.items()):
        on = dropped_on.get(r)
        topics_ = ", ".join(f"{t} {k}" for t, k in on.items()) if isinstance(on, dict) and on else ""
        each.append(f"{r}: {topics_ or n}" + (f" of {n}" if topics_ and sum(on.values()) != n else ""))
    total = sum(by.values())
    return (f"data: {_n(total, 'sample')} dropped by the receiver's buffer ({'; '.join(each)}): the role fell "
            "behind its input and its subscriber's buffer threw the oldest away; not lost on the bus (those "
            "are the seq gaps, `missed by seq`): the report's roles.ROLE.health.dropped")


def faults_line(sim_cfg) -> str | None:
    """The summary's line on the faults that acted in the run (the simulator's config's
    ``faults_acted``: {"scenario": n, "bus": m}, services/simulator/role.py FaultLog), or None
    when none did (or not such counts: a config from the bus)."""
    acted = sim_cfg.get("faults_acted") if isinstance(sim_cfg, dict) else None
    if not isinstance(acted, dict):
        return None
    sc, bus = (acted.get(k) if _count(acted.get(k)) else 0 for k in ("scenario", "bus"))
    if not sc and not bus:
        return None
    return (f"faults: {sc} from the scenario ([[faults]]) and {bus} from the bus (hil fault, the operator) "
            "acted (each one's begin and end: the simulator's log and the report's "
            "roles.simulator.config.fault_log)")


class Supervisor:
    def __init__(self, d: Deploy, *, scenario: str | None, duration: float | None, clock: str,
                 headless: bool, report: str | None, run_dir: str | None = None,
                 status: bool | None = None, extra_args: dict | None = None, quiet: bool = False,
                 record: str | None = None, interactive: bool = False):
        self.d = d
        self.cwd = os.getcwd()
        #: hil up --interactive: no scenario; the base takes the operator's typed commands
        #: (this process's stdin, passed on line by line) and the run ends when they quit
        self.interactive = interactive
        self.scenario = (None if interactive else os.path.abspath(scenario) if scenario
                         else str(REPO / "services/base/scenarios/default.toml"))
        self.duration = duration
        self.clock = clock
        self.headless = headless
        self.report_path = os.path.abspath(report) if report else None
        if not run_dir:
            prune_run_dirs()
        self.run_dir = Path(run_dir).resolve() if run_dir else Path(tempfile.mkdtemp(prefix=RUN_DIR_PREFIX))
        if not run_dir:
            (self.run_dir / OWNER_FILE).write_text(f"{os.getpid()}\n")
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.status = status
        self.extra_args = extra_args or {}
        self.quiet = quiet
        self.record = os.path.abspath(record) if record else None   # hil up --record DIR: MCAP there
        self.procs: dict[str, Proc] = {}
        self._tees: dict[str, threading.Thread] = {}   # role -> the thread copying its stderr (interactive base)
        self._states = None            # --interactive: STATE, for the report's final_state
        self._last_state: dict | None = None
        self.stop_event = _Flag()      # set by the signal handler: no lock taken there
        self.signal: int | None = None
        self.health: dict[str, dict] = {}
        self.procs_planned: list[str] = []            # the roles this run starts (run())
        self._others: set[str] = set()                # role names it did not start whose health is kept
        self._ignored = 0                             # health samples of other names, not kept
        self._ignored_names: list[str] = []           # the first few of those names (cut short)
        self._proc_run = RunCpu()                     # each role's process CPU over the run (its health)
        self._lock = threading.Lock()
        self.events: list[str] = []
        self.configs: dict[str, dict | None] = {}
        self.vehicle_file = scenario_vehicle(self.scenario)
        self.t_alive: float | None = None    # time.monotonic() when every role was up
        self.t_end: float | None = None      # ... when the run ended (before the roles stop)

    # -- process handling ------------------------------------------------------
    def _role_args(self, role: str) -> list[str]:
        d = self.d
        a: list[str] = []
        if role == "simulator":
            # held at step 0 until the base says the operator is ready: the scenario's commands are with
            # the controller, or (interactive) every role it waits for is up; so no run starts with the
            # simulator stepping free before the controller answers (a failsafe at its start)
            a += ["--clock", self.clock, "--wait-operator"]
            if self.scenario:
                a += ["--scenario", self.scenario]
            if self.duration is not None:
                a += ["--duration", repr(self.duration)]
        elif role in ("controller_proxy", "platform", "interface"):
            a += ["--clock", self.clock]
        elif role == "base":
            a += ["--clock", self.clock]
            if not self.interactive:
                a += ["--scenario", self.scenario, "--result", str(self.run_dir / "base-result.json")]
            a += ["--wait-roles", ",".join(r for r in self.procs_planned if r != "base"),
                  "--alive-timeout", repr(d.alive_timeout)]
            if self.duration is not None and not self.interactive:
                a += ["--duration", repr(self.duration)]
            if self.status is False or self.headless:
                a += ["--no-status"]
            elif self.status:
                a += ["--status"]
        elif role == "recorder" and self.record:
            from services.recorder.role import start_recorder_args
            a += start_recorder_args(self.record, scenario=self.scenario)
            a += ["--clock", self.clock, "--rate", repr(float(d.rate))]     # for the recording's metadata
        # [ROLE] args / headless_args of the config, {run_dir} filled in (checked by check_role_args)
        cfg = d.role(role)
        a += [fill_run_dir(x, self.run_dir) for x in cfg.get("args", [])]
        if self.headless:
            dflt = ["--headless"] if role == "interface" else []
            a += [fill_run_dir(x, self.run_dir) for x in cfg.get("headless_args", dflt)]
        a += list(self.extra_args.get(role, []))
        return a

    def _start(self, role: str, mesh) -> Proc:
        # the scenario's own vehicle, if it names one, for every role alike
        veh = ["--vehicle-file", self.vehicle_file] if self.vehicle_file else []
        argv = [sys.executable, "-m", f"services.{role}", "--config", self.d.path,
                "--vehicle-name", self.d.vehicle] + veh + self._role_args(role)
        env = dict(os.environ)
        env.update(mesh.env(role))
        env["PYTHONUNBUFFERED"] = "1"
        # (no empty entry: that would be the current directory, which PYTHONSAFEPATH keeps out)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
        # roles run in the user's directory, so that relative paths (in files too) mean
        # what they meant to `hil up`; safe path: that directory is not on sys.path
        env["PYTHONSAFEPATH"] = "1"
        if role != "recorder" and "recorder" in self.procs_planned:
            env[WAIT_FOR_ENV] = "recorder"    # each role's samples reach the recording from its first
        else:
            env.pop(WAIT_FOR_ENV, None)
        lp = self.run_dir / f"{role}.log"
        out = open(lp, "wb")
        stdout = None if (role == "base" and not self.headless and sys.stdout.isatty()) else out
        operator = role == "base" and self.interactive
        if operator:
            stdout = None            # its prompts and status line: the operator's terminal
        # the recorder keeps every sample: niced RECORDER_NICE_MAX at most, whatever the followers get
        fn = self.d.nice_followers_lockstep if self.clock == "lockstep" else self.d.nice_followers
        nice = 0 if role in LOOP_ROLES else min(fn, RECORDER_NICE_MAX) if role == "recorder" else fn

        def pre():
            _die_with_parent()
            if nice:
                try:
                    os.nice(nice)
                except OSError:
                    pass

        p = subprocess.Popen(argv, stdout=stdout, stderr=subprocess.PIPE if operator else out,
                             stdin=subprocess.PIPE if operator else subprocess.DEVNULL, env=env,
                             cwd=self.cwd, start_new_session=True, preexec_fn=pre)
        if operator:
            # its own process group cannot read the terminal (SIGTTIN): we read it and pass each line
            # on; its log lines (refusals, faults applied) go to the terminal and to base.log alike
            _pump_lines(sys.stdin, p.stdin, close=True)
            self._tees[role] = _tee(p.stderr, out, sys.stderr)
        else:
            out.close()
        log.info(f"started {role} (pid {p.pid}): {' '.join(argv[1:])}")
        return Proc(role, p, lp, time.monotonic())

    def _on_signal(self, signum, frame):
        if self.signal is None:
            self.signal = signum
        self.stop_event.set()

    def _on_health(self, item) -> None:
        role = item.key.split("/")[2]
        with self._lock:
            if role not in self.procs_planned and role not in self._others:
                # anyone can put samples on hil/{vehicle}/<name>/health: the memory for names this run
                # did not start is bounded (the report covers the started roles only)
                if len(self._others) >= OTHER_HEALTH_KEPT:
                    self._ignored += 1
                    shown = _cut(role)
                    if len(self._ignored_names) < OTHER_HEALTH_NAMED and shown not in self._ignored_names:
                        self._ignored_names.append(shown)
                    if self._ignored == 1:
                        log.warning(f"health samples from more role names than this run started: past "
                                    f"{OTHER_HEALTH_KEPT} others ({', '.join(sorted(_cut(r) for r in self._others))}), those of "
                                    f"{shown!r} and any further name are not kept, only counted (the report's "
                                    "health_ignored); a forged or misconfigured publisher on "
                                    f"hil/{self.d.vehicle}/*/health?")
                    return
                self._others.add(role)
            self.health[role] = dict(item.sample)
            if role in self.procs_planned:
                # each window of the run, by its length (not the start-up, the hold, nor the stop);
                # two numbers a role, not a list: samples on a role's key can come at any rate
                self._proc_run.add(role, item.sample, time.monotonic(), self.t_alive, self.t_end)

    def _say_where_to_look(self) -> None:
        """Tell the person where the run's logs are and how to reach the dashboard
        (the interface says it in its own log: a viewer URL, a saved file)."""
        log.info(f"logs of every role: {self.run_dir}")
        if "interface" not in self.procs:
            return
        path = self.run_dir / "interface.log"
        for _ in range(25):                    # the interface writes it as it starts
            text = path.read_text(errors="replace") if path.exists() else ""
            hits = [ln.split(" info: ", 1)[-1] for ln in text.splitlines()
                    if any(m in ln for m in _DASHBOARD_NEWS)]
            if hits:
                for h in hits:
                    log.info(f"dashboard: {h}")
                return
            time.sleep(0.02)

    def log_tail(self, role: str, n: int = 15) -> str:
        tee = self._tees.get(role)
        if tee is not None and not self.procs[role].alive():
            tee.join(timeout=1.0)          # the interactive base's last lines (a traceback) into its log first
        try:
            lines = Path(self.procs[role].log_path).read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])

    # -- the run -------------------------------------------------------------------
    def run(self) -> int:
        from services.runtime.node import Node
        from services.runtime.session import Mesh

        d = self.d
        roles = []
        start = list(d.start)
        if self.record and "recorder" not in start:
            start.append("recorder")
        if "recorder" in start:          # first up, last down: it records every role's first and last samples
            start.remove("recorder")
            start.insert(0, "recorder")
        for r in start:
            if r not in HIL_ROLES and r != "recorder":
                continue
            roles.append(r)
        if "simulator" not in roles or "base" not in roles:
            log.error(f"{d.path}: roles.start must include simulator and base")
            return EXIT_CONFIG
        self.procs_planned = roles
        if self.clock == "lockstep" and "controller_proxy" not in roles:
            log.warning("lockstep without a controller_proxy in roles.start: the simulator advances only "
                        "on its commands, so one must join from elsewhere (hil run controller_proxy)")
        mesh = Mesh.local(roles + ["supervisor"])
        run_file = runs.publish([mesh.endpoint(m) for m in mesh.members], d.vehicle, str(self.run_dir),
                                self.vehicle_file or d.vehicle_file)
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        rc = 0
        result = None
        t0 = time.monotonic()
        node = None
        hsub = None
        alive_end: set[str] = set()
        try:
            node = Node(role="supervisor", vehicle=d.vehicle, zenoh=mesh.options("supervisor"),
                        config={"run_dir": str(self.run_dir), "roles": roles})
            hsub = node.subscribe(f"hil/{d.vehicle}/*/health", maxlen=4096)
            if self.interactive:      # no base result: the report's final_state is the last state seen here
                from protocols import topics as _topics
                self._states = node.subscribe(_topics.STATE, maxlen=64)
            for r in roles:
                self.procs[r] = self._start(r, mesh)
                if r == "recorder":       # up (subscribed) before any other role publishes a sample
                    t_rec = time.monotonic()
                    while (not node.wait_for(["recorder"], 0.05) and self.procs[r].alive()
                           and not self.stop_event.is_set() and time.monotonic() - t_rec < d.alive_timeout):
                        pass
            # wait until every role is alive
            deadline = time.monotonic() + d.alive_timeout
            while not self.stop_event.is_set():
                up = node.alive()
                dead = [p.role for p in self.procs.values() if not p.alive()]
                if dead:
                    for r in dead:
                        self.procs[r].died = True
                        log.error(f"role {r} exited (code {self.procs[r].popen.returncode}) before coming up:\n"
                                  + self.log_tail(r))
                        self._recording_hint(r)
                    rc = EXIT_DIED
                    break
                if set(roles) <= up:
                    self.t_alive = time.monotonic()
                    log.info(f"all roles alive after {time.monotonic() - t0:.2f} s: {', '.join(roles)}")
                    self._say_where_to_look()
                    if run_file is not None:
                        log.info("tools on this machine (hil topic, hil fault, hil record, hil replay) join this run "
                                 "by themselves")
                    break
                if time.monotonic() > deadline:
                    missing = sorted(set(roles) - up)
                    log.error(f"roles not alive within {d.alive_timeout:g} s: {', '.join(missing)}")
                    rc = EXIT_NOT_UP
                    break
                self._drain_health(hsub)
                time.sleep(0.02)
            # the run: until the base ends, a role dies or a signal
            while rc == 0 and not self.stop_event.is_set():
                self._drain_health(hsub)
                base = self.procs["base"]
                if not base.alive():
                    base.exit_code = base.popen.returncode
                    break
                dead = [p for p in self.procs.values() if p.role != "base" and not p.alive()]
                if dead:
                    for p in dead:
                        p.died = True
                        p.exit_code = p.popen.returncode
                        log.error(f"role {p.role} died (exit code {p.exit_code}):\n" + self.log_tail(p.role))
                        self._recording_hint(p.role)
                    rc = EXIT_DIED
                    break
                self.stop_event.wait(0.05)
            self.t_end = time.monotonic()
            self.t_end_wall = time.time()    # roles lost after this were being stopped, not outages
            # let every role's health catch up with the end of the run (one more sample)
            if rc == 0 and not self.stop_event.is_set():
                t_end = time.monotonic()
                want = {r for r in roles if r != "base"}
                fresh: set[str] = set()
                while time.monotonic() - t_end < d.health_interval + 0.5 and not want <= fresh:
                    for item in hsub.drain_items():
                        self._on_health(item)
                        if item.key.split("/")[2] in want:
                            fresh.add(item.key.split("/")[2])
                    time.sleep(0.02)
            alive_end = node.alive()
            for r in roles:
                if r in alive_end:
                    try:
                        self.configs[r] = node.query_config(r, timeout=0.5)
                    except Exception:
                        pass
            if "simulator" in alive_end:
                self._closing_configs(node)
            if self._states is not None:      # (after the run's end, when a signal stopped it)
                latest = self._states.latest()
                if latest is not None:
                    self._last_state = latest
        finally:
            # our handler stays in place while the roles stop: a second Ctrl-C must not cut it short;
            # the recorder stops after the others, so that their closing samples are in its file
            rec = [p for p in self.procs.values() if p.role == "recorder"]
            for group in ([p for p in self.procs.values() if p.role != "recorder"], rec):
                if not group:
                    continue
                stop_all([p.popen for p in group], d.stop_grace)
                if hsub is not None:
                    self._final_health(hsub, {p.role for p in group if p.role != "base"})
            for p in self.procs.values():
                if p.exit_code is None:
                    p.exit_code = p.popen.returncode
            if node is not None:
                node.close()
            runs.withdraw(run_file)
            for s, h in old.items():
                signal.signal(s, h)
        # a role that failed as it stopped (a recorder that could not finish its file, a dashboard
        # that could not save) fails the run like a death during it: its data is not all there
        for p in self.procs.values():
            if p.role == "base" or p.died or p.exit_code in (0, None):
                continue
            how = (f"was ended by {signal.Signals(-p.exit_code).name} (SIGKILL: not stopped "
                   f"{d.stop_grace:g} s after SIGTERM)" if p.exit_code == -signal.SIGKILL else
                   f"was ended by {signal.Signals(-p.exit_code).name}" if p.exit_code < 0 else
                   f"exited with code {p.exit_code}")
            if rc != 0 or self.signal is not None:
                # the run is failing or interrupted already: a role stopped in the middle of its
                # start (by our SIGTERM before its handler, or with its stand-in) is that, not news;
                # anything else is still said, so that an unfinished file is not a surprise: a role
                # that had to be killed (it did not stop within stop_grace) and a recorder that did
                # not end cleanly, whose file may lack its last seconds and its footer, are not
                # "alive" in the report
                killed = p.exit_code == -signal.SIGKILL
                if p.exit_code > 0 or killed or p.role == "recorder":
                    log.warning(f"role {p.role} {how} as the run was stopped:\n" + self.log_tail(p.role, 5))
                    if killed or p.role == "recorder":
                        p.died = True
                        self._recording_hint(p.role)
                continue
            p.died = True
            log.error(f"role {p.role} failed as it stopped: it {how}:\n" + self.log_tail(p.role))
            rc = EXIT_DIED
        # results
        base = self.procs.get("base")
        rp = self.run_dir / "base-result.json"
        if rp.exists():
            try:
                result = json.loads(rp.read_text())
            except ValueError:
                result = None
        if (result is None and rc == 0 and self.signal is None and base is not None
                and base.exit_code in (0, 1) and not self.interactive):
            # the base judged the run but its result is gone: say so, never a bare FAILED
            log.error(f"the base's result {rp} is missing or unreadable (was the run dir removed "
                      f"during the run?): the run cannot be judged")
            rc = EXIT_DIED
        if rc == 0:
            if self.signal is not None:
                rc = 128 + self.signal
            elif base is not None and base.exit_code not in (0, None):
                # a criterion failed (1), a command refused (2: the scenario does not fit the config)
                rc = {1: EXIT_FAILED, 2: EXIT_CONFIG}.get(base.exit_code, EXIT_DIED)
                if base.exit_code != 1:          # (2: the refusal's reason is in the base's log)
                    how = (f"was ended by {signal.Signals(-base.exit_code).name}" if base.exit_code < 0 else
                           f"ended with exit code {base.exit_code}"
                           + (" (an internal error)" if base.exit_code == EXIT_INTERNAL else ""))
                    log.error(f"base {how}:\n" + self.log_tail("base"))
        if rc == 0:
            rc = self._no_command_reached(rc)
        report = self.report(result, alive_end, rc, time.monotonic() - t0)
        if self.report_path:
            try:
                Path(self.report_path).write_text(json.dumps(report, indent=2))
                log.info(f"report: {self.report_path}")
            except OSError as e:
                log.error(f"cannot write the report {self.report_path}: {e.strerror or e}")
                rc = rc or EXIT_FAILED
                report["ok"], report["exit"] = rc == 0, rc
        self.summary(report)
        return rc

    def _closing_configs(self, node, wait: float = CLOSING_WAIT) -> None:
        """The report's simulator config is the run's end: one still ``running`` (a signal, a
        role's death, an interactive run's quit ended this run before it) gets a SIGTERM first,
        ends its run and holds its closing config (run "ended", the final command_lateness)
        until the second SIGTERM (stop_all), at most `wait` s; the wire proxy's counters are
        then taken again once they cover the simulator's last step (its ``last_tick_k``)."""
        cfg = self.configs.get("simulator")
        p = self.procs.get("simulator")
        if p is None or not isinstance(cfg, dict) or cfg.get("run") != "running" or not p.alive():
            return
        try:        # (its run may have ended since: then no signal, its closing config as it is)
            again = node.query_config("simulator", timeout=0.3)
        except Exception:
            again = None
        if isinstance(again, dict) and again.get("run") == "ended":
            self.configs["simulator"] = again
            return
        try:
            os.killpg(p.popen.pid, signal.SIGTERM)
        except ProcessLookupError:
            return
        end = time.monotonic() + wait
        final = None
        while final is None and time.monotonic() < end and p.alive():
            try:
                c = node.query_config("simulator", timeout=0.2)
            except Exception:
                c = None
            if isinstance(c, dict) and c.get("run") == "ended":
                final = self.configs["simulator"] = c
            else:
                time.sleep(0.01)
        if final is None:
            why = (f"exited (status {p.popen.poll()}) before it said its run's end" if not p.alive()
                   else f"did not say its run's end within {wait:g} s of SIGTERM")
            log.warning(f"the simulator {why}: its counts in the report are from its last health sample")
            return
        cl = final.get("command_lateness")
        last = cl.get("steps") if isinstance(cl, dict) else None
        px = self.procs.get("controller_proxy")
        if not isinstance(last, int) or px is None or not px.alive() \
                or not isinstance((self.configs.get("controller_proxy") or {}).get("wire"), dict):
            return
        end = time.monotonic() + 0.5          # (it refreshes them once its clock has stopped)
        while time.monotonic() < end and px.alive():
            try:
                c = node.query_config("controller_proxy", timeout=0.2)
            except Exception:
                c = None
            k = c.get("last_tick_k") if isinstance(c, dict) else None
            if isinstance(k, int) and k >= last:
                self.configs["controller_proxy"] = c
                return
            time.sleep(0.02)

    def _final_health(self, hsub, want: set[str]) -> None:
        """Each role publishes its final counters as it closes: take them for the report
        (a periodic sample after the end of the run may not have come).  The roles in
        `want` have exited, so their closing samples are sent: wait a moment for them to
        arrive (a periodic one already queued must not count as the last), then until
        each has come, at most 0.5 s."""
        t_stop = time.monotonic()
        final: set[str] = set()
        while True:
            for item in hsub.drain_items():
                self._on_health(item)
                if item.key.split("/")[2] in want:
                    final.add(item.key.split("/")[2])
            waited = time.monotonic() - t_stop
            if waited >= 0.5 or (waited >= 0.1 and want <= final):
                return
            time.sleep(0.02)

    def _drain_health(self, hsub) -> None:
        for item in hsub.drain_items():
            self._on_health(item)

    def _no_command_reached(self, rc: int) -> int:
        """A run whose controller_proxy was started but from which no actuator command ever
        reached the simulator (a realtime run: its steps ran on the starting command, then the
        failsafe's; a lockstep run stops on its own) tested no controller, whatever its criteria
        say: it fails (EXIT_FAILED), said with where to look."""
        if "controller_proxy" not in self.procs:
            return rc
        cl = (self.configs.get("simulator") or {}).get("command_lateness")
        if not isinstance(cl, dict) or cl.get("commands") != 0 or not _count(cl.get("steps")) or cl["steps"] <= 1:
            return rc
        log.error(f"no actuator command reached the simulator in the run's {cl['steps']} steps: the controller "
                  "never answered (they ran on the command the run started with, then the failsafe's), so the run "
                  f"tested no controller; see {self.run_dir / 'controller_proxy.log'} (a wire controller's address "
                  "not on an endpoint's allow list, a controller that is not running, its messages refused)")
        return EXIT_FAILED

    def _recording_hint(self, role: str) -> None:
        """After the recorder died: its file may lack its footer; how to make it valid."""
        if role == "recorder" and self.record:
            log.error(f"its recording in {self.record} may be unfinished (no footer): "
                      "`hil recording recover FILE` keeps its complete chunks")

    def report(self, result: dict | None, alive_end: set, rc: int, wall: float) -> dict:
        roles = {}
        span = (self.t_end - self.t_alive) if self.t_alive is not None and self.t_end is not None else None
        for r, p in self.procs.items():
            h = self.health.get(r, {})
            # whole-run rates (health's rate_in/rate_out cover its last window only)
            per_s = (lambda n: None if n is None or not span or span <= 0 else n / span)
            roles[r] = {
                # alive to the end of the run; the base ends the run itself when its scenario is over
                "alive": ((r in alive_end) or (r == "base" and p.exit_code in (0, 1))) and not p.died,
                "died": p.died,
                "exit_code": p.exit_code,
                "pid": p.popen.pid,
                "samples_in": h.get("samples_in"),
                "samples_out": h.get("samples_out"),
                "rate_in_run": per_s(h.get("samples_in")),     # samples/s from all alive to the end
                "rate_out_run": per_s(h.get("samples_out")),
                # the process's CPU over every thread, from all alive to the run's end (RunCpu)
                "proc_cpu_run": self._proc_run.share(r),
                "health": h,
                "config": self.configs.get(r),
                "log": str(p.log_path),
            }
        sc = (result or {}).get("scenario")
        # samples a role's subscribers missed (seq gaps) or refused, by role: said at the top,
        # not only in each role's health (a realtime publisher drops rather than block its loop)
        missed = {r: e["health"].get("gaps", 0) for r, e in roles.items() if (e["health"] or {}).get("gaps")}
        rejected = {r: e["health"].get("rejected", 0) for r, e in roles.items()
                    if (e["health"] or {}).get("rejected")}
        # samples a role's own subscriber buffers threw away (it fell behind), by role and by topic
        dropped, dropped_on = {}, {}
        for r, e in roles.items():
            n, on = dropped_counts(e["health"])
            e["samples_dropped"] = n
            e["samples_dropped_on"] = on
            if n:
                dropped[r] = n
                dropped_on[r] = on
        return {
            "ok": rc == 0,
            "samples_missed": missed,
            "samples_dropped": dropped,
            "samples_dropped_on": dropped_on,
            "samples_rejected": rejected,
            "exit": rc,
            "clock": self.clock,
            "rate": self.d.rate,
            "wall_time": wall,
            "run_dir": str(self.run_dir),
            "roles": roles,
            "final_state": (result or {}).get("final_state") or self._last_state,
            # roles lost during the run, as the base saw them (not the ones stopped at its end)
            "outages": [o for o in (result or {}).get("outages", [])
                        if isinstance(o, dict) and o.get("lost", 0) < getattr(self, "t_end_wall", float("inf"))],
            "scenario": sc,
            "interrupted": self.signal is not None,
            "record_dir": self.record,
            # health samples of role names this run did not start, past OTHER_HEALTH_KEPT: not kept
            "health_ignored": {"samples": self._ignored, "names": list(self._ignored_names),
                               "kept_others": sorted(_cut(r) for r in self._others)},
        }

    def summary(self, rep: dict) -> None:
        if self.quiet:
            return
        out = sys.stderr
        print(f"hil up: {'OK' if rep['ok'] else 'FAILED'} (exit {rep['exit']}), {rep['wall_time']:.1f} s wall, "
              f"clock {rep['clock']}", file=out)
        for r, e in rep["roles"].items():
            h = e["health"]
            if h:
                tet = timing_text(h, rep["clock"], e.get("proc_cpu_run"))
            else:
                tet = "no health"
            state = "alive" if e["alive"] else "DEAD" if e["died"] else "down"   # down: stopped before it was up
            n_in, n_out = ("-" if e[k] is None else e[k] for k in ("samples_in", "samples_out"))
            print(f"  {r:17s} {state:5s}  in {n_in}  out {n_out}  {tet}", file=out)
        for what, key, where in (
                ("missed by seq", "samples_missed", "samples lost on the bus (seq gaps), counted by each role's subscribers: "
                                                    "the report's roles.ROLE.health.gaps"),
                ("rejected", "samples_rejected", "malformed, out of range or refused (a fault command "
                                                  "that cannot act): the role's log names each")):
            by = rep.get(key) or {}
            if by:
                each = ", ".join(f"{r} {n}" for r, n in sorted(by.items()))
                print(f"  data: {sum(by.values())} samples {what} ({each}; {where}"
                      + ("; the recording's own: `hil recording info`" if "recorder" in by else "") + ")",
                      file=out)
        line = dropped_line(rep.get("samples_dropped"), rep.get("samples_dropped_on"))
        if line:
            print(f"  {line}", file=out)
        hi = rep.get("health_ignored")
        if hi and hi.get("samples"):
            print(f"  health: {hi['samples']} samples from role names this run did not start were ignored "
                  f"(past {OTHER_HEALTH_KEPT} such names; e.g. {', '.join(map(repr, hi['names']))})", file=out)
        for o in rep.get("outages") or []:
            back = f"back after {o['back'] - o['lost']:.1f} s" if o.get("back") else "not back"
            print(f"  outage: {o['role']} lost during the run, {back}", file=out)
        fs = rep.get("final_state")
        if fs:
            print(f"  final: t {fs['t']:.2f} s, depth {fs['z']:.2f} m, heading {round(math.degrees(fs['psi']), 1) % 360:.1f} deg, "
                  f"speed {fs['speed']:.2f} m/s", file=out)
            sim_cfg = (rep["roles"].get("simulator") or {}).get("config") or {}
            n_fs = sim_cfg.get("failsafe_count") or 0
            if n_fs:
                eps = sim_cfg.get("failsafe_episodes") or []
                spans = ", ".join(f"t={e['engaged']:.2f}-" + (f"{e['released']:.2f} s" if e.get("released") is not None
                                                            else "end") for e in eps[-5:])
                print(f"  failsafe: engaged {n_fs} time{'s' if n_fs > 1 else ''} during the run ({spans}; "
                      "no actuator command for longer than the simulator's command timeout)", file=out)
            line = low_latency_line(sim_cfg)
            if line:
                print(f"  {line}", file=out)
            behind = sim_cfg.get("behind_s")       # realtime: deadlines skipped after overruns
            if isinstance(behind, (int, float)) and behind > 0:
                print(f"  simulator: {behind * 1e3:.0f} ms behind wall time by the end (overruns made it skip "
                      "deadlines, not catch up): simulation time lags the wall clock from there on", file=out)
            line = deadline_line(sim_cfg.get("command_lateness"))     # realtime: the controller's deadline
            if line:
                print(f"  {line}", file=out)
            wire = ((rep["roles"].get("controller_proxy") or {}).get("config") or {}).get("wire")
            line = wire_line(wire)
            if line:
                print(f"  {line}", file=out)
            if fs.get("failsafe"):
                print("  failsafe: ENGAGED at the end of the run (no actuator commands for longer than the "
                      "simulator's command timeout: fins neutral, propeller stopped)", file=out)
        line = faults_line((rep["roles"].get("simulator") or {}).get("config"))
        if line:
            print(f"  {line}", file=out)
        if rep.get("interrupted"):
            print(f"  interrupted by {signal.Signals(rep['exit'] - 128).name if rep['exit'] > 128 else 'a signal'}"
                  + (": the interactive run ended there" if self.interactive else
                     ": the scenario did not run to its end, so its criteria were not all reached"), file=out)
        sc = rep.get("scenario")
        if sc:
            for c in sc["criteria"]:
                v = c["value"]
                print(f"  {'PASS' if c['passed'] else 'FAIL'}  {c['criterion']}  (value {'-' if v is None else f'{v:.3f}'})",
                      file=out)
