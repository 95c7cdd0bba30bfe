"""The interface role's command line: bad input is refused with a message
that names it, before any session or viewer is opened."""
from __future__ import annotations

import logging

import pytest

from services.interface import role


@pytest.fixture
def run(capsys):
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level

    def go(argv):
        rc = role.main(argv)          # the role logs to stderr (services.base.common.setup_logging)
        return rc, capsys.readouterr().err
    try:
        yield go
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)


@pytest.mark.parametrize("argv,needle", [
    (["--rate", "-5"], "--rate = -5.0"),
    (["--rate", "0"], "--rate = 0.0: expected a rate > 0 Hz"),
    (["--plot-rate", "nan"], "--plot-rate = nan"),
    (["--window", "-1"], "--window = -1.0"),
])
def test_bad_display_settings(run, argv, needle):
    rc, msg = run(argv)
    assert rc == role.EXIT_CONFIG
    assert needle in msg


def test_bad_vehicle_file(run, tmp_path):
    bad = tmp_path / "v.toml"
    bad.write_text("[vehicle]\nname = 'x'\n[hull]\nnose_length = 'long'\n")
    rc, msg = run(["--vehicle-file", str(bad)])
    assert rc == role.EXIT_CONFIG
    assert "vehicle geometry" in msg and str(bad) in msg


def test_missing_vehicle_file(run, tmp_path):
    rc, msg = run(["--vehicle-file", str(tmp_path / "nope.toml")])
    assert rc == role.EXIT_CONFIG
    assert "nope.toml" in msg


def test_settings_from_the_config_table():
    class A:
        rate = None
        plot_rate = 5.0
        max_rate = None
        window = None

    st = role._settings(A(), {"rate": 30, "window": 0})
    assert st == {"rate": 30.0, "plot_rate": 5.0, "max_rate": 50.0, "window": 0.0}
    with pytest.raises(ValueError, match=r"\[interface\] rate = 'fast'"):
        role._settings(A(), {"rate": "fast"})


def test_no_display_is_reported_not_fatal(monkeypatch):
    monkeypatch.setattr(role.sys, "platform", "linux")
    for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(k, raising=False)
    proc, why = role.spawn_viewer(1)
    assert proc is None and "no display" in why


def test_ports_taken():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        said = []
        with pytest.raises(ValueError, match=f"gRPC port {busy}: cannot listen"):
            role.pick_port(busy, 9876, "127.0.0.1", "gRPC port", said.append)
        # the default taken: another port, and it says so
        p = role.pick_port(None, busy, "127.0.0.1", "gRPC port", said.append)
        assert p != busy and 0 < p < 65536
        assert said == [f"gRPC port {busy} is taken; using {p}"]


def test_explicit_busy_port_is_a_config_error(run):
    import socket

    with socket.socket() as s:
        s.bind(("0.0.0.0", 0))
        s.listen()
        busy = s.getsockname()[1]
        rc, msg = run(["--web", "--grpc-port", str(busy)])
    assert rc == role.EXIT_CONFIG
    assert f"gRPC port {busy}: cannot listen" in msg


def test_the_drawing_line_says_what_is_true_in_each_mode():
    """Before, --save alone (hil up --headless) said 'drawing hil/pirajuba/... at 1 Hz (plots 1 Hz)':
    that is the flush rate; the .rrd holds up to 50 samples per second of simulation time."""
    st = {"rate": 25.0, "plot_rate": 10.0, "max_rate": 50.0, "window": 0.0}
    saved = role.drawing_line("pirajuba", st, 25, 25, save="run.rrd", live=False)
    assert saved == ("saving hil/pirajuba/... to run.rrd: at most 50 samples per second of simulation time "
                     "from each topic (health and operator commands: every one), written to the file every "
                     "1 s of wall time (no live viewer)")
    assert "1 Hz" not in saved
    live = role.drawing_line("pirajuba", st, 1, 2)
    assert live == ("drawing hil/pirajuba/... live at 25 Hz (plots 12.5 Hz) of wall time, at most 50 samples "
                    "per second of simulation time from each topic (health and operator commands: every one)")
    both = role.drawing_line("pirajuba", dict(st, max_rate=0.0), 1, 2, save="run.rrd")
    assert both.endswith("of wall time, every sample; saving the same to run.rrd")
