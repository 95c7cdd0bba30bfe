"""Report figures of a recorded run, in the manner of the paper's figures.

* :func:`trajectory` - plan view, north up, east right (paper Fig. 4);
* :func:`heading_rudder` - heading (full line) with the rudder (dashed), Fig. 5;
* :func:`depth_elevator` - depth (down positive, drawn downwards) with the elevator;
* :func:`speed_rpm` - speed through the water and propeller rpm;
* :func:`cpu_per_role` - CPU use of every role over time, Eq. (10) (Fig. 7); in a
  lockstep run the share of the real-time budget that Eq. (10) is there;
* :func:`tet_per_role` - task execution time of every role over time.

Health samples a role published after its run ended, while it held its final
state and waited to be stopped (``holding`` true), are left out of those two
and of :func:`cpu_summary` (:func:`running`).

Each takes the series of a run (``dict`` topic suffix -> ``dict`` field ->
numpy array, plus ``_rx``: receive time in s since the first sample, and
``_gaps``: where samples are missing by seq, left blank) and returns a
matplotlib Figure.  Angles are drawn in degrees, the propeller in
rpm; everything else in SI units.  The Agg backend is used (no display).
"""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dashboards.headings import near_deg  # noqa: E402

Series = dict[str, dict[str, np.ndarray]]
FIGSIZE = (8.0, 5.5)
C_TRUTH, C_CMD, C_SP = "#1f5fa8", "#d2691e", "#555555"


def _deg(a) -> np.ndarray:
    return np.degrees(np.asarray(a, float))


def heading_deg(psi) -> np.ndarray:
    """Heading in degrees, unwrapped so that a turn through 360 deg stays continuous."""
    return _deg(np.unwrap(np.asarray(psi, float)))


def _gapped(d: dict, *cols) -> tuple:
    """Columns of one topic's series with a NaN after each of its gaps (``_gaps``:
    samples missing by seq), so that a line breaks there instead of drawing a
    straight line across what was never recorded."""
    g = d.get("_gaps")
    if g is None or len(g) == 0:
        return cols
    return tuple(np.insert(np.asarray(c, float), np.asarray(g) + 1, np.nan) for c in cols)


def _empty(fig, ax, what: str):
    ax.text(0.5, 0.5, f"no {what} in this recording", ha="center", va="center", transform=ax.transAxes,
            fontsize=12, color="0.4")
    return fig


def _finish(fig, title: str, subtitle: str | None):
    fig.suptitle(title, fontsize=13, fontweight="bold")
    if subtitle:
        if len(subtitle) > 110:
            subtitle = subtitle[:107] + "..."
        fig.text(0.5, 0.925, subtitle, ha="center", fontsize=8.5, color="0.35")
    fig.tight_layout(rect=(0, 0, 1, 0.92 if subtitle else 0.95))
    return fig


def _setpoints(s: Series, field: str, scale=lambda v: v):
    c = s.get("base/command")
    if not c or field not in c or len(c["t"]) == 0:
        return None
    mode = c.get("mode")
    t, v = c["t"], scale(c[field])
    if mode is not None:
        keep = np.array([m == "auto" for m in mode])
        t, v = t[keep], v[keep]
    if len(t) == 0:
        return None
    return t, v


def heading_setpoints_deg(t_sp, sp_rad, t, psi) -> tuple[np.ndarray, np.ndarray]:
    """Heading set-points (rad, at times ``t_sp``) in degrees, each on the turn nearest
    the unwrapped truth heading (``psi`` at times ``t``) at its time, as the live
    dashboard draws them: a set-point of 200 deg beside a truth at 190 deg reads 200,
    not -160."""
    ref = np.interp(np.asarray(t_sp, float), np.asarray(t, float), heading_deg(psi))
    return np.asarray(t_sp, float), near_deg(np.asarray(sp_rad, float), ref)


def _step(ax, t, v, t_end, **kw):
    """Set-points as steps, up to the end of the state (later ones are not drawn)."""
    keep = t <= t_end
    if not keep.any():
        return
    t, v = t[keep], v[keep]
    tt = np.append(t, t_end)
    vv = np.append(v, v[-1])
    ax.step(tt, vv, where="post", **kw)


