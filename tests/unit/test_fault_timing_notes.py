"""What the simulator says of a fault command it applied is when the fault truly acts:
a start ``at=T`` already past when the command came acts from the time it was applied
(and says the asked time had passed); an end past the run's end is said to be cut short.
And the vehicle-prefix warning of a simulator under ``hil up`` names the deploy file, where
the prefix it is passed (--vehicle-name) really comes from.  The last test, across real
processes (marked integration), has ``hil fault`` and the interactive base print both notes."""
from __future__ import annotations

import logging
import math
import re
import subprocess
import sys

import pytest

from services.simulator.faults import FaultInjector
from services.simulator.role import build_parser, fault_reply, prefix_source
from tests.conftest import wait_until
from tests.integration.conftest import ROOT, role_argv, simulator_beside

CFG = {"dt": 0.01, "k_end": 3000, "duration": 30.0}       # a simulator whose run ends at t = 30 s


def test_a_start_already_past_says_when_it_truly_acts():
    """Before: 'dropout on gps from t=2 s', sent at t = 10.02 s."""
    fi = FaultInjector()
    f = fi.apply({"target": "gps", "kind": "dropout", "t_s": 2.0}, 10.02)
    assert f.describe() == "dropout on gps from t=10.02 s (asked for t=2, already past)"
    assert fault_reply(f, {}, CFG) == f.describe()           # the reply hil fault and the operator print
    assert f.t_start == 2.0 and f.active(10.02)               # (the asked window: it acts from now on)
    list(fi._active(10.02, "gps"))                            # the injector's own log says the same
    assert fi.log == [(10.02, "on: dropout on gps from t=10.02 s (asked for t=2, already past)")]


def test_a_start_already_past_with_a_duration_keeps_its_end_and_says_both():
    fi = FaultInjector()
    f = fi.apply({"target": "gps", "kind": "dropout", "t_s": 2.0, "duration_s": 10.0}, 10.02)
    assert f.describe() == "dropout on gps from t=10.02 s (asked for t=2, already past) for 1.98 s, ends at t=12 s"
    assert f.active(11.99) and not f.active(12.0)            # the end is at + duration, as asked


def test_a_start_now_or_ahead_reads_as_before():
    fi = FaultInjector()
    assert fi.apply({"target": "gps", "kind": "dropout"}, 10.0).describe() == "dropout on gps from t=10 s"
    assert (fi.apply({"target": "gps", "kind": "dropout", "t_s": 20.0, "duration_s": 5.0}, 10.0).describe()
            == "dropout on gps from t=20 s for 5 s")
    assert fi.apply({"target": "gps", "kind": "dropout", "t_s": 10.0}, 10.0).describe() == "dropout on gps from t=10 s"
    # a scenario's [[faults]] table (no 'now'): never 'already past'
    sc = FaultInjector.from_config([{"t_s": 2.0, "target": "imu", "kind": "stick"}])
    assert sc.faults[0].describe() == "stick on imu from t=2 s"


def test_an_end_past_the_runs_end_is_said_to_be_cut_short():
    """Before: 'dropout on gps from t=20 s for 15 s' in a run ending at t = 30 s, without a word."""
    fi = FaultInjector()
    f = fi.apply({"target": "gps", "kind": "dropout", "t_s": 20.0, "duration_s": 15.0}, 10.0)
    assert fault_reply(f, {}, CFG) == ("dropout on gps from t=20 s for 15 s, ends at t=35 s, "
                                       "cut short by the run's end at t=30 s")
    g = fi.apply({"target": "imu", "kind": "dropout", "t_s": 2.0, "duration_s": 100.0}, 10.0)
    assert fault_reply(g, {}, CFG) == ("dropout on imu from t=10 s (asked for t=2, already past) for 92 s, "
                                       "ends at t=102 s, cut short by the run's end at t=30 s")
    # within the run, up to its very end, until cleared, or in a run with no set end: no note
    h = fi.apply({"target": "gps", "kind": "dropout", "t_s": 20.0, "duration_s": 10.0}, 10.0)
    assert fault_reply(h, {}, CFG) == "dropout on gps from t=20 s for 10 s"
    u = fi.apply({"target": "gps", "kind": "dropout"}, 10.0)
    assert fault_reply(u, {}, CFG) == "dropout on gps from t=10 s"
    assert fault_reply(f, {}, {"duration": None, "k_end": None}) == "dropout on gps from t=20 s for 15 s"
    assert fault_reply(f, {}, None) == "dropout on gps from t=20 s for 15 s"
    assert fault_reply(None, {"target": "imu", "kind": "clear"}, CFG) == "cleared imu"


def test_a_jam_cut_short_keeps_its_value_in_the_reply():
    fi = FaultInjector(limits={"fin": math.radians(30.0)})
    f = fi.apply({"target": "rudder", "kind": "jam", "angle_deg": 5.0, "duration_s": 25.0}, 10.0)
    assert fault_reply(f, {}, CFG) == ("jam on rudder at 5 deg from t=10 s for 25 s, ends at t=35 s, "
                                       "cut short by the run's end at t=30 s")


def _loaded(tmp_path, vehicle_line, *argv):
    from services.base.common import load_config

    cfg = tmp_path / "c.toml"
    cfg.write_text(vehicle_line + "\n")
    args = build_parser().parse_args(["--config", str(cfg), *argv])
    d = load_config(args, "simulator", logging.getLogger("test"))
    return d, args, cfg


