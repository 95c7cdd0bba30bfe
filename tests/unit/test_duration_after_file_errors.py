"""`--duration` is checked against a scenario file once the file's own errors are reported:
a typo in [environment] must not hide behind "needs --duration 40", in hil up as in hil run base."""
from __future__ import annotations

import pytest

T2 = """duration = 85.0
[environment.current]
speed_ms = 0.3
[[commands]]
t = 0.0
mode = "auto"
depth = 5.0
heading_deg = 0.0
speed = 1.0
[[commands]]
t = 40.0
heading_deg = 90.0
"""
TYPO = "environment.current: unknown field(s) ['speed_ms']"


def base_args() -> list[str]:
    """Were the base to get past its checks, its session on a free port, giving up at once
    (never the well-known ports of hil run roles)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return ["--listen", f"tcp/127.0.0.1:{port}", "--alive-timeout", "0.2"]


@pytest.fixture(autouse=True)
def _root_logging():
    """The roles' setup_logging replaces the root handlers (with one on this test's stderr)."""
    import logging

    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


@pytest.fixture
def t2(tmp_path, monkeypatch):
    monkeypatch.setenv("HIL_RUNS_DIR", str(tmp_path / "runs"))
    p = tmp_path / "t2.toml"
    p.write_text(T2)
    return p


def test_hil_up_names_the_typo_not_the_duration(t2, capsys):
    from services.cli import main

    assert main(["up", "--scenario", str(t2), "--duration", "1", "--headless"]) == 2
    err = capsys.readouterr().err
    assert TYPO in err and str(t2) in err, err
    assert "--duration" not in err, err


def test_hil_run_base_names_the_typo_not_the_duration(t2, capsys):
    from services.base.role import main

    assert main(["--scenario", str(t2), "--duration", "1", *base_args()]) == 2     # (before any Zenoh session)
    err = capsys.readouterr().err
    assert TYPO in err and "--duration" not in err, err


def test_hil_run_base_names_the_typo_without_duration_too(t2, capsys):
    from services.base.role import main

    assert main(["--scenario", str(t2), *base_args()]) == 2
    assert TYPO in capsys.readouterr().err


def test_a_file_without_errors_still_gets_the_duration_it_needs(t2, capsys):
    from services.base.role import main
    from services.cli import main as hil

    t2.write_text(T2.replace("speed_ms", "speed_m_s"))
    need = "commands[1].t = 40: after the end of the run (duration = 1 s); this scenario needs --duration 40 or more"
    assert hil(["up", "--scenario", str(t2), "--duration", "1", "--headless"]) == 2
    assert need in capsys.readouterr().err
    assert main(["--scenario", str(t2), "--duration", "1", *base_args()]) == 2
    assert need in capsys.readouterr().err


def test_check_tables_reports_sensor_and_fault_errors_with_the_file(tmp_path):
    from services.base.scenario import ScenarioError, check_tables, parse_scenario

    sc = parse_scenario({"duration": 10.0, "faults": [{"t_s": 1.0, "target": "gps", "kind": "dropout",
                                                       "durationn_s": 2.0}]}, "f.toml")
    with pytest.raises(ScenarioError, match=r"f\.toml: .*unknown field\(s\) \['durationn_s'\]"):
        check_tables(sc)
    check_tables(parse_scenario({"duration": 10.0}, "ok.toml"))
