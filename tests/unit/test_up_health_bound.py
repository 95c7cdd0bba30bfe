"""The supervisor's memory for health samples (services/base/supervisor.py): anyone can put
samples on hil/<vehicle>/<name>/health; the roles it started are always kept, at most
OTHER_HEALTH_KEPT other names, and the rest are counted and named once in a warning."""
from __future__ import annotations

import logging
import tracemalloc
from types import SimpleNamespace

from services.base.deploy import load_deploy
from services.base.supervisor import OTHER_HEALTH_KEPT, Supervisor

STARTED = ["simulator", "controller_proxy", "platform", "interface", "base"]


def _item(role: str, **fields):
    return SimpleNamespace(key=f"hil/pirajuba/{role}/health", sample={"t": 1.0, "seq": 0, "tet_p99": 1e-4, **fields})


def _sup(tmp_path):
    sup = Supervisor(load_deploy(), scenario=None, duration=None, clock="realtime", headless=True, report=None,
                     run_dir=str(tmp_path / "rd"), quiet=True)
    sup.procs_planned = list(STARTED)
    return sup


def test_forged_health_on_many_names_is_bounded_and_said_once(tmp_path, caplog):
    sup = _sup(tmp_path)
    n = 20_000
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    with caplog.at_level(logging.WARNING, logger="hil.up"):
        for i in range(n):
            sup._on_health(_item(f"forged{i:06d}"))
        for r in STARTED:                                   # the run's own roles: always taken
            sup._on_health(_item(r, proc_cpu=0.1))
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert set(STARTED) <= set(sup.health)
    assert len(sup.health) == len(STARTED) + OTHER_HEALTH_KEPT
    assert grown < 2_000_000, grown                         # (unbounded: ~26 MB for these)
    assert sup._ignored == n - OTHER_HEALTH_KEPT
    warns = [r.getMessage() for r in caplog.records if "health samples from more role names" in r.getMessage()]
    assert len(warns) == 1, warns
    assert f"'forged{OTHER_HEALTH_KEPT:06d}'" in warns[0], warns[0]


def test_the_report_and_summary_count_what_was_ignored(tmp_path, capsys):
    sup = _sup(tmp_path)
    for i in range(OTHER_HEALTH_KEPT + 5):
        sup._on_health(_item(f"{i:03d}" + "x" * 100))
    rep = sup.report(None, set(), 0, 1.0)
    hi = rep["health_ignored"]
    assert hi["samples"] == 5 and len(hi["names"]) == 3 and all(len(x) <= 60 for x in hi["names"]), hi
    assert len(hi["kept_others"]) == OTHER_HEALTH_KEPT
    sup.quiet = False
    sup.summary(rep)
    assert "health: 5 samples from role names this run did not start were ignored" in capsys.readouterr().err
    none = _sup(tmp_path).report(None, set(), 0, 1.0)["health_ignored"]     # none ignored: 0, not null
    assert none["samples"] == 0 and none["names"] == [], none


def test_the_process_cpu_of_a_flood_on_one_name_keeps_no_list(tmp_path):
    """proc_cpu is taken over the run for the roles it started (two sums a role): samples
    at any rate on a started role's key, or on a kept other name, do not grow the supervisor."""
    import time
    sup = _sup(tmp_path)
    sup.t_alive = time.monotonic()            # the run goes
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for i in range(200_000):
        sup._on_health(_item("simulator", proc_cpu=0.1 + 0.2 * (i % 2)))
        sup._on_health(_item("a_tool", proc_cpu=0.5))
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    assert grown < 100_000, grown                           # (a list per sample: ~13 MB)
    assert 0.1 <= sup._proc_run.share("simulator") <= 0.3     # (each window weighted by its length)
    assert "a_tool" not in sup._proc_run