@pytest.mark.parametrize("vehicle_line", ['vehicle = "pirajuba-sn2"', ""])
def test_under_hil_up_the_prefix_warning_names_the_deploy_file(tmp_path, vehicle_line):
    """hil up passes every role --vehicle-name with its deploy file's vehicle (supervisor._start):
    the prefix comes from the deploy file, as hil up's own warning says.  Before: '(--vehicle-name)'."""
    own = "pirajuba-sn2" if vehicle_line else "pirajuba"        # (no vehicle key: the default prefix)
    d, args, cfg = _loaded(tmp_path, vehicle_line, "--vehicle-name", own)
    assert d.vehicle == own
    assert prefix_source(d, args.vehicle_name) == f"{cfg}: vehicle"


def test_on_a_lab_machine_a_prefix_of_its_own_names_the_option(tmp_path):
    d, args, _ = _loaded(tmp_path, 'vehicle = "pirajuba"', "--vehicle-name", "bench-7")
    assert d.vehicle == "bench-7"
    assert prefix_source(d, args.vehicle_name) == "--vehicle-name"
    d, args, cfg = _loaded(tmp_path, 'vehicle = "pirajuba"')
    assert prefix_source(d, args.vehicle_name) == f"{cfg}: vehicle"


# --- across processes -------------------------------------------------------------
START = r"from t=([0-9.]+) s \(asked for t={at}, already past\)"


@pytest.mark.integration
def test_a_past_start_and_a_cut_short_end_are_said_by_hil_fault_and_the_operator(spawn, mesh):
    """Real processes: the words travel hil fault / the interactive base -> bus -> simulator ->
    its config -> hil fault / base, which print them.  (Here, not in tests/integration: a
    module of the same name there would collide with this one under pytest's default
    import mode.)"""
    from protocols import topics

    with simulator_beside(spawn, mesh, "--duration", "120", others=("base",)) as (m, sim, node):
        state = node.subscribe(topics.STATE, maxlen=1000)
        assert wait_until(lambda: any(s["t"] > 3.0 for s in state.drain()), 30), sim.log()[-2000:]

        r = subprocess.run([sys.executable, "-m", "services.cli", "fault", "gps", "dropout", "at=2", "duration=200",
                            "--timeout", "10", "--connect", m.endpoint("simulator")],
                           cwd=str(ROOT), capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        hit = re.search(r"hil fault: applied: dropout on gps " + START.format(at=2) +
                        r" for ([0-9.]+) s, ends at t=202 s, cut short by the run's end at t=120 s$",
                        r.stdout.strip())
        assert hit, r.stdout
        t_from = float(hit.group(1))
        assert t_from > 3.0 and float(hit.group(2)) == pytest.approx(202 - t_from, abs=1e-3)
        e = node.query_config("simulator")["fault_log"][-1]
        assert e["t"] == pytest.approx(t_from) and "asked for t=2, already past" in e["fault"], e
        assert "fault command applied: dropout on gps from t=" in sim.log()

        base = spawn(role_argv("base", "--no-status"), env=m.env("base"), stdin=subprocess.PIPE)
        assert node.wait_for(["base"], 60), base.log()[-3000:]
        base.stdin.write(b"fault compass stick at=1\n")
        base.stdin.flush()
        assert wait_until(lambda: "the simulator applied 'fault compass stick at=1'" in base.log(), 20), \
            base.log()[-3000:]
        base.stdin.write(b"quit\n")
        base.stdin.close()
        assert base.wait(timeout=20) == 0, base.log()[-3000:]
        hit = re.search(r"the simulator applied 'fault compass stick at=1': stick on compass " + START.format(at=1)
                        + r"\n", base.log())
        assert hit and float(hit.group(1)) > t_from, base.log()[-3000:]
        assert sim.poll() is None


def test_the_prefix_warning_names_where_the_vehicle_file_came_from(tmp_path):
    """A lab machine's own --vehicle-file is named as such (before: '<deploy>: vehicle_file')."""
    from services.simulator.role import vehicle_source
    d, args, cfg = _loaded(tmp_path, 'vehicle = "pirajuba"', "--vehicle-file", "remus.toml")
    assert vehicle_source(None, None, args.vehicle_file, d) == "--vehicle-file remus.toml"
    assert vehicle_source("dive.toml", "remus.toml", args.vehicle_file, d) == "dive.toml: vehicle = 'remus.toml'"
    d, args, cfg = _loaded(tmp_path, 'vehicle = "pirajuba"')
    assert vehicle_source(None, None, args.vehicle_file, d) == f"{cfg}: vehicle_file"


def test_a_scenario_fault_the_runs_end_cuts_short_is_said():
    from services.simulator.faults import FaultInjector
    from services.simulator.role import cut_short_notes
    fi = FaultInjector.from_config([{"t_s": 1.0, "duration_s": 10.0, "target": "gps", "kind": "dropout"},
                                    {"t_s": 1.0, "duration_s": 1.0, "target": "dvl", "kind": "dropout"},
                                    {"t_s": 2.0, "target": "depth", "kind": "stick"}])
    notes = cut_short_notes(fi.faults, {"k_end": 300, "dt": 0.01})
    assert notes == ["scenario faults[0]: dropout on gps from t=1 s for 10 s, ends at t=11 s, "
                     "cut short by the run's end at t=3 s"]
    assert cut_short_notes(fi.faults, {"duration": None}) == []      # no set end: nothing to say