def trajectory(s: Series, subtitle: str | None = None):
    fig, ax = plt.subplots(figsize=(7.0, 6.5))
    st = s.get("simulator/state")
    if not st or len(st["t"]) == 0:
        return _finish(_empty(fig, ax, "simulator/state"), "Trajectory (plan view)", subtitle)
    n, e = st["x"], st["y"]
    ax.plot(*_gapped(st, e, n), color=C_TRUTH, lw=1.8, label="vehicle (truth)")
    ax.plot(e[0], n[0], "o", color="green", ms=8, label=f"start, t = {st['t'][0]:.1f} s")
    ax.plot(e[-1], n[-1], "s", color="red", ms=8, label=f"end, t = {st['t'][-1]:.1f} s")
    gps = s.get("simulator/sensors/gps")
    if gps and len(gps["t"]) and "fix" in gps:
        fix = gps["fix"].astype(bool)
        if fix.any():
            ax.plot(gps["east"][fix], gps["north"][fix], ".", color=C_CMD, ms=3, label="GPS fixes")
    ax.set_xlabel("East y [m]")
    ax.set_ylabel("North x [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.4)
    ax.legend(loc="best", fontsize=9)
    return _finish(fig, "Trajectory (plan view, NED)", subtitle)


def _two(title_units):
    fig, (a1, a2) = plt.subplots(2, 1, figsize=FIGSIZE, sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    return fig, a1, a2


def _cmd(s: Series):
    c = s.get("controller_proxy/actuators")
    return c if c and len(c["t"]) else None


def heading_rudder(s: Series, subtitle: str | None = None):
    fig, a1, a2 = _two(None)
    st = s.get("simulator/state")
    if not st or len(st["t"]) == 0:
        return _finish(_empty(fig, a1, "simulator/state"), "Heading and rudder", subtitle)
    t = st["t"]
    a1.plot(*_gapped(st, t, heading_deg(st["psi"])), color=C_TRUTH, lw=1.8, label="heading ψ (truth)")
    sp = _setpoints(s, "heading")
    if sp is not None:
        _step(a1, *heading_setpoints_deg(sp[0], sp[1], t, st["psi"]), t[-1], color=C_SP, lw=1.0, ls=":",
              label="heading set-point")
    comp = s.get("simulator/sensors/compass")
    if comp and len(comp["t"]):
        a1.plot(*_gapped(comp, comp["t"], heading_deg(comp["heading"])), color="0.6", lw=0.8, alpha=0.8, label="compass (magnetic)")
    a1.set_ylabel("heading [deg]")
    a1.grid(True, alpha=0.4)
    a1.legend(loc="best", fontsize=9)
    a2.plot(*_gapped(st, t, _deg(st["delta_r"])), color=C_TRUTH, lw=1.4, label="rudder δr (achieved)")
    c = _cmd(s)
    if c is not None:
        a2.plot(*_gapped(c, c["t"], _deg(c["delta_r"])), color=C_CMD, lw=1.2, ls="--", label="rudder command")
    a2.set_ylabel("rudder [deg]")
    a2.set_xlabel("simulation time t [s]")
    a2.grid(True, alpha=0.4)
    a2.legend(loc="best", fontsize=9)
    return _finish(fig, "Heading (full line) and rudder (dashed: command)", subtitle)


def depth_elevator(s: Series, subtitle: str | None = None):
    fig, a1, a2 = _two(None)
    st = s.get("simulator/state")
    if not st or len(st["t"]) == 0:
        return _finish(_empty(fig, a1, "simulator/state"), "Depth and elevator", subtitle)
    t = st["t"]
    a1.plot(*_gapped(st, t, st["z"]), color=C_TRUTH, lw=1.8, label="depth z (truth)")
    sp = _setpoints(s, "depth")
    if sp is not None:
        _step(a1, *sp, t[-1], color=C_SP, lw=1.0, ls=":", label="depth set-point")
    ds = s.get("simulator/sensors/depth")
    if ds and len(ds["t"]):
        a1.plot(*_gapped(ds, ds["t"], ds["depth"]), color="0.6", lw=0.8, alpha=0.8, label="depth sensor")
    a1.invert_yaxis()
    a1.set_ylabel("depth [m] (down)")
    a1.grid(True, alpha=0.4)
    a1.legend(loc="best", fontsize=9)
    a2.plot(*_gapped(st, t, _deg(st["delta_e"])), color=C_TRUTH, lw=1.4, label="elevator δe (achieved)")
    c = _cmd(s)
    if c is not None:
        a2.plot(*_gapped(c, c["t"], _deg(c["delta_e"])), color=C_CMD, lw=1.2, ls="--", label="elevator command")
    a2.plot(*_gapped(st, t, _deg(st["theta"])), color="0.5", lw=1.0, label="pitch θ")
    a2.set_ylabel("angle [deg]")
    a2.set_xlabel("simulation time t [s]")
    a2.grid(True, alpha=0.4)
    a2.legend(loc="best", fontsize=9)
    return _finish(fig, "Depth and elevator (dashed: command)", subtitle)


def speed_rpm(s: Series, subtitle: str | None = None):
    fig, a1, a2 = _two(None)
    st = s.get("simulator/state")
    if not st or len(st["t"]) == 0:
        return _finish(_empty(fig, a1, "simulator/state"), "Speed and propeller", subtitle)
    t = st["t"]
    a1.plot(*_gapped(st, t, st["speed"]), color=C_TRUTH, lw=1.8, label="speed through water")
    a1.plot(*_gapped(st, t, st["u"]), color="0.5", lw=1.0, label="surge u (over ground)")
    sp = _setpoints(s, "speed")
    if sp is not None:
        _step(a1, *sp, t[-1], color=C_SP, lw=1.0, ls=":", label="speed set-point")
    a1.set_ylabel("speed [m/s]")
    a1.grid(True, alpha=0.4)
    a1.legend(loc="best", fontsize=9)
    a2.plot(*_gapped(st, t, 60.0 * st["prop_rps"]), color=C_TRUTH, lw=1.4, label="propeller (achieved)")
    c = _cmd(s)
    if c is not None:
        a2.plot(*_gapped(c, c["t"], 60.0 * c["prop_rps"]), color=C_CMD, lw=1.2, ls="--", label="command")
    a2.set_ylabel("propeller [rpm]")
    a2.set_xlabel("simulation time t [s]")
    a2.grid(True, alpha=0.4)
    a2.legend(loc="best", fontsize=9)
    return _finish(fig, "Speed and propeller rpm (dashed: command)", subtitle)


def holding(h: dict) -> np.ndarray:
    """Per health sample: published after its role's run ended, while the role held
    its final state and waited to be stopped (``holding`` true; absent, None or NaN,
    as in older recordings: false)."""
    n = len(h.get("_rx", h.get("t", ())))
    v = h.get("holding")
    if v is None or len(v) != n:
        return np.zeros(n, bool)
    return np.array([x is not None and x == x and bool(x) for x in v], bool)


def running(h: dict) -> dict:
    """One health topic's series without its ``holding`` samples (:func:`holding`):
    an idle loop's timing after the run is not the run's.  ``_gaps`` follows the
    samples kept; where samples were taken out between kept ones the line breaks."""
    hold = holding(h)
    if not hold.any():
        return h
    keep = ~hold
    n = keep.size
    out = {k: np.asarray(v)[keep] for k, v in h.items() if k != "_gaps" and np.ndim(v) == 1 and len(v) == n}
    new = np.cumsum(keep) - 1                   # old index -> new index of the last kept sample up to it
    kept = np.flatnonzero(keep)
    g = {int(new[i]) for i in np.asarray(h.get("_gaps", ()), int) if 0 <= new[i] < kept.size - 1}
    g |= {int(new[a]) for a, b in zip(kept[:-1], kept[1:]) if b - a > 1}
    out["_gaps"] = np.array(sorted(g), int)
    return out


def _health(s: Series) -> dict[str, dict]:
    """role -> its health series without the ``holding`` samples (:func:`running`)."""
    return {k.split("/")[0]: running(v) for k, v in s.items() if k.endswith("/health")}


def _health_roles(s: Series, field: str) -> list[str]:
    """The roles whose health samples of the run (with ``field``) the recording holds."""
    return sorted(r for r, v in _health(s).items() if len(v.get(field, [])))


def _finite_mean_pct(a) -> float | None:
    a = np.asarray(a if a is not None else [], float)
    a = a[np.isfinite(a)]
    return float(100.0 * a.mean()) if a.size else None


def cpu_summary(s: Series) -> dict[str, dict]:
    """role -> Eq. (10) over its run, in %: ``mean`` and ``max`` of ``cpu``, ``process_mean``
    of ``proc_cpu`` (None: no value), the ``samples`` they are of and the ``holding``
    samples left out (:func:`holding`).  What the legend of :func:`cpu_per_role` says,
    and ``summary.json``'s ``cpu_pct``."""
    out = {}
    for k, v in s.items():
        if not k.endswith("/health") or not len(v.get("cpu", [])):
            continue
        h = running(v)
        if not len(h.get("cpu", [])):
            continue
        cpu = np.asarray(h["cpu"], float)
        out[k.split("/")[0]] = {"mean": float(100.0 * np.mean(cpu)), "max": float(100.0 * np.max(cpu)),
                                "process_mean": _finite_mean_pct(h.get("proc_cpu")), "samples": int(cpu.size),
                                "holding": int(len(v["cpu"]) - cpu.size)}
    return out


def _cpu_words(clock: str | None) -> tuple[str, str, str]:
    """(title, title with nothing to draw, axis label) of Eq. (10) under the recording's
    clock: in lockstep TET/T_TS is the share of the real-time budget a role's step
    takes, not its CPU use (None, an older recording: CPU use, as it was titled)."""
    if clock == "lockstep":
        # (the dashed lines are said in the subtitle: the title is as long as the figure is wide)
        return ("Share of the real-time budget (TET/T_TS), Eq. (10)", "Share of the real-time budget per role",
                "share of the real-time budget [%]")
    return "CPU use per role, Eq. (10): TET / T_TS (dashed: the whole process)", "CPU use per role", "CPU use [%]"


def cpu_per_role(s: Series, subtitle: str | None = None, clock: str | None = None):
    """Eq. (10) of every role over the run; ``clock``: the recording's (its ``hil``
    metadata's ``clock``), "lockstep" titles it the share of the real-time budget."""
    fig, ax = plt.subplots(figsize=FIGSIZE)
    title, title_empty, ylabel = _cpu_words(clock)
    health = _health(s)
    means = cpu_summary(s)
    roles = sorted(means)
    if not roles:
        return _finish(_empty(fig, ax, "*/health samples"), title_empty, subtitle)
    for r in roles:
        h = health[r]
        (ln,) = ax.plot(*_gapped(h, h["_rx"], 100.0 * h["cpu"]), lw=1.6, marker=".", ms=4,
                        label=f"{r} (mean {means[r]['mean']:.1f} %)")
        pc = np.asarray(h.get("proc_cpu", []), float)
        if means[r]["process_mean"] is not None:
            # the process's CPU (every thread: Zenoh's, the clock's spin), what Eq. (10) leaves out
            ax.plot(*_gapped(h, h["_rx"], 100.0 * pc), lw=1.0, ls="--", color=ln.get_color(),
                    label=f"{r} process CPU (mean {means[r]['process_mean']:.1f} %)")
    ax.set_xlabel("time since the start of the recording [s]")
    ax.set_ylabel(ylabel)
    top = max(float(np.nanmax(100.0 * np.fmax(health[r]["cpu"], health[r].get("proc_cpu", 0.0)))) for r in roles)
    ax.set_ylim(0, max(10.0, 1.1 * top))
    ax.grid(True, alpha=0.4)
    # below the axes: two entries a role, twelve for a full run, never over the lines
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), fontsize=8, ncol=3, frameon=False)
    return _finish(fig, title, subtitle or
                   "full: Eq. (10) (event-driven loops: busy share; recorder: process CPU); "
                   "dashed: every thread's CPU")


