"""--vehicle-name is the bus's key prefix: a name Zenoh cannot take is refused in one line,
as the deploy file's vehicle is, not a Zenoh error quoting its Rust source."""
import sys

import pytest

from tests.conftest import free_port, run


@pytest.mark.parametrize("name", ["x/", "*", "", " pirajuba"])
def test_a_role_refuses_a_vehicle_name_no_key_takes(name, tmp_path):
    p = run([sys.executable, "-m", "services.simulator", "--vehicle-name", name,
             "--listen", f"tcp/127.0.0.1:{free_port()}"], timeout=60, cwd=str(tmp_path))
    assert p.returncode == 2, p.stderr[-2000:]
    assert f"--vehicle-name {name!r}: expected a vehicle name, the key prefix hil/NAME/..." in p.stderr, \
        p.stderr[-2000:]
    assert "Traceback" not in p.stderr and ".rs:" not in p.stderr
