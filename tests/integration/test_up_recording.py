"""`hil up` loses no data without saying so: the recorder is up before any other
role and stops after them all, so every role's first and last samples are in
the file; the recording says how the run was made; and a role that cannot
finish its output (here the dashboard's .rrd on a full disk) fails the run."""
from __future__ import annotations

import json
import os
import re
import resource
import signal
import subprocess
import sys

import msgpack
import pytest

from tests.integration.conftest import SHORT_DIVE, user_env
from tests.conftest import end_tree, run

pytestmark = pytest.mark.integration

ROLES = ("simulator", "controller_proxy", "platform", "interface", "base")


def _up(tmp_path, *args, limit=None, timeout=120):
    def pre():
        if limit:
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return run([sys.executable, "-m", "services.cli", "up", "--headless", *args], timeout,
               cwd=str(tmp_path), env=user_env(tmp_path), preexec_fn=pre)


def test_the_recording_holds_every_roles_first_and_last_samples(tmp_path):
    from mcap.reader import make_reader

    (tmp_path / "dive.toml").write_text(SHORT_DIVE.format(duration=6.0))
    r = _up(tmp_path, "--clock", "lockstep", "--scenario", "dive.toml", "--record", "rec", "--report", "r.json",
            "--run-dir", "rd")
    assert r.returncode == 0, r.stderr[-3000:]
    rep = json.loads((tmp_path / "r.json").read_text())
    # the summary's timing line: Eq. (10) as a budget in lockstep (busy share for an event-driven
    # loop) and, beside it, the process's CPU over the run (its health windows, by length)
    line = next(ln for ln in r.stderr.splitlines() if ln.strip().startswith("simulator ") and "TET p99" in ln)
    assert re.search(r"TET p99 [0-9.]+ ms \(last \d+ steps; run max [0-9.]+ ms\), budget share [0-9.]+ % "
                     r"\(Eq\. \(10\) of the simulated step, not the machine's load\), steps over the budget \d+, "
                     r"process CPU [0-9.]+ % over the run", line), line
    assert " busy " in next(ln for ln in r.stderr.splitlines() if ln.strip().startswith("base ") and "TET" in ln)
    assert 0.0 < rep["roles"]["simulator"]["proc_cpu_run"] < 2.0, rep["roles"]["simulator"]
    (f,) = (tmp_path / "rec").glob("*.mcap")
    seqs: dict[str, list[int]] = {}
    n_bus = 0
    with open(f, "rb") as fh:
        reader = make_reader(fh)
        for _, ch, msg in reader.iter_messages():
            if ch.topic.startswith("hil/"):
                n_bus += 1
                seqs.setdefault(ch.topic, []).append(msgpack.unpackb(msg.data)["seq"])
        md = {m.name: m.metadata for m in reader.iter_metadata()}["hil"]
        attached = {a.name: a.data for a in reader.iter_attachments()}
    for role in ROLES:
        s = seqs[f"hil/pirajuba/{role}/health"]
        assert s[0] == 0 and s == list(range(len(s))), (role, s[:5])           # from the first, none missing
        assert s[-1] == rep["roles"][role]["health"]["seq"], (role, s[-1])     # to the closing one
    assert seqs["hil/pirajuba/simulator/state"][0] == 0
    # in lockstep the platform blocks rather than drops: every pose, from the first
    assert rep["roles"]["platform"]["config"]["clock"] == "lockstep"
    s = seqs["hil/pirajuba/platform/pose"]
    assert s[0] == 0 and s == list(range(len(s))) and len(s) > 100, s[:5]
    # the recorder's closing counters reached the report: everything it took in is in the file
    assert rep["roles"]["recorder"]["health"]["samples_in"] == n_bus
    assert rep["samples_missed"] == {} and rep["roles"]["recorder"]["exit_code"] == 0
    # how the run was made, from the file alone
    assert (md["clock"], float(md["rate"])) == ("lockstep", 100.0), md
    assert attached["dive.toml"] == (tmp_path / "dive.toml").read_bytes()
    assert "pirajuba.toml" in attached


