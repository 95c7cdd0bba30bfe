"""Presence lines say when a role was lost in words a person reads (a clock time, the seconds
since the role started, the simulation time when known), not a raw epoch."""
from __future__ import annotations

import logging
import re
import time

from services.base.common import PresenceLog, presence_note
from services.runtime.node import Node
from tests.conftest import wait_until


def test_the_note_is_a_clock_time_the_seconds_since_start_and_the_simulation_time():
    ts = 1797200050.608                  # the review's: 2026-12-13T22:14:10.608Z
    note = presence_note(ts, ts - 12.34, 10.016)
    assert note == "22:14:10.608Z, 12.3 s after start, simulation t = 10.02 s"
    assert presence_note(ts, ts - 1.0) == "22:14:10.608Z, 1.0 s after start"
    assert "1797200050" not in note


def _watch(mesh, caplog):
    """A watcher role (interface) with its PresenceLog, a base and a simulator, real Zenoh
    sessions on loopback."""
    m = mesh(["interface", "base", "simulator"])
    nodes = {"interface": Node("interface", zenoh=m.options("interface"))}
    pl = PresenceLog(nodes["interface"], logging.getLogger("test.presence_note"))
    for r in ("simulator", "base"):
        nodes[r] = Node(r, zenoh=m.options(r))
    ups = []
    ok = wait_until(lambda: ups.extend(pl.poll()) or {r for r, a, _ in ups if a} >= {"base", "simulator"}, 10)
    if not ok:
        for n in nodes.values():
            n.close()
    assert ok, ups                                        # (their coming up, logged)
    return nodes, pl


def _wait_poll(pl, n=1, **kw):
    got = []
    assert wait_until(lambda: got.extend(pl.poll(**kw)) or len(got) >= n, 10)
    return got


def test_presence_log_lines_carry_no_raw_epoch(mesh, caplog):
    nodes, pl = _watch(mesh, caplog)
    try:
        with caplog.at_level(logging.INFO, logger="test.presence_note"):
            nodes["base"].close()
            got = _wait_poll(pl, t_sim=3.5)
        assert [(r, a) for r, a, _ in got] == [("base", False)]
        text = caplog.text
        assert re.search(r"WARNING.*presence: base lost \(noticed at \d\d:\d\d:\d\d\.\d\d\dZ, \d+\.\d s after "
                         r"start, simulation t = 3\.50 s\)", text), text
        assert not re.search(r"\d{9,}\.\d", text), text        # no epoch seconds
        assert pl.outages[0]["lost"] <= time.time()                # the report keeps wall times
    finally:
        for n in nodes.values():
            n.close()


def test_a_role_gone_after_the_simulators_run_is_news_not_a_warning(mesh, caplog):
    nodes, pl = _watch(mesh, caplog)
    try:
        hm = nodes["simulator"].health
        hm.publish_if_due(70.0, 0.0)
        hm.holding = True                          # as the simulator after its run
        hm.publish_if_due(70.0, 0.0)
        assert wait_until(lambda: pl.run_over, 10)
        with caplog.at_level(logging.INFO, logger="test.presence_note"):
            nodes["base"].close()
            got = _wait_poll(pl)
        assert [(r, a) for r, a, _ in got] == [("base", False)]
        assert "presence: base gone after the run's end" in caplog.text
        assert "WARNING" not in caplog.text and "lost" not in caplog.text
        # a next run (health not holding) makes a loss a loss again
        hm.holding = False
        hm.publish_if_due(0.5, 0.0)
        assert wait_until(lambda: not pl.run_over, 10)
    finally:
        for n in nodes.values():
            n.close()
