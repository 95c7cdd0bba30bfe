"""Run files of `hil up` (services/runtime/runs.py): what a tool joins."""
import json
import subprocess
import sys

from services.runtime import runs


def test_a_tool_joins_the_newest_live_run_and_stale_files_go(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(runs.ENV_RUNS, str(tmp_path))
    monkeypatch.setattr(runs, "_told", False)
    assert runs.live_runs() == [] and runs.attach_endpoints("topic-1") is None
    mine = runs.publish(["tcp/127.0.0.1:17001"], "pirajuba", "/tmp/run-a")
    assert mine == tmp_path / f"up-{runs.os.getpid()}.json"
    # a run whose supervisor is gone (a pid that just exited) and a broken file
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"up-{dead.pid}.json"
    stale.write_text(json.dumps({"pid": dead.pid, "started": 9e12, "endpoints": ["tcp/127.0.0.1:1"]}))
    (tmp_path / "up-1.json").write_text("{not json")
    assert [r["run_dir"] for r in runs.live_runs()] == ["/tmp/run-a"]
    assert not stale.exists()
    # two live runs (the other one: this test's parent process stands in for it): the newest wins
    other = tmp_path / "up-other.json"
    import os
    other.write_text(json.dumps({"pid": os.getppid(), "started": 1.0, "vehicle": "v2", "run_dir": "/tmp/run-b",
                                 "endpoints": ["tcp/127.0.0.1:17002"]}))
    assert [r["run_dir"] for r in runs.live_runs()] == ["/tmp/run-b", "/tmp/run-a"]
    assert runs.attach_endpoints("topic-1") == ["tcp/127.0.0.1:17001"]
    err = capsys.readouterr().err
    assert f"connects to the hil up run of pid {os.getpid()} (the newest of 2" in err and "/tmp/run-a" in err
    runs.withdraw(mine)
    assert not mine.exists() and runs.attach_endpoints("topic-1") == ["tcp/127.0.0.1:17002"]
