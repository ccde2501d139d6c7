"""A3.2: kick test decides, self-report is the reference, the backup test weighs as much as the kicks."""

from __future__ import annotations

import pytest

from app.study import dominant_leg


def test_kicks_agree_with_self_report() -> None:
    r = dominant_leg(["right", "right", "left"], "right")
    assert (r.leg, r.needs_backup, r.rule, r.kick_majority, r.kicks_for_majority) == (
        "right",
        False,
        "kicks_agree",
        "right",
        2,
    )


def test_disagreement_requires_the_backup_test() -> None:
    r = dominant_leg(["left", "left", "left"], "right")
    assert r.leg is None and r.needs_backup and r.rule == "backup_required" and r.kick_majority == "left"


def test_backup_confirming_the_kicks_outvotes_the_reference() -> None:
    r = dominant_leg(["left", "right", "left"], "right", backup="left")
    assert (r.leg, r.needs_backup, r.rule) == ("left", True, "backup_confirms_kicks")


def test_split_tests_are_decided_by_the_self_report() -> None:
    r = dominant_leg(["left", "left", "right"], "right", backup="right")
    assert (r.leg, r.needs_backup, r.rule) == ("right", True, "tie_broken_by_self_report")


def test_backup_ignored_when_not_needed() -> None:
    r = dominant_leg(["left", "left", "left"], "left", backup="right")
    assert (r.leg, r.rule) == ("left", "kicks_agree")


@pytest.mark.parametrize(
    ("kicks", "self_report", "backup", "match"),
    [
        ([], "left", None, "at least one"),
        (["left", "right"], "left", None, "odd"),
        (["left", "up", "left"], "left", None, "kick 2"),
        (["left"], "both", None, "self_report"),
        (["left"], "right", "none", "backup"),
    ],
)
def test_bad_input(kicks: list[str], self_report: str, backup: str | None, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        dominant_leg(kicks, self_report, backup)  # type: ignore[arg-type]
