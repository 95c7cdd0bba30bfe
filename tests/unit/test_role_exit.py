"""A role that dies of an uncaught exception exits with EXIT_INTERNAL (70), its traceback
on stderr — never 1, which for the base means "a criterion failed"."""
from __future__ import annotations

import pytest

from services.base.common import EXIT_INTERNAL, call_role


def test_a_crash_is_exit_70_with_its_traceback(capsys):
    def main(argv):
        raise KeyError(argv[0])
    assert call_role(main, "base", ["x"]) == EXIT_INTERNAL == 70
    err = capsys.readouterr().err
    assert " base error: internal error (a bug in the base role; exit 70):" in err
    assert "Traceback" in err and "KeyError: 'x'" in err


def test_a_verdict_and_an_interrupt_pass_through():
    assert call_role(lambda: 1, "base") == 1
    assert call_role(lambda: None, "base") == 0
    with pytest.raises(KeyboardInterrupt):
        call_role(lambda: (_ for _ in ()).throw(KeyboardInterrupt), "base")
    with pytest.raises(SystemExit):
        call_role(lambda: (_ for _ in ()).throw(SystemExit(3)), "base")
