"""Clocks: realtime (fixed period, absolute deadlines) and lockstep.

Realtime: step k starts at t0 + k*T_TS on time.perf_counter() (CLOCK_MONOTONIC).
The clock sleeps until `spin` seconds before the deadline, then spins; the TET of
each step (paper §5.3) is measured from its start to the next wait().  A step
that overruns its deadline is counted, never fatal.

Lockstep: the simulator publishes step k and waits until the answer for step k
arrived; a timeout names the silent role.
"""
from __future__ import annotations

import os
import struct
import threading
import time
from typing import Callable, Iterator

import numpy as np

# -- low-latency mode ------------------------------------------------------


def _thread_only() -> str:
    """What SCHED_FIFO and the pinning applied to (the report says it with each "ok"): the
    calling thread, the main one in every role."""
    t = threading.current_thread()
    who = "main thread" if t is threading.main_thread() else f"thread {t.name!r}"
    return f"{who} only (not the other threads, Zenoh included)"


def low_latency(priority: int = 50, cpu: int | None = None) -> tuple[dict, Callable[[], None]]:
    """Try SCHED_FIFO, CPU pinning and /dev/cpu_dma_latency = 0.

    Each may be refused by the machine; returns (report, release) where the
    report says what was obtained ("ok ..." or "refused: why") and release()
    undoes what can be undone.

    SCHED_FIFO and the pinning are the calling thread's only (Linux applies both per
    thread): the threads already running, Zenoh's among them (its session is open
    before a role's clock starts), keep their policy and CPUs, and so do the ones they
    start later; the report says "main thread" (the caller's, as in every role).  That is
    what is meant: Zenoh's threads at SCHED_FIFO could starve the loop they serve.
    /dev/cpu_dma_latency holds the whole machine's C-states.
    """
    report: dict = {}
    undo: list[Callable[[], None]] = []
    # SCHED_FIFO
    try:
        old_policy = os.sched_getscheduler(0)
        old_param = os.sched_getparam(0)
        prio = max(os.sched_get_priority_min(os.SCHED_FIFO),
                   min(int(priority), os.sched_get_priority_max(os.SCHED_FIFO)))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        report["sched_fifo"] = f"ok priority {prio}, {_thread_only()}"

        def _undo_sched():
            try:
                os.sched_setscheduler(0, old_policy, old_param)
            except OSError:
                pass
        undo.append(_undo_sched)
    except (OSError, AttributeError) as e:
        report["sched_fifo"] = f"refused: {e}"
    # CPU pinning
    try:
        old_aff = os.sched_getaffinity(0)
        target = cpu if cpu is not None else max(old_aff)
        os.sched_setaffinity(0, {target})
        report["affinity"] = f"ok cpu {target}, {_thread_only()}"
        undo.append(lambda: _quiet(os.sched_setaffinity, 0, old_aff))
    except (OSError, AttributeError, ValueError) as e:
        report["affinity"] = f"refused: {e}"
    report["cpu_dma_latency"], undo_dma = hold_cpu_dma_latency()
    undo.append(undo_dma)

    def release():
        while undo:
            undo.pop()()
    return report, release


def hold_cpu_dma_latency() -> tuple[str, Callable[[], None]]:
    """Hold /dev/cpu_dma_latency at 0 us (the whole machine's C-states: an idle CPU
    polls instead of halting, so waking it takes no interrupt) while the file stays
    open: (what the machine said, "ok ..." or "refused: why"; release)."""
    try:
        fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
        try:
            os.write(fd, struct.pack("i", 0))
        except OSError:
            os.close(fd)
            raise
    except OSError as e:
        return f"refused: {e}", lambda: None
    held = [fd]

    def release():              # once: a second close could close another file given the same number
        if held:
            _quiet(os.close, held.pop())
    return "ok held at 0 (the whole machine)", release


