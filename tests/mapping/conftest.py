"""Shared synthetic recordings for the mapping tests (built once per session: the mechanics are slow)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from app.mapping.directions import DIAGONAL_DIRECTIONS, SINGLE_DIRECTIONS
from app.mapping.recordings import Recording
from app.mapping.synthetic import PopulationConfig, SyntheticSubject


@pytest.fixture(scope="session")
def subject() -> SyntheticSubject:
    return SyntheticSubject.from_seed(11)


@pytest.fixture(scope="session")
def train(subject: SyntheticSubject) -> Recording:
    return subject.record(SINGLE_DIRECTIONS, reps=2, session_seed=1)[0]


@pytest.fixture(scope="session")
def single_test(subject: SyntheticSubject) -> tuple[Recording, dict]:
    return subject.record(SINGLE_DIRECTIONS, reps=1, session_seed=2)


@pytest.fixture(scope="session")
def diagonal_test(subject: SyntheticSubject) -> Recording:
    return subject.record(DIAGONAL_DIRECTIONS[:4], reps=1, session_seed=3)[0]


@pytest.fixture(scope="session")
def coupled_subject() -> SyntheticSubject:
    """A foot that consistently couples lateral push with torsion (both ways) and forward push with pitch.

    Seed 4242 is used by no other test; the leaks are fixed here rather than drawn, and barely vary
    from one movement to the next ("consistently").
    """
    base = SyntheticSubject.from_seed(4242, config=PopulationConfig(coupling_jitter=0.05,
                                                                    coupling_jitter_abs=0.01))
    c = [list(row) for row in base.coupling]
    c[3][0] = 0.45   # lateral push -> torsion (M), relative to the torsion effort
    c[0][3] = -0.3   # torsion -> lateral push (Fx)
    c[2][1] = 0.35   # forward push -> pitch (Fz)
    return replace(base, coupling=tuple(tuple(r) for r in c))
