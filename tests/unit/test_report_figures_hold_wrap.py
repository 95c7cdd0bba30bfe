"""``hil report``'s figures (dashboards/report_plots.py): heading set-points on the
truth's turn, health samples of a role holding after its run left out, and Eq. (10)
named after the recording's clock."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dashboards import report_plots as rp
from dashboards.headings import near_deg


def _line(ax, label):
    (ln,) = [ln for ln in ax.lines if ln.get_label() == label]
    return ln.get_data()


def _turn_through_180():
    """20 s of truth turning from 170 to 210 deg, recorded wrapped to (-180, 180] as the
    simulator's psi is, and two set-points of 180 and 200 deg; a command's heading is
    wrapped to [-180, 180): 200 deg arrives as -160 deg."""
    t = np.arange(0.0, 20.0, 0.1)
    psi = np.radians(170.0 + 2.0 * t)
    psi = np.arctan2(np.sin(psi), np.cos(psi))
    zeros = np.zeros_like(t)
    state = {"t": t, "psi": psi, "delta_r": zeros, "_rx": t, "_gaps": np.array([], int)}
    cmd = {"t": np.array([0.0, 10.0]), "heading": np.radians([-180.0, -160.0]), "depth": np.array([5.0, 5.0]),
           "speed": np.array([1.0, 1.0]), "mode": np.array(["auto", "auto"], dtype=object),
           "_rx": np.array([0.0, 10.0]), "_gaps": np.array([], int)}
    return {"simulator/state": state, "base/command": cmd}


def test_heading_set_points_are_drawn_on_the_turn_of_the_truth():
    """The set-point was drawn at -180/-160 deg beside a truth at 180-210 deg (the
    truth unwrapped, the set-point not): 360 deg apart on the same plot."""
    s = _turn_through_180()
    fig = rp.heading_rudder(s)
    ax = fig.axes[0]
    t_tr, h_tr = _line(ax, "heading ψ (truth)")
    t_sp, h_sp = _line(ax, "heading set-point")
    assert h_tr[0] == pytest.approx(170.0) and h_tr[-1] == pytest.approx(209.8)
    assert np.allclose(h_sp, [180.0, 200.0, 200.0])            # steps, the last held to the end
    assert np.all(np.abs(h_sp - np.interp(t_sp, t_tr, h_tr)) < 180.0)
    rp.plt.close(fig)


def test_one_nearest_turn_function_for_the_dashboard_and_the_report():
    import services.interface.dashboard as dash

    assert dash.near_deg is near_deg and not hasattr(dash, "_near_deg")
    assert near_deg(math.radians(-160.0), 190.0) == pytest.approx(200.0)
    assert near_deg(math.radians(-90.0), None) == pytest.approx(270.0)
    assert np.allclose(near_deg(np.radians([-180.0, -160.0]), np.array([175.0, -170.0])), [180.0, -160.0])


def _health(cpu, proc, hold):
    n = len(cpu)
    h = {"t": np.arange(n, dtype=float), "_rx": np.arange(n, dtype=float), "_gaps": np.array([], int),
         "period": np.full(n, 0.01), "cpu": np.asarray(cpu, float), "proc_cpu": np.asarray(proc, float),
         "tet_p99": np.full(n, 2e-3), "tet_max": np.full(n, 3e-3), "tet_max_run": np.full(n, 4e-3)}
    if hold is not None:
        h["holding"] = hold
    return h


def test_health_samples_published_while_holding_after_the_run_are_left_out():
    """A role holding its final state after the run publishes health of an idle loop:
    it pulled the mean of the run (and summary.json's figures) towards zero."""
    s = {"simulator/health": _health([0.30, 0.40, 0.01, 0.02], [0.5, 0.6, 0.1, 0.1],
                                     # as the report loads a bool field: None where absent
                                     np.array([None, False, True, True], dtype=object)),
         # an older recording: no holding field, every sample the run's
         "base/health": _health([0.1, 0.2], [0.3, 0.3], None)}
    summ = rp.cpu_summary(s)
    assert summ["simulator"] == {"mean": pytest.approx(35.0), "max": pytest.approx(40.0),
                                 "process_mean": pytest.approx(55.0), "samples": 2, "holding": 2}
    assert summ["base"]["mean"] == pytest.approx(15.0) and summ["base"]["holding"] == 0
    fig = rp.cpu_per_role(s)
    ax = fig.axes[0]
    x, y = _line(ax, "simulator (mean 35.0 %)")
    assert np.allclose(x, [0.0, 1.0]) and np.allclose(y, [30.0, 40.0])
    _, y = _line(ax, "simulator process CPU (mean 55.0 %)")
    assert np.allclose(y, [50.0, 60.0])
    rp.plt.close(fig)
    s["simulator/health"]["tet_max_run"] = np.array([4e-3, 5e-3, 9e-3, 9e-3])   # 9 ms: while holding
    fig = rp.tet_per_role(s)
    x, _ = _line(fig.axes[0], "simulator p99 (run max 5.00 ms)")
    assert np.allclose(x, [0.0, 1.0])
    rp.plt.close(fig)


def test_holding_as_a_float_column_and_samples_taken_out_between_kept_ones():
    """load_series makes a bool column with gaps float (1.0, 0.0, NaN): NaN is not holding.
    Samples taken out between kept ones break the line there, and a gap by seq stays."""
    h = _health([0.1, 0.2, 0.9, 0.3, 0.4, 0.5], [0.1] * 6, np.array([np.nan, 0.0, 1.0, 0.0, 0.0, 1.0]))
    h["_gaps"] = np.array([3])                  # samples missing by seq after the 4th
    assert rp.holding(h).tolist() == [False, False, True, False, False, True]
    r = rp.running(h)
    assert np.allclose(r["cpu"], [0.1, 0.2, 0.3, 0.4]) and np.allclose(r["_rx"], [0.0, 1.0, 3.0, 4.0])
    assert r["_gaps"].tolist() == [1, 2]
    assert rp.running(_health([0.1], [0.1], None))["cpu"].tolist() == [0.1]


@pytest.mark.parametrize("clock, title, ylabel", [
    ("lockstep", "share of the real-time budget (tet/t_ts), eq. (10)", "share of the real-time budget [%]"),
    ("realtime", "cpu use per role, eq. (10)", "CPU use [%]"),
    (None, "cpu use per role, eq. (10)", "CPU use [%]"),           # an older recording: no clock said
])
def test_eq_10_is_named_after_the_recordings_clock(clock, title, ylabel):
    """In lockstep TET/T_TS is the share of the real-time budget a step takes, not
    CPU use: cpu.png said "CPU use per role" for every recording."""
    s = {"simulator/health": _health([0.3, 0.4], [0.5, 0.6], None)}
    fig = rp.cpu_per_role(s, clock=clock)
    sup = fig._suptitle.get_text().lower()
    assert title in sup and (("cpu use" in sup) is (clock != "lockstep")), sup
    assert fig.axes[0].get_ylabel() == ylabel
    rp.plt.close(fig)
