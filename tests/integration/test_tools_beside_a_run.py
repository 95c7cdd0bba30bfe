"""Tools beside a run see what other tools put: a fault sent with ``hil fault`` is in the
``hil record`` recording made beside the same run, and ``hil topic echo`` prints it.

Real processes: a simulator stepping in realtime, its endpoint published as a ``hil up``
run's (services/runtime/runs.py), and the tools joining it with no wiring, as a person
types them.  A Zenoh peer does not relay samples between two others: each tool listens on
a port of its own and the roles' gossip links the tools (session.TOOL_LISTEN_LOCAL)."""
from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest

from services.recorder.reading import Recording
from tests.conftest import wait_until
from tests.integration.conftest import ROOT, recording_state, simulator_beside

pytestmark = pytest.mark.integration
FAULT_KEY = "hil/pirajuba/tools/fault"     # hil fault's own key (the base's: base/fault)


def test_a_fault_sent_beside_a_run_is_recorded_and_echoed_by_the_tools_beside_it(spawn, mesh, tmp_path, monkeypatch):
    from services.runtime import runs

    runs_dir = tmp_path / "runs"
    monkeypatch.setenv("HIL_RUNS_DIR", str(runs_dir))
    env = {"HIL_RUNS_DIR": str(runs_dir), "HIL_ZENOH": "", "ZENOH_CONFIG": ""}
    with simulator_beside(spawn, mesh) as (m, sim, _node):
        run_file = runs.publish([m.endpoint("simulator")], "pirajuba", str(tmp_path), None)
        try:
            out, stats = tmp_path / "beside.mcap", tmp_path / "stats.json"
            rec = spawn.python(["-m", "services.recorder", "--out", str(out), "--stats", str(stats)], env=env)
            echo = spawn.python(["-m", "services.cli", "topic", "echo", FAULT_KEY, "-n", "1", "--timeout", "60"],
                                env=env)

            assert wait_until(lambda: recording_state(stats), 60, interval=0.05), rec.log()[-2000:]
            assert wait_until(lambda: "echo" in echo.log() or "connects to" in echo.log(), 30), echo.log()[-2000:]
            r = subprocess.run([sys.executable, "-m", "services.cli", "fault", "gps", "dropout", "duration=1",
                                "--timeout", "20"], cwd=str(ROOT), capture_output=True, text=True, timeout=90,
                               env={**__import__("os").environ, **env})
            assert r.returncode == 0 and "applied" in r.stdout, (r.stdout, r.stderr)
            assert echo.wait(timeout=60) == 0, echo.log()[-2000:]
            assert "dropout" in echo.log() and "gps" in echo.log(), echo.log()[-2000:]

            def fault_recorded():
                try:
                    return json.loads(stats.read_text())["counts"].get(FAULT_KEY, 0) >= 1
                except (OSError, ValueError, KeyError):
                    return False
            assert wait_until(fault_recorded, 30, interval=0.05), stats.read_text()
            spawn.kill(rec, signal.SIGTERM)
            assert rec.wait(timeout=30) == 0, rec.log()[-2000:]
        finally:
            runs.withdraw(run_file)
    faults = [msg for msg in Recording(out).messages() if msg.topic == FAULT_KEY]
    assert len(faults) == 1, [msg.topic for msg in faults]
    # filed under the run's time when it was sent (the simulator stepping for a while), not t = 0
    assert faults[0].publish_time > 0.5e9, faults[0].publish_time
