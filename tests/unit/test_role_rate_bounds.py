"""A role started on its own (hil run) takes the step rate hil up and deploy files take:
--rate 0 is refused, not replaced by the config's rate; a rate past MAX_RATE is refused."""
import sys

import pytest

from services.base.deploy import MAX_RATE, rate_error
from tests.conftest import free_port, run


@pytest.mark.parametrize("role", ["simulator", "controller_proxy"])
@pytest.mark.parametrize("rate", ["0", "-5", "1e9"])
def test_a_role_refuses_a_rate_out_of_bounds(role, rate, tmp_path):
    p = run([sys.executable, "-m", f"services.{role}", "--rate", rate,
             "--listen", f"tcp/127.0.0.1:{free_port()}"], timeout=60, cwd=str(tmp_path))
    assert p.returncode == 2, p.stderr[-2000:]
    assert f"--rate {float(rate)!r}: expected a number of Hz in (0, {MAX_RATE:g}]" in p.stderr
    assert "Traceback" not in p.stderr


def test_the_bound_is_the_deploy_files():
    assert rate_error(MAX_RATE) is None and rate_error(100.0) is None
    assert rate_error(MAX_RATE * 1.001) and rate_error(float("nan")) and rate_error(True)
