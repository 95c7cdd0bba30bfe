"""Steps that ran on a stale command, in realtime.

The simulator (services/simulator/role.py CommandDeadline) knows every step: besides the
commands that came late, it counts the steps that ran on an older command than the one
for the state before them, whether that command came late or never (a state the
controller or its wire proxy skipped). The wire proxy counts the clock steps it never
ticked when it fell behind (``ticks_skipped``). hil up's summary says both in lines whose
numbers add up against the step count, and takes the simulator's closing numbers, also
when a signal ends the run (the simulator holds its closing config for the supervisor)."""
from __future__ import annotations

import signal
import time
from types import SimpleNamespace

from services.base import supervisor as sup_mod
from services.base.supervisor import Proc, Supervisor, deadline_line, wire_line
from services.controller_proxy.wire_io import Counters
from services.controller_proxy.wire_proxy import clocks_skipped
from services.simulator.role import CommandDeadline, CountingStopper, hold_closing_config


def _run(dl: CommandDeadline, n: int, answers: dict[int, list[int]], failsafe=()) -> None:
    """`n` steps; answers[k]: the states whose commands are taken at state k, in order."""
    for k in range(n):
        for ck in answers.get(k, ()):
            dl.command(ck, k)
        dl.step(k, k in failsafe)


def test_a_controller_in_time_leaves_no_stale_step():
    dl = CommandDeadline()
    _run(dl, 100, {k: [k] for k in range(1, 100)})     # (state 0's answers came before the run)
    assert dl.as_dict() == {"commands": 99, "late": 0, "max_steps_late": 0, "steps": 100, "stale_steps": 0,
                            "stale_late": 0, "stale_none": 0}


def test_skipped_and_late_states_make_stale_steps_that_add_up():
    """The reviewer's run in small: states 10-12 and 20 never answered (the proxy ticked only
    the newest clock), states 30 and 31 answered one step late, state 40 answered twice (the
    second late). The commands alone said 'N of M late': the skipped states were nowhere."""
    answers = {k: [k] for k in range(1, 60) if k not in (10, 11, 12, 20, 30, 31, 32)}
    answers[31] = [30]              # state 30's command, taken at 31
    answers[32] = [31, 32]          # state 31's, late, then 32's in time
    answers[41] = [40, 41]          # state 40's again (a second answer, late), then 41's
    dl = CommandDeadline()
    _run(dl, 60, answers)
    cl = dl.as_dict()
    assert cl["steps"] == 60
    # stale: 10, 11, 12, 20 (never came), 30, 31 (came late); 41 was in time (41's came after 40's)
    assert (cl["stale_steps"], cl["stale_late"], cl["stale_none"]) == (6, 2, 4), cl
    assert cl["late"] == 3 and cl["max_steps_late"] == 1, cl
    assert cl["commands"] == (59 - 7) + 1 + 1 + 2, cl     # 41's two, 31's one (30's), 32's two
    # every step is one of: the first, on the command for the state before it, on an older one
    fresh = cl["steps"] - 1 - cl["stale_steps"]
    assert fresh == 53


def test_a_late_command_that_is_the_last_taken_makes_the_step_stale():
    dl = CommandDeadline()
    _run(dl, 6, {1: [1], 2: [2], 3: [3, 2], 4: [4], 5: [5]})    # state 2's again after 3's: step 3 on 2's
    cl = dl.as_dict()
    assert cl["stale_steps"] == 1 and cl["stale_none"] == 1 and cl["late"] == 1, cl


def test_failsafe_steps_are_stale_and_commands_after_the_first_keep_counting():
    dl = CommandDeadline()
    _run(dl, 10, {k: [k] for k in range(1, 10)}, failsafe={4, 5})
    cl = dl.as_dict()
    assert cl["stale_steps"] == 2 and cl["stale_none"] == 2, cl


def test_stale_steps_waiting_for_their_late_command_are_bounded():
    dl = CommandDeadline()
    _run(dl, CommandDeadline.KEEP + 100, {})          # a silent controller
    assert len(dl._waiting) == CommandDeadline.KEEP
    dl.command(1, dl.steps)                            # state 1's, long gone from the list: none came
    dl.command(dl.steps - 1, dl.steps)                 # the newest stale step's, late: counted
    cl = dl.as_dict()
    assert cl["stale_steps"] == CommandDeadline.KEEP + 99 and cl["stale_late"] == 1, cl


