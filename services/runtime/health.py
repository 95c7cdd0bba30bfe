"""Timing health of a role's loop (paper §5.3).

TET, the task execution time of one loop iteration, and CPU use as in the
paper's Eq. (10): CPU(t) = 1 - (T_TS - T_TET(t)) / T_TS = T_TET(t) / T_TS
(the printed equation misplaces a parenthesis; this is its evident meaning),
with T_TS the sampling period.

Eq. (10) counts the loop's own step, in wall time.  What the process does
besides (Zenoh's threads, the clock's sleep-and-spin, logging) is not in it:
``proc_cpu`` (process CPU time / wall time, every thread) gives that figure
beside it.  In lockstep T_TS is the simulated step: ``cpu`` is then the share
of a real-time budget the step would use, not the machine's load.

What paces the loop (``pace``) decides what ``cpu`` is: "wall" (once per period
of wall time: the realtime clock, the interface's tick) and "steps" (once per
simulation step, lockstep) take Eq. (10); "input" (as its input comes: an
event-driven loop, or a follower that takes the newest step and skips the
ones it is behind on, so that it does not run once per period) takes the
loop's busy share of wall time, sum of TET / wall over the health interval,
which no loop can take past 100 %: Eq. (10) of a loop that skips steps counts
each step it did against one period and overstates it (a proxy that ticks
every other step at 2 kHz read 129 % while its process used 27 %).
"""
from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from protocols.schema import INT_MAX


def cpu_use(tet: float, period: float) -> float:
    """Paper Eq. (10): CPU = 1 - (T_TS - T_TET)/T_TS, i.e. T_TET/T_TS."""
    if period <= 0:
        return 0.0
    return 1.0 - (period - tet) / period


PACES = ("wall", "steps", "input")   # what paces a loop (HealthMeter.pace; the health's pace)
DROPPED_NAMED = 4     # subscriptions named in the health's dropped_on (the most samples dropped first)
ACTIVE_SLACK = 0.05   # s: an event-driven loop whose last active step is this recent is running
#                       (a loop with a period: 3 periods)


