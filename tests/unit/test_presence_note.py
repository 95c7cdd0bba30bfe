"""Presence lines say when a role was lost in words a person reads (a clock time, the seconds
since the role started, the simulation time when known), not a raw epoch."""
from __future__ import annotations

import logging
import re
import time

from services.base.common import PresenceLog, presence_note


class FakeNode:
    role = "simulator"

    def __init__(self):
        self.cb = None

    def on_presence(self, cb):
        self.cb = cb


def test_the_note_is_a_clock_time_the_seconds_since_start_and_the_simulation_time():
    ts = 1797200050.608                  # the review's: 2026-12-13T22:14:10.608Z
    note = presence_note(ts, ts - 12.34, 10.016)
    assert note == "22:14:10.608Z, 12.3 s after start, simulation t = 10.02 s"
    assert presence_note(ts, ts - 1.0) == "22:14:10.608Z, 1.0 s after start"
    assert "1797200050" not in note


def test_presence_log_lines_carry_no_raw_epoch(caplog):
    node = FakeNode()
    pl = PresenceLog(node, logging.getLogger("test.presence_note"))
    node.cb("base", False)
    node.cb("base", True)
    with caplog.at_level(logging.INFO, logger="test.presence_note"):
        got = pl.poll(t_sim=3.5)
    assert [(r, a) for r, a, _ in got] == [("base", False), ("base", True)]
    text = caplog.text
    assert re.search(r"presence: base lost \(noticed at \d\d:\d\d:\d\d\.\d\d\dZ, 0\.\d s after start, "
                     r"simulation t = 3\.50 s\)", text), text
    assert re.search(r"presence: base up \(noticed at \d\d:\d\d:\d\d\.\d\d\dZ, 0\.\d s after start", text), text
    assert not re.search(r"\d{9,}\.\d", text), text        # no epoch seconds
    assert pl.outages[0]["lost"] <= pl.outages[0]["back"] <= time.time()   # the report keeps wall times