def lockstep_low_latency() -> tuple[dict, Callable[[], None]]:
    """The low-latency mode of a lockstep run: /dev/cpu_dma_latency only.  A lockstep
    step waits on another process's answer, so what it costs is how fast an idle CPU
    wakes (hold_cpu_dma_latency); SCHED_FIFO and the pinning are not taken: no deadline
    to keep, and on a small machine a FIFO simulator would take the CPU its controller
    needs to answer it.  (report, release) as low_latency gives them."""
    dma, release = hold_cpu_dma_latency()
    return {"low_latency": True, "cpu_dma_latency": dma,
            "sched_fifo": "not taken in lockstep (no deadline; the other roles share the CPUs)",
            "affinity": "not taken in lockstep"}, release


_low_latency = low_latency


def _quiet(fn, *a):
    try:
        fn(*a)
    except OSError:
        pass


# -- realtime ------------------------------------------------------------------


class RealtimeClock:
    """Fixed-period stepping against absolute deadlines.

    ``for k in clock.steps(): work()``  or  ``clock.start(); while ...: k = clock.wait(); work()``
    """

    def __init__(self, period: float, health=None, spin: float = 0.0002,
                 low_latency: bool = False, priority: int = 50, cpu: int | None = None):
        if not period > 0:
            raise ValueError(f"RealtimeClock: period {period!r} must be > 0 s")
        self.period = float(period)
        self.spin = float(spin)
        self.health = health
        if health is not None:
            health.period = self.period
            health.pace = "wall"        # once per period of wall time: Eq. (10), deadlines
        self.overruns = 0
        self.steps_done = 0
        self.tet_last = 0.0
        self.late_last = 0.0     # how late the last wake-up was (s)
        self.t0: float | None = None
        self.k = -1
        self._t_step: float | None = None
        self._release = lambda: None
        self.report: dict = {"low_latency": False}
        if low_latency:
            rep, self._release = _low_latency(priority, cpu)
            self.report = {"low_latency": True, **rep}

    def start(self, t0: float | None = None) -> None:
        self.t0 = time.perf_counter() if t0 is None else t0
        self.k = -1
        self._t_step = None

    def deadline(self, k: int) -> float:
        return self.t0 + k * self.period

    def wait(self) -> int:
        """End the current step (TET), sleep to the next deadline, begin the step; returns k."""
        if self.t0 is None:
            self.start()
        now = time.perf_counter()
        overrun = False
        if self._t_step is not None:
            tet = now - self._t_step
            self.tet_last = tet
            nxt = self.deadline(self.k + 1)
            if now > nxt:
                # the step ran past the next deadline: count, skip the missed ones
                overrun = True
                self.overruns += 1
                missed = int((now - self.t0) / self.period) - self.k
                self.k += max(missed, 1)
            self.steps_done += 1
            if self.health is not None:
                # (late_last: how late this step's wake-up was, measured when it began)
                self.health.record(tet, overrun=overrun, late=self.late_last)
        k = self.k + 1
        target = self.deadline(k)
        # coarse sleep, then spin to the deadline
        while True:
            now = time.perf_counter()
            rem = target - now
            if rem <= 0:
                break
            if rem > self.spin:
                time.sleep(rem - self.spin)
        self.late_last = now - target
        self.k = k
        self._t_step = now
        return k

    def steps(self, n: int | None = None) -> Iterator[int]:
        """Yield k for n steps (forever if None), each at its deadline."""
        self.start()
        i = 0
        while n is None or i < n:
            yield self.wait()
            i += 1
        self.finish()  # account the last step's TET

    def finish(self) -> None:
        """Account the TET of the step in progress (end of a run)."""
        if self._t_step is not None:
            now = time.perf_counter()
            tet = now - self._t_step
            self.tet_last = tet
            over = now > self.deadline(self.k + 1)
            self.overruns += int(over)
            self.steps_done += 1
            if self.health is not None:
                self.health.record(tet, overrun=over, late=self.late_last)
            self._t_step = None

    def close(self) -> None:
        self._release()
        self._release = lambda: None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def measure_tet(work: Callable[[int], None], period: float, seconds: float,
                low_latency_mode: bool = False) -> dict:
    """Run `work(k)` on a RealtimeClock for `seconds`; TET and wake-up lateness figures (s)."""
    n = max(1, int(round(seconds / period)))
    tets = np.empty(n)
    late = np.empty(n)
    with RealtimeClock(period, low_latency=low_latency_mode) as clock:
        clock.start()
        for i in range(n):
            clock.wait()
            late[i] = clock.late_last
            t = time.perf_counter()
            work(i)
            tets[i] = time.perf_counter() - t
        clock.finish()
        report = dict(clock.report)
        overruns = clock.overruns
    return {
        "period": period, "steps": n, "overruns": overruns,
        "tet_p50": float(np.percentile(tets, 50)), "tet_p99": float(np.percentile(tets, 99)),
        "tet_max": float(tets.max()),
        "late_p50": float(np.percentile(late, 50)), "late_p99": float(np.percentile(late, 99)),
        "late_max": float(late.max()),
        "low_latency": report,
    }