def tet_per_role(s: Series, subtitle: str | None = None):
    """Task execution time per role over the run (paper §5.3): p99 (full) and max (dotted)
    of each health window, in ms, log scale, against each role's period (dashed)."""
    fig, ax = plt.subplots(figsize=FIGSIZE)
    health = _health(s)
    roles = _health_roles(s, "tet_p99")
    if not roles:
        return _finish(_empty(fig, ax, "*/health samples"), "Task execution time per role", subtitle)
    for r in roles:
        h = health[r]
        def ms(a):                   # in ms; a window with no iteration yet (TET 0) is not drawn
            a = 1e3 * np.asarray(a, float)
            return np.where(a > 0, a, np.nan)
        p99 = ms(h["tet_p99"])
        worst = float(np.max(h["tet_max_run"] if "tet_max_run" in h else h["tet_max"]))   # the run's, not a window's
        (ln,) = ax.plot(h["_rx"], p99, lw=1.6, label=f"{r} p99 (run max {1e3 * worst:.2f} ms)")
        ax.plot(h["_rx"], ms(h["tet_max"]), lw=0.9, ls=":", color=ln.get_color())
        # (the recorder's period is its drain interval or health interval: no deadline of a step)
        per = float(np.median(h["period"])) if len(h.get("period", [])) and r != "recorder" else 0.0
        if per > 0:
            ax.axhline(1e3 * per, lw=0.8, ls="--", color=ln.get_color(), alpha=0.6)
    ax.set_yscale("log")
    ax.set_xlabel("time since the start of the recording [s]")
    ax.set_ylabel("TET [ms]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), fontsize=8, ncol=3, frameon=False)
    return _finish(fig, "Task execution time per role (full: p99, dotted: max, dashed: period)", subtitle or
                   "each point: one health window (the last 1000 iterations)")


FIGURES = {
    "trajectory": trajectory,
    "heading_rudder": heading_rudder,
    "depth_elevator": depth_elevator,
    "speed_rpm": speed_rpm,
    "cpu": cpu_per_role,
    "tet": tet_per_role,
}
