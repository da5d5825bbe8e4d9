"""The commit-msg hook (CONTRIBUTING.md) refuses what breaks the project's commit habits."""

from __future__ import annotations

import importlib.machinery
import importlib.util
from pathlib import Path

HOOK = Path(__file__).resolve().parents[1] / ".githooks" / "commit-msg"
_loader = importlib.machinery.SourceFileLoader("commit_msg", str(HOOK))
_spec = importlib.util.spec_from_loader("commit_msg", _loader)
hook = importlib.util.module_from_spec(_spec)
_loader.exec_module(hook)


def test_a_subject_a_blank_line_and_a_body_that_says_why_pass():
    assert hook.problems("tyre: load-sensitive friction\n\nThe peak fell with load on real tyres.\n") == []


def test_git_comment_lines_do_not_count():
    assert hook.problems("Fix the tailwind sign\n\nA tailwind pushed the car back.\n# Please enter ...\n") == []


def test_a_long_subject_a_list_and_a_missing_body_are_refused():
    assert any("characters" in p for p in hook.problems("x" * 72 + "\n\nwhy\n"))
    assert any("list" in p for p in hook.problems("tyre fix; wind sign; clean-up\n\nwhy\n"))
    assert any("no body" in p for p in hook.problems("Fix the tailwind sign\n"))
    assert any("blank" in p for p in hook.problems("Fix the tailwind sign\nbecause\n"))
    assert hook.problems("\n\n") == ["the subject line is empty"]