# --- the wire proxy -----------------------------------------------------------------------
def test_clock_steps_the_proxy_skips_when_it_falls_behind():
    assert clocks_skipped([5, 6, 7, 8], 4, 8) == 3                 # behind by four: 5, 6, 7 not ticked
    assert clocks_skipped([5, 5, 6, 6], 4, 6) == 1                 # re-sent ones count once
    assert clocks_skipped([7, 7], 7, 7) == 0                       # a step re-sent (lockstep)
    assert clocks_skipped([3, 4], None, 4) == 1                    # the first ticks
    assert clocks_skipped([1, 2, 3], 900, 3) == 2                  # a new run: the step went back
    assert clocks_skipped([8, 9], 9, 9) == 0                       # older than the latest tick: seen before
    assert clocks_skipped((), 3, 9) == 5                            # clock samples 4-8 never came (dropped)
    assert clocks_skipped([0, 0, 1, 2], None, 2) == 1               # the state shown before the start is not one


def test_ticks_skipped_is_an_event_not_a_rejection():
    c = Counters()
    c.add("ticks_skipped", 4)
    c.add("ticks")
    assert c.rejected == 0


# --- the summary ------------------------------------------------------------------------------
def test_the_summary_line_on_stale_steps_adds_up_against_the_steps():
    line = deadline_line({"commands": 2989, "late": 22, "max_steps_late": 2, "steps": 3000, "stale_steps": 35,
                          "stale_late": 22, "stale_none": 13})
    assert line == ("controller: 2964 of 3000 steps ran on the command for the state before them, 35 on an older "
                    "one (for 22 that command came late, for 13 it never came) and the first on the command the "
                    "run started with; 22 of 2989 commands came after the next step had begun (the worst 2 "
                    "steps late)")
    assert 2964 + 35 + 1 == 3000
    line = deadline_line({"commands": 590, "late": 0, "max_steps_late": 0, "steps": 600, "stale_steps": 9,
                          "stale_late": 0, "stale_none": 9})
    assert line == ("controller: 590 of 600 steps ran on the command for the state before them, 9 on an older one "
                    "(that command never came) and the first on the command the run started with; all 590 "
                    "commands in time for the next step")
    line = deadline_line({"commands": 6999, "late": 0, "max_steps_late": 0, "steps": 7000, "stale_steps": 0,
                          "stale_late": 0, "stale_none": 0})
    assert line == ("controller: all 6999 commands in time for the next step; each of the 7000 steps but the "
                    "first ran on the command for the state before it")
    line = deadline_line({"commands": 0, "late": 0, "max_steps_late": 0, "steps": 50, "stale_steps": 49,
                          "stale_late": 0, "stale_none": 49})
    assert line.startswith("controller: no command reached the simulator during the run (its 50 steps")
    # a report of a simulator that counted commands only reads as before; a forged one: no line
    assert deadline_line({"commands": 10, "late": 1, "max_steps_late": 1}) == \
        "controller: 1 of 10 commands came after the next step had begun (the worst 1 step late)"
    for bad in ("x", {"commands": -1, "late": 0}, {"commands": True, "late": 0}, None):
        assert deadline_line(bad) is None
    assert deadline_line({"commands": 3, "late": 0, "steps": 4, "stale_steps": 9}).startswith(
        "controller: all 3 commands")                              # counts that cannot be: the commands only


def test_the_wire_summary_line_says_the_skipped_clock_steps():
    line = wire_line({"ticks": 2989, "ticks_unanswered": 3, "ticks_skipped": 13})
    assert line.startswith("controller (wire): 13 clock steps were never ticked (the proxy had fallen behind")
    assert "; 3 of 2989 ticks had no answer before the next tick" in line
    assert wire_line({"ticks": 10, "ticks_skipped": 1}).startswith("controller (wire): 1 clock step was never")
    assert wire_line({"ticks": 10, "ticks_unanswered": 0}) is None and wire_line("forged") is None
    assert "2 commands had a part its mix cannot give" in wire_line({"ticks": 10, "mix_residual": 2})
    # the refusals by kind (not the events: accepted, sent, ticks ...), most first
    line = wire_line({"ticks": 10, "accepted": 9, "sent": 40, "foreign": 800, "checksum": 2})
    assert line == ("controller (wire): 802 refused whole (foreign 800, checksum 2: datagrams from the controller "
                    "by kind, and the operator commands and samples it could not send; each kind said in the "
                    "controller_proxy's log)"), line


