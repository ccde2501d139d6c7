"""Counterbalancing (A3.1: half start with interface 1) and the shared layout sequences (A3.4)."""

from __future__ import annotations

import pytest

from app.study import StudyDefinition, arrangement_for, assign_group, wire_path_for


def _enrol(n: int, seed: int) -> list[int]:
    groups: list[int] = []
    for k in range(n):
        groups.append(assign_group(groups, seed=seed, subject_index=k).group)
    return groups


@pytest.mark.parametrize("seed", [0, 1, 7, 20180703, 123456789])
def test_after_2n_subjects_exactly_n_in_each_group(seed: int) -> None:
    groups = _enrol(20, seed)
    for n in range(1, 11):
        first = groups[: 2 * n]
        assert first.count(1) == n and first.count(2) == n
    # A3.1 with the report's 10 subjects: 5 start with interface 1.
    assert groups[:10].count(1) == 5


def test_odd_counts_differ_by_one_and_the_smaller_group_is_chosen() -> None:
    groups = _enrol(9, seed=3)
    assert abs(groups.count(1) - groups.count(2)) == 1
    a = assign_group([1, 1, 2], seed=3, subject_index=3)
    assert a.group == 2 and not a.tie_broken and a.interface_order == ("buttons", "pedal")
    b = assign_group([2], seed=3, subject_index=1)
    assert b.group == 1 and b.interface_order == ("pedal", "buttons")


def test_tie_break_is_reproducible_and_recorded() -> None:
    assert _enrol(10, seed=42) == _enrol(10, seed=42)
    a = assign_group([], seed=42, subject_index=0)
    assert a.tie_broken and a.seed == 42 and a.subject_index == 0
    assert a == assign_group([], seed=42, subject_index=0)
    # Different seeds give different sequences for some seed (the tie-break is not constant).
    firsts = {assign_group([], seed=s, subject_index=0).group for s in range(20)}
    assert firsts == {1, 2}


def test_assignment_round_trip_and_bad_input() -> None:
    a = assign_group([1, 2], seed=5, subject_index=2)
    assert type(a).from_dict(a.to_dict()) == a
    with pytest.raises(ValueError, match="1 or 2"):
        assign_group([3], seed=5, subject_index=1)
    with pytest.raises(ValueError, match="two interfaces"):
        assign_group([], seed=5, subject_index=0, interfaces=("pedal",))


def test_arrangement_switches_at_exactly_five_successes(a3: StudyDefinition) -> None:
    seq = a3.peg_sequence()
    got = [arrangement_for(s, sequence=seq, change_after=5) for s in range(10)]
    # A3.4.1: the first five successful trials on one arrangement, the next five on the other.
    assert got == [seq[0]] * 5 + [seq[1]] * 5
    assert seq[0] != seq[1]
    assert arrangement_for(4, sequence=seq, change_after=None) == seq[0]
    assert arrangement_for(0, sequence=(3, 1, 2), change_after=5, start=1) == 1
    assert arrangement_for(10, sequence=(3, 1), change_after=5) == 3  # wraps around


def test_wire_path_rules() -> None:
    paths = ("w120x90", "w120x70")
    layout = [wire_path_for(s, paths=paths, rule="layout", change_after=3) for s in range(5)]
    assert layout == ["w120x90"] * 3 + ["w120x70"] * 2
    alternate = [wire_path_for(s, paths=paths, rule="alternate", change_after=3) for s in range(5)]
    assert alternate == ["w120x90", "w120x70", "w120x90", "w120x70", "w120x90"]
    with pytest.raises(ValueError):
        arrangement_for(-1, sequence=(0, 1), change_after=5)


def test_definition_gives_the_interface_numbering(a3: StudyDefinition) -> None:
    keys = a3.interface_keys()
    assert keys == ("pedal", "buttons")  # SPEC §2: interface 1 = pedal, interface 2 = buttons
    a = assign_group([2], seed=a3.counterbalance.seed, subject_index=1, interfaces=keys)
    assert a.group == 1 and a.interface_order[0] == "pedal"
