"""A fake runner for the pure phase engine: it performs each Action by appending the fact it would record.

This is the "runner" half of "plans say, a runner does", reduced to list appends, so a whole four-day
subject can be replayed in milliseconds. Trial outcomes come from a script (a list of statuses per block).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from app.study import (
    Action,
    Assignment,
    BreakFact,
    CaptureFact,
    DominantLegFacts,
    MappingFact,
    PracticeFact,
    SessionFact,
    StudyDefinition,
    SubjectFacts,
    TrialFact,
    load_study,
    next_action,
)

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"

# An outcome script: for (task, interface, phase) and the 1-based attempt index, the finished status.
Outcome = Callable[[str, str, str, int], str]


def all_succeed(task: str, interface: str, phase: str, index: int) -> str:
    return "completed"


@pytest.fixture(scope="session")
def a3() -> StudyDefinition:
    return load_study(EXPERIMENTS / "a3.json")


@pytest.fixture(scope="session")
def tiny() -> StudyDefinition:
    return load_study(EXPERIMENTS / "tiny.json")


class Runner:
    """Performs actions on a SubjectFacts value; keeps the log of (action, facts-before) pairs."""

    def __init__(
        self,
        definition: StudyDefinition,
        assignment: Assignment,
        *,
        outcome: Outcome = all_succeed,
        kicks: tuple[str, ...] = ("right", "right", "left"),
        self_report: str = "right",
        backup: str | None = None,
        skip_diagonals: bool = False,
    ) -> None:
        self.definition = definition
        self.facts = SubjectFacts(subject_code="S01", assignment=assignment)
        self.outcome = outcome
        self.kicks = kicks
        self.self_report = self_report
        self.backup = backup
        self.skip_diagonals = skip_diagonals
        self.clock = dt.datetime(2026, 3, 2, 9, 0, tzinfo=dt.UTC)
        self.log: list[tuple[Action, SubjectFacts]] = []

    def _tick(self) -> dt.datetime:
        self.clock += dt.timedelta(seconds=30)
        return self.clock

    def _set(self, **changes: object) -> None:
        self.facts = dataclasses.replace(self.facts, **changes)

    def step(self) -> Action:
        action = next_action(self.definition, self.facts)
        self.log.append((action, self.facts))
        self.perform(action)
        return action

    def run(self, max_steps: int = 5000) -> Iterator[Action]:
        for _ in range(max_steps):
            action = self.step()
            yield action
            if action.kind == "done":
                return
        raise AssertionError(f"no 'done' after {max_steps} steps; last action {self.log[-1][0]}")

    def perform(self, a: Action) -> None:
        f = self.facts
        if a.kind == "start_day":
            self._set(sessions=f.sessions + (SessionFact(a.day or 0, started_at=self._tick()),))
        elif a.kind == "end_of_day":
            self._set(
                sessions=tuple(
                    dataclasses.replace(s, ended_at=self._tick()) if s.open else s for s in f.sessions
                )
            )
        elif a.kind == "dominant_leg":
            rec = f.dominant_leg or DominantLegFacts()
            if a.step == "kick":
                rec = dataclasses.replace(rec, kicks=rec.kicks + (self.kicks[len(rec.kicks)],))
            elif a.step == "self_report":
                rec = dataclasses.replace(rec, self_report=self.self_report)
            elif a.step == "backup_test":
                assert self.backup is not None, "the script gave no backup result"
                rec = dataclasses.replace(rec, backup_test=(a.backup_tests or ("",))[0], backup=self.backup)
            self._set(dominant_leg=rec)
        elif a.kind == "capture":
            if a.optional and self.skip_diagonals:
                self._set(diagonals_skipped=True)
            else:
                cap = CaptureFact(a.interface or "", a.direction or "", a.rep or 0)
                self._set(captures=f.captures + (cap,))
        elif a.kind == "button_round":
            self._set(button_rounds_done=f.button_rounds_done + 1)
        elif a.kind == "fit_mapping":
            self._set(mapping=MappingFact(a.method or ""))
        elif a.kind == "practice":
            self._set(practices=f.practices + (PracticeFact(a.task or "", a.interface or "", a.day or 0),))
        elif a.kind == "trial":
            t = TrialFact(a.task or "", a.interface or "", a.phase, a.trial_index or 0, "running")
            self._set(trials=f.trials + (t,))
        elif a.kind == "wait_trial_running":
            status = self.outcome(a.task or "", a.interface or "", a.phase, a.trial_index or 0)
            done = tuple(
                dataclasses.replace(t, status=status, success=(status == "completed"), ended_at=self._tick())
                if t.status == "running"
                else t
                for t in f.trials
            )
            self._set(trials=done)
        elif a.kind == "break":
            key = (a.task, a.interface, a.phase)
            if a.started_at is None:
                br = BreakFact(
                    a.task or "", a.interface or "", a.phase, a.successes or 0, started_at=self._tick()
                )
                self._set(breaks=f.breaks + (br,))
            else:
                self._set(
                    breaks=tuple(
                        dataclasses.replace(b, ended_at=self._tick())
                        if (b.task, b.interface, b.phase) == key and b.ended_at is None
                        else b
                        for b in f.breaks
                    )
                )
        elif a.kind == "questionnaire":
            self._set(questionnaires_done=f.questionnaires_done + (a.interface or "",))
        elif a.kind == "done":
            pass
        else:  # pragma: no cover - a new action kind must be taught to the runner
            raise AssertionError(f"runner cannot perform {a.kind}")


@pytest.fixture(scope="session")
def runner_cls() -> type[Runner]:
    """The Runner class (importlib import mode: test modules cannot import conftest directly)."""
    return Runner
