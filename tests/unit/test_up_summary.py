"""hil up's closing summary (services/base/supervisor.py): where it points a person."""
from services.base.supervisor import Supervisor


class _Quiet:
    quiet = False


def test_the_summary_points_missed_samples_to_the_health_and_rejections_to_the_log(capsys):
    """Samples missed by seq are counted, not logged: 'see the role's log' led nowhere."""
    rep = {"ok": True, "exit": 0, "wall_time": 1.0, "clock": "realtime", "roles": {},
           "samples_missed": {"recorder": 3, "interface": 2}, "samples_rejected": {"base": 1}}
    Supervisor.summary(_Quiet(), rep)
    err = capsys.readouterr().err
    missed = next(ln for ln in err.splitlines() if "missed by seq" in ln)
    assert "5 samples missed by seq (interface 2, recorder 3;" in missed
    assert "roles.ROLE.health.gaps" in missed and "`hil recording info`" in missed and "log" not in missed
    rejected = next(ln for ln in err.splitlines() if "rejected" in ln)
    assert "the role's log names each" in rejected