def test_a_dashboard_that_cannot_write_its_recording_fails_the_run(tmp_path):
    """The files this run may write are limited to 1.5 MB (RLIMIT_FSIZE): the .rrd of
    60 s of dashboard is larger, so the interface cannot finish it.  Before, the run
    said OK with exit 0."""
    (tmp_path / "dive.toml").write_text(SHORT_DIVE.format(duration=60.0))
    r = _up(tmp_path, "--clock", "lockstep", "--scenario", "dive.toml", "--report", "r.json", "--run-dir", "rd",
            limit=1_500_000)
    assert r.returncode == 3, r.stderr[-3000:]
    assert "FAILED (exit 3)" in r.stderr
    assert ("role interface failed as it stopped" in r.stderr or "role interface died" in r.stderr), r.stderr[-3000:]
    rep = json.loads((tmp_path / "r.json").read_text())
    assert not rep["ok"] and rep["roles"]["interface"]["died"] and rep["roles"]["interface"]["exit_code"] != 0


@pytest.mark.parametrize("after", [0.8, 1.6])
def test_ctrl_c_while_the_roles_start_is_an_interruption_not_a_failure(tmp_path, after):
    """SIGINT while roles are still importing: they are ended by the supervisor's
    SIGTERM before their handlers exist; that is the user's stop (exit 130), not a
    role that failed as it stopped (exit 3)."""
    import time

    p = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--headless", "--clock", "lockstep",
                          "--run-dir", "rd"], cwd=str(tmp_path), env=user_env(tmp_path),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(after)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        end_tree(p)
    assert p.returncode == 130, err[-3000:]
    assert "failed as it stopped" not in err, err[-3000:]


def test_a_recorder_killed_mid_run_is_named_with_how_to_recover_its_file(tmp_path):
    from tests.integration.conftest import descendants, wait_until

    (tmp_path / "dive.toml").write_text(SHORT_DIVE.format(duration=60.0))
    p = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--headless", "--scenario", "dive.toml",
                          "--record", "rec", "--run-dir", "rd"], cwd=str(tmp_path), env=user_env(tmp_path),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        base_log = tmp_path / "rd" / "base.log"                  # the run is under way
        assert wait_until(lambda: base_log.exists() and "plan delivered" in base_log.read_text(), 90), "no run"
        (rec,) = [e[0] for e in descendants(p.pid) if "services.recorder" in e[5] and e[4] != "Z"]
        os.kill(rec, signal.SIGKILL)
        _, err = p.communicate(timeout=60)
    finally:
        end_tree(p)
    assert p.returncode == 3, err[-3000:]
    assert "role recorder died (exit code -9)" in err
    assert f"its recording in {tmp_path / 'rec'} may be unfinished (no footer): `hil recording recover FILE`" in err


def test_a_recorder_killed_after_ctrl_c_is_not_reported_alive(tmp_path):
    """Ctrl-C with the recorder stalled (SIGSTOP stands in for a hung disk): the
    supervisor SIGKILLs it after stop_grace and its file lacks its last seconds and
    its footer. That is said, with how to recover the file, and the report does not
    call the recorder alive (before: 'recorder alive', died false, no word)."""
    from services.base.deploy import DEFAULT_CONFIG
    from tests.integration.conftest import descendants, wait_until

    cfg = tmp_path / "local.toml"
    text = DEFAULT_CONFIG.read_text()
    assert "stop_grace = 3.0" in text
    cfg.write_text(text.replace("stop_grace = 3.0", "stop_grace = 1.0"))
    (tmp_path / "dive.toml").write_text(SHORT_DIVE.format(duration=60.0))
    p = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--headless", "--config", str(cfg),
                          "--scenario", "dive.toml", "--record", "rec", "--run-dir", "rd", "--report", "r.json"],
                         cwd=str(tmp_path), env=user_env(tmp_path), stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, text=True)
    rec = None
    try:
        base_log = tmp_path / "rd" / "base.log"                  # the run is under way
        assert wait_until(lambda: base_log.exists() and "plan delivered" in base_log.read_text(), 90), "no run"
        (rec,) = [e[0] for e in descendants(p.pid) if "services.recorder" in e[5] and e[4] != "Z"]
        os.kill(rec, signal.SIGSTOP)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if rec is not None:
            try:
                os.kill(rec, signal.SIGCONT)      # (killed by then; if not, let it end)
            except ProcessLookupError:
                pass
        end_tree(p)
    assert p.returncode == 130, err[-3000:]
    assert "role recorder was ended by SIGKILL (SIGKILL: not stopped 1 s after SIGTERM) as the run was stopped" in err
    assert f"its recording in {tmp_path / 'rec'} may be unfinished (no footer): `hil recording recover FILE`" in err
    r = json.loads((tmp_path / "r.json").read_text())["roles"]["recorder"]
    assert r["alive"] is False and r["died"] is True and r["exit_code"] == -9, r