def test_the_summary_prints_both_lines(capsys):
    fs = {"t": 30.0, "z": 5.0, "psi": 0.0, "speed": 1.0, "failsafe": False}
    cl = {"commands": 2989, "late": 22, "max_steps_late": 2, "steps": 3000, "stale_steps": 35, "stale_late": 22,
          "stale_none": 13}
    role = {"health": None, "alive": True, "died": False, "samples_in": 1, "samples_out": 1}
    rep = {"ok": True, "exit": 0, "wall_time": 1.0, "clock": "realtime", "final_state": fs,
           "roles": {"simulator": {**role, "config": {"command_lateness": cl}},
                     "controller_proxy": {**role, "config": {"wire": {"ticks": 2989, "ticks_skipped": 13}}}}}
    Supervisor.summary(SimpleNamespace(quiet=False), rep)
    err = capsys.readouterr().err
    assert "  controller: 2964 of 3000 steps ran on the command for the state before them" in err
    assert "  controller (wire): 13 clock steps were never ticked" in err


# --- the closing numbers on a signal -------------------------------------------------------------
class _Node:
    def __init__(self, alive=(), configs=None):
        self._alive = set(alive)
        self.replies = configs or {}
        self.asked: list[str] = []

    def alive(self):
        return set(self._alive)

    def query_config(self, role, timeout=2.0):
        self.asked.append(role)
        r = self.replies.get(role)
        return r.pop(0) if isinstance(r, list) and len(r) > 1 else (r[0] if isinstance(r, list) else r)


def test_alone_the_simulator_does_not_hold_its_closing_config():
    assert hold_closing_config(_Node(alive={"simulator"}), SimpleNamespace(signals=1), hold=5.0) < 0.5


def test_beside_a_supervisor_it_holds_until_the_second_signal_or_the_hold():
    st = SimpleNamespace(signals=1)
    assert 0.1 <= hold_closing_config(_Node(alive={"supervisor"}), st, hold=0.15) < 1.0
    st.signals = 2
    assert hold_closing_config(_Node(alive={"supervisor"}), st, hold=5.0) < 0.5


def test_the_counting_stopper_counts_every_signal():
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        st = CountingStopper()
        assert signal.getsignal(signal.SIGTERM) == st._handler
        st._handler(signal.SIGTERM, None)
        st._handler(signal.SIGINT, None)
        assert st.stop and st.signal == signal.SIGTERM and st.signals == 2
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _sup(tmp_path):
    from services.base.deploy import load_deploy

    return Supervisor(load_deploy(), scenario=None, duration=None, clock="realtime", headless=True, report=None,
                      run_dir=str(tmp_path / "rd"), quiet=True)


def _proc(role, pid):
    return Proc(role, SimpleNamespace(pid=pid, poll=lambda: None), None, 0.0)


def test_the_report_takes_the_simulators_closing_config_after_a_sigterm(tmp_path, monkeypatch):
    """A run stopped by Ctrl-C: the simulator's config, as queried, still says running, with the
    counts of its last health sample; the supervisor SIGTERMs it first and takes the config it
    holds once its run ended, then the wire proxy's counters once they cover its last step."""
    sent = []
    monkeypatch.setattr(sup_mod.os, "killpg", lambda pid, s: sent.append((pid, s)))
    sup = _sup(tmp_path)
    sup.procs = {"simulator": _proc("simulator", 101), "controller_proxy": _proc("controller_proxy", 102)}
    mid = {"run": "running", "command_lateness": {"commands": 556, "late": 0, "max_steps_late": 0, "steps": 557,
                                                  "stale_steps": 0, "stale_late": 0, "stale_none": 0}}
    end = {"run": "ended", "ended_at": 6.0, "command_lateness": {"commands": 598, "late": 0, "max_steps_late": 0,
                                                                 "steps": 600, "stale_steps": 1, "stale_late": 0,
                                                                 "stale_none": 1}}
    sup.configs = {"simulator": mid, "controller_proxy": {"wire": {"ticks": 555}, "last_tick_k": 556}}
    node = _Node(configs={"simulator": [mid, end],
                          "controller_proxy": [{"wire": {"ticks": 590}, "last_tick_k": 590},
                                               {"wire": {"ticks": 599, "ticks_skipped": 1}, "last_tick_k": 600}]})
    sup._closing_configs(node, wait=2.0)
    assert sent == [(101, signal.SIGTERM)]
    assert sup.configs["simulator"] is end
    assert sup.configs["controller_proxy"]["wire"] == {"ticks": 599, "ticks_skipped": 1}


