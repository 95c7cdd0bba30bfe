"""hil topic helpers: readable samples, rate meter, bad options, echo's note when nothing came."""
import contextlib
import subprocess
import sys
import threading
import time

import pytest

from protocols import topics
from services.cli import main
from services.runtime.cli import RateMeter, format_sample, full_key
from services.runtime.node import Node
from tests.conftest import ROOT


def test_full_key():
    assert full_key("simulator/state", "pirajuba") == "hil/pirajuba/simulator/state"
    assert full_key("hil/x/**", "pirajuba") == "hil/x/**"


def test_format_sample_shows_degrees_for_angles():
    s = {"t": 1.0, "seq": 2, "heading": 0.5, "pitch": 0.0, "roll": -0.1, "valid": True}
    line = format_sample("hil/pirajuba/simulator/sensors/compass", s, topics.COMPASS)
    assert "heading=0.5(28.65°)" in line and "roll=-0.1(-5.73°)" in line
    assert "t=1(" not in line and "valid=True" in line


def test_rate_meter_rate_jitter_gaps():
    m = RateMeter()
    for i, seq in enumerate([0, 1, 2, 5, 6]):
        m.add("k", 0.1 * i, seq)
    r = m.report(0.5)["k"]
    assert r["n"] == 5 and r["rate_hz"] == pytest.approx(10.0)
    assert r["mean_dt"] == pytest.approx(0.1) and r["jitter_std"] == pytest.approx(0.0, abs=1e-12)
    assert r["gaps"] == 2
    m.add("k", 0.6, 7)   # next window: its first interval starts at the last arrival
    r2 = m.report(0.5)["k"]
    assert r2["n"] == 1 and r2["max_dt"] == pytest.approx(0.2) and r2["resets"] == 0
    m.add("k", 1.2, 0)   # the publisher started again: a reset, not a gap
    m.add("k", 1.3, 1)
    r3 = m.report(0.5)["k"]
    assert (r3["gaps"], r3["resets"]) == (2, 1)


@pytest.mark.parametrize("argv, words", [
    (["topic", "echo", "simulator/state", "--zenoh", "{oops"], ["--zenoh", "JSON"]),
    (["topic", "hz", "simulator/state", "--connect", "127.0.0.1:7447"], ["--connect", "127.0.0.1:7447"]),
    (["topic", "list", "--zenoh", "/no/such/file.json5"], ["/no/such/file.json5"]),
])
def test_bad_zenoh_options_exit_2_with_a_message(argv, words, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err


# -- bad numbers: argparse says which option and why, exit 2, before any bus is opened --------
@pytest.mark.parametrize("argv, words", [
    (["topic", "hz", "simulator/state", "--window", "-1"], ["--window", "-1", "must be > 0"]),
    (["topic", "hz", "simulator/state", "--window", "0"], ["--window", "0", "must be > 0"]),
    (["topic", "hz", "simulator/state", "--window", "fast"], ["--window", "'fast' is not a number"]),
    (["topic", "hz", "simulator/state", "--window", "inf"], ["--window", "finite"]),
    (["topic", "hz", "simulator/state", "--count", "-3"], ["--count", "must be >= 0"]),
    (["topic", "echo", "simulator/state", "--timeout", "-1"], ["--timeout", "must be >= 0"]),
    (["topic", "echo", "simulator/state", "--count", "2.5"], ["--count", "not an integer"]),
    (["topic", "list", "--seconds", "0"], ["--seconds", "must be > 0"]),
    (["topic", "config", "simulator", "--timeout", "-2"], ["--timeout", "must be > 0"]),
])
def test_bad_numbers_exit_2_naming_the_option(argv, words):
    # a process with a time limit: the old `--window 0` looped forever, `-1` was a traceback
    r = subprocess.run([sys.executable, "-m", "services.cli", *argv], capture_output=True, text=True, timeout=60,
                       cwd=ROOT)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and r.stdout == ""
    for w in words:
        assert w in r.stderr, (w, r.stderr)


# -- echo --timeout with nothing arriving: a note on stderr, exit 1 (real Zenoh) ----------------
def test_echo_timeout_on_an_empty_bus_says_so(mesh, capsys):
    m = mesh(["echo"])
    t0 = time.monotonic()
    assert main(["topic", "echo", "simulator/state", "--timeout", "1", *m.args("echo")]) == 1
    assert time.monotonic() - t0 < 10
    out, err = capsys.readouterr()
    assert out == ""
    assert "nothing arrived on hil/pirajuba/simulator/state within 1 s" in err
    assert "no role is alive" in err


def test_list_on_an_empty_bus_says_where_it_looked(mesh, capsys):
    m = mesh(["list", "simulator"])
    assert main(["topic", "list", "--seconds", "0.3", *m.args("list")]) == 0
    out, err = capsys.readouterr()
    assert "alive: (none)" in out
    assert "hil topic list: no role and no sample, " in err and m.endpoint("list") in err, err


@contextlib.contextmanager
def ticking_simulator(m):
    """A simulator node on mesh `m` putting its clock every 20 ms while the block runs."""
    stop = threading.Event()
    with Node("simulator", zenoh=m.options("simulator")) as sim:
        clock = sim.publisher(topics.CLOCK)

        def tick():
            k = 0
            while not stop.wait(0.02):
                clock.put({"k": k, "dt": 0.01, "mode": "realtime"}, 0.01 * k)
                k += 1
        th = threading.Thread(target=tick, daemon=True)
        th.start()
        try:
            yield sim
        finally:
            stop.set()
            th.join(5)


def test_echo_timeout_names_the_roles_alive_and_the_keys_seen(mesh, capsys):
    m = mesh(["echo", "simulator"])
    with ticking_simulator(m):
        rc = main(["topic", "echo", "simulator/states", "--timeout", "1.5", *m.args("echo")])   # a typo
    assert rc == 1
    out, err = capsys.readouterr()
    assert out == ""
    assert "nothing arrived on hil/pirajuba/simulator/states within 1.5 s" in err
    assert "roles alive: simulator" in err
    assert "keys seen meanwhile: hil/pirajuba/simulator/clock" in err


def test_echo_with_samples_prints_them_and_says_nothing_else(mesh, capsys):
    m = mesh(["echo", "simulator"])
    with ticking_simulator(m):
        rc = main(["topic", "echo", "simulator/clock", "--count", "3", "--timeout", "20", *m.args("echo")])
    assert rc == 0
    out, err = capsys.readouterr()
    assert len([ln for ln in out.splitlines() if ln.startswith("hil/pirajuba/simulator/clock ")]) == 3
    assert "nothing arrived" not in err