class HealthMeter:
    """Collects TET per loop iteration and message counts; builds the HEALTH sample."""

    def __init__(self, period: float = 0.0, window: int = 1000, node=None):
        self.period = float(period)
        self._tets: deque[float] = deque(maxlen=int(window))
        # how late each step's wake-up was after its deadline (s; a realtime clock's loop
        # passes it with the step's TET: record(..., late=)), over the same window
        self._lates: deque[float] = deque(maxlen=int(window))
        #: what paces the loop (PACES): None, a loop with a period that did not say (its
        #: cpu Eq. (10), no pace in the sample); a period of 0 is "input"
        self.pace: str | None = None
        #: the role's run ended and it waits to be stopped (the simulator holding its final
        #: state): its samples say so (``holding``), and a run's figures leave them out
        self.holding = False
        self._lock = threading.Lock()
        self._t_begin: float | None = None
        self.steps = 0
        self.overruns = 0
        self._extra_rejected = 0
        self._node = node
        self._pub = None
        self._last_pub_wall: float | None = None
        # rates: (wall, samples_in, samples_out) at each publish; a rate spans back to the
        # newest of these at least `rate_window` s old (the oldest one if none is), so a
        # publish soon after another (an end-of-run or closing sample) still covers a
        # full window instead of the few ms since the previous publish
        self.rate_window = 1.0
        self._rate_hist: deque[tuple] = deque(maxlen=4096)   # (wall, in, out, process CPU, busy)
        self._rate_in = 0.0
        self._rate_out = 0.0
        self._last_t = 0.0
        # the process's CPU time and the loop's busy time, per wall second, over the same
        # window as the rates
        self._busy = 0.0
        self._proc_cpu = 0.0
        self._busy_frac = 0.0
        self.tet_max_run = 0.0
        # the same four over a window that ends at the loop's last activity (its last step,
        # unless the role says a step was idle), for the closing sample: a role that holds after
        # its run (the simulator holds its final state until it is stopped) would otherwise
        # close with rates of the hold, not of the run
        self._t_active: float | None = None      # time.perf_counter() of the last active step
        self._step_ivl: float | None = None      # an event-driven loop's typical step interval (s)
        self._run_rates: tuple[float, float, float, float] | None = None

    # -- per iteration -----------------------------------------------------
    def begin(self) -> None:
        self._t_begin = time.perf_counter()

    def end(self, active: bool = True) -> float:
        """End the iteration begun by begin(); returns its TET (s).  ``active``: the
        iteration did the run's work (False: a loop that ticks while idle, e.g. the
        interface with nothing of the run to draw; see :meth:`record`)."""
        if self._t_begin is None:
            return 0.0
        now = time.perf_counter()
        tet = now - self._t_begin
        self._t_begin = None
        self.record(tet, active=active, now=now)
        return tet

    def record(self, tet: float, overrun: bool = False, active: bool = True, now: float | None = None,
               late: float | None = None) -> None:
        """One iteration of TET `tet`; an overrun if flagged or TET > period.  An
        ``active`` one (the default) moves the end of the closing sample's rate
        window (:meth:`publish_final`) to now.  ``late``: how late the iteration's
        wake-up was after its deadline (s; the realtime clock passes it)."""
        if active:
            now = time.perf_counter() if now is None else now
            last = self._t_active
            if last is not None and self.period <= 0:   # an event-driven loop: its typical step interval
                gap = min(now - last, 0.5)                 # (EWMA; a pause weighs at most 0.5 s)
                self._step_ivl = gap if self._step_ivl is None else 0.9 * self._step_ivl + 0.1 * gap
            self._t_active = now
        with self._lock:
            self._tets.append(float(tet))
            if late is not None:
                self._lates.append(late)
            self._busy += tet
            if tet > self.tet_max_run:
                self.tet_max_run = float(tet)
            self.steps += 1
            if overrun or (self.period > 0 and tet > self.period):
                self.overruns += 1

    def add_rejected(self, n: int = 1) -> None:
        """Count rejected outside input that is not a bus sample (e.g. a datagram)."""
        with self._lock:
            self._extra_rejected += int(n)

    # -- summary -------------------------------------------------------------
    def _counts(self) -> tuple[int, int, int, int]:
        n = self._node
        if n is None:
            return 0, 0, 0, self._extra_rejected
        subs = list(n._subs)
        s_in = sum(s.received for s in subs)
        s_out = sum(p.sent for p in list(n._pubs))
        gaps = sum(getattr(s, "gaps", 0) for s in subs)
        rej = sum(getattr(s, "rejected", 0) for s in subs) + self._extra_rejected
        return s_in, s_out, gaps, rej

    def _dropped(self) -> tuple[int, str]:
        """Samples this role's subscribers' own buffers threw away (the role fell behind its
        input: a ring or queue full, the oldest dropped), and by whom: ``"ROLE/TOPIC N, ..."``
        (the subscribed key without ``hil/VEHICLE/``; the most first, at most DROPPED_NAMED)."""
        n = self._node
        if n is None:
            return 0, ""
        by: dict[str, int] = {}
        for s in list(n._subs):
            d = getattr(s, "dropped", 0)
            if isinstance(d, int) and d > 0:
                key = str(getattr(s, "key", "?"))
                pre = f"hil/{getattr(n, 'vehicle', '')}/"
                name = key[len(pre):] if key.startswith(pre) else key
                name = name if len(name) <= 60 else name[:57] + "..."
                by[name] = by.get(name, 0) + d
        if not by:
            return 0, ""
        worst = sorted(by.items(), key=lambda kv: (-kv[1], kv[0]))
        text = ", ".join(f"{k} {v}" for k, v in worst[:DROPPED_NAMED])
        if len(worst) > DROPPED_NAMED:
            text += f", +{len(worst) - DROPPED_NAMED} more"
        return sum(by.values()), text

    def snapshot(self) -> dict:
        """The HEALTH topic fields except t and seq."""
        with self._lock:
            tets = np.fromiter(self._tets, float) if self._tets else None
            lates = np.fromiter(self._lates, float) if self._lates else None
            steps, overruns = self.steps, self.overruns
        period = self.period
        pace = "input" if period <= 0 else self.pace
        if tets is None:
            p50 = p99 = tmax = cpu = cpu_max = 0.0
        else:
            p50, p99 = (float(v) for v in np.percentile(tets, [50, 99]))
            tmax = float(tets.max())
            if pace != "input":
                cpu = cpu_use(float(tets.mean()), period)
                cpu_max = cpu_use(tmax, period)
            else:           # not once per period: its busy share of wall time (at most all of it)
                cpu = cpu_max = min(self._busy_frac, 1.0)
        # counters of 64 bits at most (the topic's int): a count past it must not stop the health
        s_in, s_out, gaps, rej = (min(c, INT_MAX) for c in self._counts())
        dropped, dropped_on = self._dropped()
        snap = {
            "period": period, "tet_p50": p50, "tet_p99": p99, "tet_max": tmax,
            "cpu": cpu, "cpu_max": cpu_max, "proc_cpu": self._proc_cpu, "tet_max_run": self.tet_max_run,
            "overruns": overruns, "steps": steps,
            "rate_in": self._rate_in, "rate_out": self._rate_out,
            "samples_in": s_in, "samples_out": s_out, "gaps": gaps, "rejected": rej,
            "dropped": min(dropped, INT_MAX), "dropped_on": dropped_on,
            "window_steps": 0 if tets is None else int(tets.size), "holding": bool(self.holding),
        }
        if pace is not None:
            snap["pace"] = pace
        if lates is not None:
            snap["late_p99"] = float(np.percentile(lates, 99))
            snap["late_max"] = float(lates.max())
        if self._rate_hist:          # the totals at the last rates update: (wall, in, out, process CPU, busy)
            last = self._rate_hist[-1]
            snap["wall_s"], snap["proc_cpu_s"] = last[0], last[3]
        return snap

    def _update_rates(self, now: float) -> None:
        """Rates over the last full window ending `now` (never reset by a publish):
        counts since the newest publish at least `rate_window` s ago, or since the
        first publish if the meter has not been publishing that long.  And the run's
        rates for the closing sample: these same rates when the loop ran to
        (nearly) `now` (its last active step within 3 periods; without a period,
        ACTIVE_SLACK or 1.5 of its typical step interval), kept
        while it holds, so that they cover a window in which it ran (counts and
        time both end there)."""
        s_in, s_out, _, _ = self._counts()
        # one history of the running totals: samples in, out, the process's CPU time, the loop's busy time
        totals = (s_in, s_out, time.process_time(), self._busy)
        hist = self._rate_hist
        w = self.rate_window
        # drop references a newer one makes unnecessary (hist[1] already a full window old)
        while len(hist) >= 2 and now - hist[1][0] >= w:
            hist.popleft()
        if hist:
            t0, *before = hist[0]
            dt = now - t0
            if dt > 0:
                self._rate_in, self._rate_out, self._proc_cpu, self._busy_frac = (
                    (a - b) / dt for a, b in zip(totals, before))
                # the loop ran in this window and to (nearly) its end: the idle tail after its last
                # active step is short, within 3 periods, or for an event-driven loop ACTIVE_SLACK or
                # 1.5 of its typical step interval (one that publishes before its step, waiting for
                # its input at a low rate, still counts as running)
                t_act = self._t_active
                slack = 3 * self.period if self.period > 0 else max(ACTIVE_SLACK, 1.5 * (self._step_ivl or 0.0))
                if t_act is None or (t_act > t0 and now - t_act <= slack):
                    self._run_rates = (self._rate_in, self._rate_out, self._proc_cpu, self._busy_frac)
        hist.append((now, *totals))

    def publish_if_due(self, t: float, interval: float = 1.0) -> bool:
        """Publish the HEALTH topic if `interval` wall seconds passed since the last one."""
        if self._node is None:
            return False
        now = time.perf_counter()
        if self._last_pub_wall is not None and now - self._last_pub_wall < interval:
            return False
        if interval > 0:
            self.rate_window = float(interval)   # a forced publish (interval 0) keeps the window
        # the first call starts the rate history (rates 0.0) and publishes at once
        self._update_rates(now)
        self._last_pub_wall = now
        if self._pub is None:
            self._pub = self._node.publisher(self._node.health_topic, block=True)
        self._last_t = t
        self._pub.put(self.snapshot(), t)
        return True

    def publish_final(self) -> bool:
        """One last HEALTH sample with the final counters (Node.close() calls it
        when this meter has published before).  Its rates (``rate_in``,
        ``rate_out``, ``proc_cpu``; ``cpu`` of a loop with no period) are those of
        the last health window in which the loop was active, not of the hold: a
        role that held after its run (waiting to be stopped) closes with the
        rates of its run, and the sample is not ``holding`` (it was stopped)."""
        if self._node is None or self._pub is None:
            return False
        self._update_rates(time.perf_counter())
        if self._run_rates is not None:
            self._rate_in, self._rate_out, self._proc_cpu, self._busy_frac = self._run_rates
        self.holding = False
        self._pub.put(self.snapshot(), self._last_t)
        return True