def test_a_simulator_that_ended_its_run_is_left_to_stop_all(tmp_path, monkeypatch):
    sent = []
    monkeypatch.setattr(sup_mod.os, "killpg", lambda pid, s: sent.append((pid, s)))
    sup = _sup(tmp_path)
    sup.procs = {"simulator": _proc("simulator", 101)}
    for cfg in ({"run": "ended", "ended_at": 70.0}, {"run": "waiting"}, None):
        sup.configs = {"simulator": cfg}
        sup._closing_configs(_Node(), wait=0.1)
        assert sent == [] and sup.configs["simulator"] is cfg


def test_the_report_counts_no_ignored_health_as_0(tmp_path):
    assert _sup(tmp_path).report(None, set(), 0, 1.0)["health_ignored"]["samples"] == 0


def test_a_simulator_that_never_says_its_end_leaves_the_last_config(tmp_path, monkeypatch, caplog):
    cfg = {"run": "running"}
    monkeypatch.setattr(sup_mod.os, "killpg", lambda pid, s: None)
    sup = _sup(tmp_path)
    sup.procs = {"simulator": _proc("simulator", 101)}
    sup.configs = {"simulator": cfg}
    sup._closing_configs(_Node(configs={"simulator": cfg}), wait=0.2)
    assert sup.configs["simulator"] is cfg
    assert "did not say its run's end" in caplog.text


def test_a_run_of_one_step_reads_right():
    line = deadline_line({"commands": 1, "late": 0, "max_steps_late": 0, "steps": 1, "stale_steps": 0,
                          "stale_late": 0, "stale_none": 0})
    assert line == ("controller: all 1 commands in time for the next step; its one step was the first, on the "
                    "command the run started with")


def test_a_run_that_ended_since_the_query_gets_no_signal(tmp_path, monkeypatch):
    """Ctrl-C just as the run ends: the config queried said running, the simulator's run has
    ended since (it holds its final state): asked again, it is taken as it is, no SIGTERM."""
    sent = []
    monkeypatch.setattr(sup_mod.os, "killpg", lambda pid, s: sent.append((pid, s)))
    sup = _sup(tmp_path)
    sup.procs = {"simulator": _proc("simulator", 101)}
    end = {"run": "ended", "ended_at": 70.0}
    sup.configs = {"simulator": {"run": "running"}}
    sup._closing_configs(_Node(configs={"simulator": end}), wait=0.2)
    assert sent == [] and sup.configs["simulator"] is end


def test_the_silence_warning_says_when_the_allow_list_dropped_datagrams(caplog, monkeypatch):
    """A real controller off the allow-list: its answers arrive and are dropped, and the
    warning said only 'has not answered' (a lab's platform computer, all replies dropped)."""
    import logging

    from services.controller_proxy import wire_proxy as W

    monkeypatch.setattr(W, "QUIET_AFTER", 0.05)
    q = W.Silence(logging.getLogger("t"), "the controller", "clock samples meanwhile",
                  hint=lambda: "(12 datagrams came from senders not on an endpoint's allow-list)")
    with caplog.at_level(logging.WARNING):
        for _ in range(4):          # ticks 0.03 s apart, none answered: past QUIET_AFTER
            q.ticked()
            time.sleep(0.03)
    assert "has not answered" in caplog.text and "12 datagrams came from senders" in caplog.text
