"""What the controller_proxy did with the operator's commands, for the operator to see.

The base re-sends its plan until the proxy reports having every command
(``operator_commands`` in the proxy's config queryable).  A command the proxy
refuses (outside the vehicle's envelope, a mode or value the wire cannot carry)
is never taken, so without word of the refusal the base could only time out.
The ledger keeps the refusals too: ``operator_refused`` (how many distinct
commands) and ``operator_refusals``, the newest few with their ``t``, their
fields and why, which the base matches against the commands it sent; and
``operator_seq``, the newest command's seq, so that the base counts an
acknowledgement only once the proxy has read what it just sent.  A command
whose seq went back starts a new operator session (a base restarted against a
proxy that stayed up): the old session's commands are forgotten; a command the
proxy refuses never starts one (it is refused whole, changing nothing).
"""
from __future__ import annotations

import hashlib
from typing import Mapping

KEEP = 10            # refusals listed in the config (the newest)
MAX_IDENTS = 10000   # a flood of distinct commands cannot grow the sets without bound
MAX_TEXT = 64        # characters of a command's string kept as it is (a mode is a word)
MAX_WHY = 500        # characters of a refusal's reason kept


def _kept(v):
    """A value as the ledger keeps it: a string longer than MAX_TEXT (anybody can put one on
    the bus; no base sends one) as its start, its length and a digest of it, so that the
    ledger, and the proxy's config that lists it, stay small and two such strings stay apart."""
    if isinstance(v, str) and len(v) > MAX_TEXT:
        digest = hashlib.blake2b(v.encode(errors="surrogateescape"), digest_size=8).hexdigest()
        return f"{v[:20]}...({len(v)} characters, blake2b {digest})"
    return v


def ident(c: Mapping) -> tuple:
    """A command's identity: every field but its sequence number (the base re-sends)."""
    return tuple(sorted((k, _kept(v)) for k, v in c.items() if k != "seq"))


def command_fields(c: Mapping) -> dict:
    """The fields of a command as the ledger lists it (no header)."""
    return {k: _kept(v) for k, v in c.items() if k not in ("seq", "t")}


class OperatorLedger:
    """Operator commands seen once each: taken or refused (with the reason)."""

    def __init__(self):
        self._taken: set = set()
        self._refused: set = set()
        self.taken = 0
        self.refused = 0
        self.refusals: list[dict] = []
        self.last_seq: int | None = None    # the newest command's seq (the operator's publisher)
        self._session_seq: int | None = None   # the newest seq of a command that could be taken

    def new_session(self, c: Mapping, valid: bool = True) -> bool:
        """True when command `c` comes from a new operator session: its seq went back (or repeated)
        (a base restarted, whose publisher counts from 0 again).  The ledger then
        forgets the old session's commands, so that the new plan is taken and
        acknowledged, not mistaken for the old one re-sent; the caller drops the old
        session's pending and active commands.  Every command counts as read
        (``operator_seq``), but only one that would be taken (``valid``) can start a
        session: a refused command changes nothing, not even which session is on."""
        seq = c.get("seq")
        if not isinstance(seq, int):
            return False
        self.last_seq = seq
        if not valid:
            return False
        back = self._session_seq is not None and seq <= self._session_seq   # (one publisher never repeats a seq)
        self._session_seq = seq
        if back:
            self._taken.clear()
            self._refused.clear()
            self.taken = self.refused = 0
            self.refusals.clear()
        return back

    def known(self, c: Mapping) -> bool:
        """Seen before (a re-sent plan): neither taken nor refused again."""
        i = ident(c)
        return i in self._taken or i in self._refused

    def take(self, c: Mapping) -> None:
        if len(self._taken) >= MAX_IDENTS:
            self._taken.clear()
        self._taken.add(ident(c))
        self.taken += 1

    def refuse(self, c: Mapping, why: str) -> None:
        if len(self._refused) >= MAX_IDENTS:
            self._refused.clear()
        self._refused.add(ident(c))
        self.refused += 1
        if len(why) > MAX_WHY:            # (a reason that quotes a forged value at length)
            why = f"{why[:MAX_WHY]}... ({len(why)} characters)"
        self.refusals.append({"t": c.get("t"), "command": command_fields(c), "why": why})
        del self.refusals[:-KEEP]

    def config(self) -> dict:
        """The entries of the proxy's config queryable."""
        return {"operator_commands": self.taken, "operator_refused": self.refused,
                "operator_refusals": list(self.refusals), "operator_seq": self.last_seq}


def refusal_of(cfg: Mapping | None, t: float, fields: Mapping) -> str | None:
    """The reason the proxy (config `cfg`) gives for refusing the command (t, fields), or None."""
    for r in (cfg or {}).get("operator_refusals") or ():
        if not isinstance(r, Mapping):
            continue
        try:
            same_t = abs(float(r.get("t")) - float(t)) <= 1e-9
        except (TypeError, ValueError):
            continue
        if same_t and r.get("command") == dict(fields):
            return str(r.get("why"))
    return None
