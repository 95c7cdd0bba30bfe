"""Every command the interactive base suggests typing (its prompt, `hil up --interactive`'s
help, the base's docstring, the README) is one a fresh base takes as it stands: the first
command in a mode gives all its set-points, so 'manual rudder=5 rps=12' (elevator never
typed) must not be among them."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from services.base.common import OPERATOR_EXAMPLES
from services.base.faultcmd import parse_fault_words
from services.base.role import operator_keys, parse_operator_line, prompt
from services.controller_proxy.reference import MODES, Setpoints

ROOT = Path(__file__).resolve().parents[2]
SPECIAL = ("status", "quit", "exit")


def taken_by_a_fresh_base(line: str) -> None:
    """As the interactive loop takes `line` first thing: raises when it would refuse it."""
    words = line.split()
    if words[0] in ("fault", "clear"):
        parse_fault_words(words)
    elif line.strip() not in SPECIAL:
        parse_operator_line(line, Setpoints(), given=set())


def prompt_examples() -> list[str]:
    text = prompt()
    assert text.startswith("operator: type e.g. ")
    return re.findall(r"'([^']+)'", text)


def test_the_prompt_suggests_what_a_fresh_base_takes():
    examples = prompt_examples()
    assert examples == list(OPERATOR_EXAMPLES)
    assert any(x.startswith("manual ") for x in examples) and any(x.startswith("auto ") for x in examples)
    for line in examples:
        taken_by_a_fresh_base(line)


@pytest.mark.parametrize("line", OPERATOR_EXAMPLES)
def test_each_example_is_taken_from_fresh_set_points(line):
    taken_by_a_fresh_base(line)


def test_the_review_s_example_was_refused_and_is_no_longer_suggested():
    with pytest.raises(ValueError, match=r"elevator not typed yet"):
        parse_operator_line("manual rudder=5 rps=12", Setpoints(), given=set())
    assert "manual rudder=5 rps=12" not in prompt()


def _interactive_help() -> str:
    import argparse

    from services.base.cli import add_commands
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    add_commands(sub, argparse.ArgumentParser().add_subparsers())
    up = sub.choices["up"]
    (act,) = [a for a in up._actions if "--interactive" in a.option_strings]
    return act.help


def test_hil_up_interactive_help_suggests_only_taken_commands():
    h = _interactive_help()
    inner = re.search(r"\((.*)\)", h).group(1)
    lines = [x.strip() for x in inner.split(",")]
    assert "manual rudder=5 elevator=-2 rps=12" in lines
    for line in lines:
        taken_by_a_fresh_base(line)


def _set_point_commands(text: str) -> list[str]:
    """`auto ...` / `manual ...` commands quoted in a text (backticks, quotes)."""
    pat = r"[`'\"]((?:%s)(?: [a-z]+=[-+0-9.e]+)+)[`'\"]" % "|".join(m for m in MODES if m != "idle")
    return re.findall(pat, text)


@pytest.mark.parametrize("where", ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))])
def test_every_quoted_command_in_the_docs_is_taken_by_a_fresh_base(where):
    for line in _set_point_commands((ROOT / where).read_text()):
        taken_by_a_fresh_base(line)


def test_the_base_role_s_own_description_suggests_taken_commands():
    import services.base.role as role

    lines = _set_point_commands(role.__doc__)
    assert "manual rudder=5 elevator=-2 rps=12" in lines
    for line in lines:
        taken_by_a_fresh_base(line)


def test_the_no_effect_hint_is_a_command_the_base_takes():
    """'auto rudder=5' is refused with a hint; in a session, the hint gives what the mode still needs."""
    with pytest.raises(ValueError, match=r"\(type 'manual rudder=5 elevator=\.\.\. rps=\.\.\.'\)"):
        parse_operator_line("auto rudder=5", Setpoints(), given=set())
    given = operator_keys("manual rudder=1 elevator=2 rps=3")
    with pytest.raises(ValueError, match=r"\(type 'manual rudder=5'\)"):
        parse_operator_line("auto rudder=5", Setpoints(), given=given)
