"""Forged operator commands with huge strings cannot bloat the proxy's ledger (and so its
config, which its loop serialises): long strings are kept as their start, length and a
digest, and a refusal's reason is cut."""
import json

from protocols.topics import COMMAND
from services.controller_proxy.operator import OperatorLedger
from services.controller_proxy.reference import Setpoints
from services.runtime.probe import blank


def _forged(ch: str) -> dict:
    c = {**blank(COMMAND), "t": 1.0, "seq": 3}
    c["mode"] = ch * 5_000_000
    return c


def test_huge_forged_commands_leave_a_small_ledger_and_stay_apart():
    ledger = OperatorLedger()
    for ch in "WX":
        c = _forged(ch)
        try:
            Setpoints.from_command(c)
        except ValueError as e:
            why = str(e)
        assert len(why) < 200, why[:300]                 # the reason quotes the value's start only
        assert not ledger.known(c)
        ledger.refuse(c, why + "!" * 10_000)             # (a reason that quotes at length is cut too)
        assert ledger.known(c)
    assert ledger.refused == 2                           # two different strings, two commands
    text = json.dumps(ledger.config())
    assert len(text) < 5000, len(text)
    assert "5000000 characters" in text


def test_a_short_command_is_listed_as_it_is():
    ledger = OperatorLedger()
    c = {**blank(COMMAND), "t": 2.0, "seq": 1, "mode": "hover"}
    ledger.refuse(c, "command: mode 'hover' is not one of ('idle', 'auto', 'manual')")
    assert ledger.config()["operator_refusals"][0]["command"]["mode"] == "hover"