# -- lockstep ------------------------------------------------------------------


class LockstepTimeout(RuntimeError):
    def __init__(self, msg: str, role: str | None = None, k: int | None = None):
        super().__init__(msg)
        self.role = role
        self.k = k


class LockstepClock:
    """Helper for "publish step k, wait for the answer to step k"."""

    def __init__(self, timeout: float = 2.0, field: str = "k"):
        self.timeout = float(timeout)
        self.field = field
        self.stale = 0
        self._ahead: dict[int, list] = {}

    def wait(self, sub, k: int, role: str | None = None, timeout: float | None = None) -> dict:
        """The first sample on `sub` whose `k` field equals k; older ones are discarded."""
        timeout = self.timeout if timeout is None else timeout
        key = id(sub)
        held = self._ahead.get(key)
        if held:
            for i, s in enumerate(held):
                if s[self.field] == k:
                    return held.pop(i)
            # drop held ones that are now stale
            self._ahead[key] = [s for s in held if s[self.field] > k]
        deadline = time.perf_counter() + timeout
        while True:
            rem = deadline - time.perf_counter()
            s = sub.get(timeout=max(rem, 0.0)) if rem > 0 else sub.get(timeout=0)
            if s is None:
                if rem <= 0 or time.perf_counter() >= deadline:
                    who = role if role is not None else "?"
                    raise LockstepTimeout(
                        f"lockstep: no {sub.key} for step {k} from {who!r} within {timeout:g} s",
                        role=role, k=k)
                continue
            sk = s.get(self.field)
            if sk == k:
                return s
            if isinstance(sk, int) and sk > k:
                self._ahead.setdefault(key, []).append(s)
            else:
                self.stale += 1


FOLLOWER_TAKE_INTERVAL = 0.02   # s of wall time between a follower's takes in lockstep (TakePacer)


class TakePacer:
    """How often a follower of the loop (platform, base) takes its samples: in lockstep
    at most once every ``interval`` s of wall time, the samples of many steps at a time,
    in order (its subscriber's channel holds them: size it for interval x the steps per
    second); with interval 0 (realtime), whenever one comes.

    A lockstep step takes well under a millisecond of wall time, and a follower woken for
    each sample takes, on a small machine, the CPU the simulator and its controller wait
    for.  Paced, and taking the samples from their publishers' batches (Subscriber
    batched), it is woken once a take; on a 2-CPU VM whose idle CPUs halt, the five roles
    in lockstep (cpu_dma_latency held) went from 16-17x real time (woken per sample) to
    18-19x (paced) and 31-33x (paced, from batches; 2026-12-14).  What a follower computes from the samples is the
    same either way; it is later, which in lockstep no one waits for."""

    def __init__(self, interval: float):
        self.interval = max(0.0, float(interval))
        self._last: float | None = None

    @classmethod
    def for_clock(cls, clock: str) -> "TakePacer":
        return cls(FOLLOWER_TAKE_INTERVAL if clock == "lockstep" else 0.0)

    def wait(self, event) -> None:
        """Wait (on ``event``, Event-like: a stop ends it early) until the next take is due."""
        if self.interval <= 0:
            return
        now = time.monotonic()
        if self._last is not None:
            rest = self._last + self.interval - now
            if rest > 0:
                event.wait(rest)
                now = time.monotonic()
        self._last = now
