"""[platform] rate: a pose goes out on a simulated state, so the platform can send at most one
per step; a rate above the step rate is refused naming that bound (it ran at 100 Hz when 5000
was asked), and one below it is kept on average."""
from __future__ import annotations

import pytest

from services.base.deploy import parse_deploy
from services.platform.role import PoseSchedule, settings


def deploy(platform_rate=None, clock_rate=None):
    data = {}
    if clock_rate is not None:
        data["clock"] = {"rate": clock_rate}
    if platform_rate is not None:
        data["platform"] = {"rate": platform_rate}
    return parse_deploy(data, "d.toml")


def test_a_rate_above_the_clock_is_refused_naming_the_bound():
    with pytest.raises(ValueError, match=r"d\.toml: platform\.rate = 5000 Hz: above the simulator's step rate "
                                         r"\(d\.toml: clock\.rate = 100 Hz\).*give a rate <= 100 Hz"):
        settings(deploy(5000.0))
    with pytest.raises(ValueError, match=r"clock\.rate = 20 Hz"):
        settings(deploy(50.0, 20.0))


def test_a_rate_up_to_the_clock_is_kept():
    assert settings(deploy(100.0))[2] == 100.0
    assert settings(deploy())[2] == 50.0
    assert settings(deploy(5000.0, 5000.0))[2] == 5000.0


def test_the_command_line_rate_is_bounded_too():
    with pytest.raises(ValueError, match=r"--rate 300: above the simulator's step rate \(d\.toml: clock\.rate = 100 Hz\)"):
        settings(deploy(), rate_arg=300.0)
    with pytest.raises(ValueError, match=r"--rate 300: above the simulator's step rate \(the run's --rate = 200 Hz\)"):
        settings(deploy(), rate_arg=300.0, clock_rate=200.0)


def test_a_run_s_own_step_rate_bounds_it():
    """hil up --rate R: the file's rate, fine for its own clock, is R when above it (said);
    one above the run's rate and the file's clock too is refused."""
    notes: list[str] = []
    assert settings(deploy(50.0), clock_rate=20.0, notes=notes)[2] == 20.0
    assert len(notes) == 1 and "platform.rate = 50 Hz is above this run's step rate (20 Hz, --rate)" in notes[0]
    assert settings(deploy(150.0), clock_rate=200.0)[2] == 150.0     # a faster run honours it
    with pytest.raises(ValueError, match=r"platform\.rate = 5000 Hz: above the simulator's step rate "
                                         r"\(the run's --rate = 200 Hz\)"):
        settings(deploy(5000.0), clock_rate=200.0)


def test_hil_up_refuses_it_before_any_role_starts(tmp_path, capsys, monkeypatch):
    import logging

    from services.base.deploy import DEFAULT_CONFIG
    from services.cli import main

    monkeypatch.setenv("HIL_RUNS_DIR", str(tmp_path / "runs"))
    text = DEFAULT_CONFIG.read_text()
    assert "\nrate = 50.0 " in text
    cfg = tmp_path / "d5000.toml"
    cfg.write_text(text.replace("\nrate = 50.0 ", "\nrate = 5000.0 "))
    root = logging.getLogger()
    handlers = root.handlers[:]
    try:
        assert main(["up", "--config", str(cfg), "--headless", "--run-dir", str(tmp_path / "run")]) == 2
    finally:
        root.handlers[:] = handlers
    err = capsys.readouterr().err
    assert "platform.rate = 5000 Hz: above the simulator's step rate" in err and "clock.rate = 100 Hz" in err, err


def test_the_platform_role_refuses_it_before_its_session(tmp_path, capsys):
    import logging

    from services.base.deploy import DEFAULT_CONFIG
    from services.platform.role import main

    cfg = tmp_path / "d5000.toml"
    cfg.write_text(DEFAULT_CONFIG.read_text().replace("\nrate = 50.0 ", "\nrate = 5000.0 "))
    root = logging.getLogger()
    handlers = root.handlers[:]
    try:
        assert main(["--config", str(cfg)]) == 2
        assert main(["--config", str(DEFAULT_CONFIG), "--clock-rate", "0"]) == 2
    finally:
        root.handlers[:] = handlers
    err = capsys.readouterr().err
    assert "platform.rate = 5000 Hz: above the simulator's step rate" in err
    assert "--clock-rate 0.0: expected a positive number of Hz" in err


def count(rate, step_rate=100.0, seconds=10.0):
    sched = PoseSchedule(rate)
    n = int(round(seconds * step_rate))
    return sum(sched.due(k / step_rate) for k in range(n))


@pytest.mark.parametrize("rate", [100.0, 50.0, 30.0, 33.0, 7.0, 1.0])
def test_a_rate_below_the_step_rate_is_kept_on_average(rate):
    assert count(rate) == pytest.approx(rate * 10.0, abs=1)     # (30 Hz was 25: every 4th step)


def test_after_a_gap_or_a_reset_it_starts_from_the_state_that_came():
    s = PoseSchedule(10.0)
    assert s.due(0.0) and not s.due(0.05) and s.due(0.1)
    assert s.due(5.0) and not s.due(5.01) and s.due(5.1)        # a gap: no burst to catch up
    s.reset()
    assert s.due(1.0) and not s.due(1.05)
