"""The A3 study as plans: definition, schedule, dominant leg, phase engine, questionnaire (issue 5).

"Plans say, a runner does": nothing in this package touches the database, a device, the clock or the
network. The only I/O is :func:`load_study` reading the definition JSON (and the peg board file it names).
The database/API layer builds :class:`SubjectFacts` from its rows, asks :func:`next_action` what the
experimenter does next, performs it, records the outcome, and asks again. Because the answer is a pure
function of recorded facts, a restarted server resumes exactly where it stopped.

Public API (stable; the DB/API helper and the web pages depend on these names)::

    # definition.py
    load_study(path: str | Path) -> StudyDefinition          # raises StudyDefinitionError(file, problems)
    parse_study(data: dict, *, source="<memory>", base_dir=None) -> StudyDefinition
    StudyDefinition.interface(key) -> InterfaceDef; .interface_keys() -> ("pedal", "buttons")
    StudyDefinition.task_blocks() -> [(day, TaskBlockPhase)]; .block(task, phase); .questionnaire.items
    StudyDefinition.peg_sequence() -> arrangement indices (positions in boards/peg_board.json's sequence)
    SINGLE_DIRECTIONS, DIAGONAL_DIRECTIONS, BUTTONS   # the names SPEC §3 / A3.1 allow

    # schedule.py
    assign_group(existing_groups: Sequence[int], *, seed: int, subject_index: int,
                 interfaces: Sequence[str] = ("pedal", "buttons")) -> Assignment
    Assignment(group: int, interface_order: tuple[str, str], seed: int, subject_index: int, tie_broken: bool)
        # group g starts with interface number g (group 1 = pedal first, group 2 = buttons first)
    arrangement_for(success_count: int, *, sequence: Sequence[int], change_after: int | None,
                    start: int = 0) -> int            # peg arrangement index in force for the next trial
    wire_path_for(success_count: int, *, paths: Sequence[str], rule: "layout" | "alternate",
                  change_after: int | None, start: int = 0) -> str

    # dominant_leg.py
    dominant_leg(kicks: Sequence[Leg], self_report: Leg, backup: Leg | None = None) -> DominantLegResult
    DominantLegResult(leg: Leg | None, needs_backup: bool, rule: DominantLegRule, kick_majority: Leg,
                      kicks_for_majority: int)
        # rule: kicks_agree | backup_required | backup_confirms_kicks | tie_broken_by_self_report

    # engine.py
    SubjectFacts(subject_code, assignment, dominant_leg=None, captures=(), diagonals_skipped=False,
                 mapping=None, button_rounds_done=0, practices=(), trials=(), breaks=(),
                 questionnaires_done=(), sessions=())
      DominantLegFacts(kicks, self_report=None, backup_test=None, backup=None)
      CaptureFact(interface, direction, rep)             # completed captures only; rep is 1-based
      MappingFact(method, fitted=True)
      PracticeFact(task, interface, day)
      TrialFact(task, interface, phase, index, status, success=None, ended_at=None)
      BreakFact(task, interface, phase, after_successes, started_at=None, ended_at=None)
      SessionFact(day, started_at=None, ended_at=None)
      facts.to_dict() / SubjectFacts.from_dict(d)        # JSON-safe round trip
    next_action(definition, facts, *, now=None) -> Action  # Action.to_dict() for the API; now: part rest
      Action(kind, day, phase, instruction, progress, interface, task, step, direction, rep, repetitions,
             hold_s, duration_s, round, rounds, buttons, backup_tests, method, trial_index, arrangement,
             wire_path, start_plate, part, not_before, foot, time_limit_s, successes, successes_required,
             reason, optional, started_at)
      kind: start_day | part_rest | dominant_leg | capture | button_round | fit_mapping | practice | trial |
            break | questionnaire | end_of_day | done | wait_trial_running
    progress(definition, facts, *, now=None) -> Progress              # per-block counters for the console
      Progress(subject_code, lines: tuple[ProgressLine(key, label, day, done, required)], current: Action)
    subject_plan(definition, interface_order) -> tuple[PlanStep, ...]

    # questionnaire.py
    validate_answers(definition, interface: str, answers: Mapping[str, object]) -> ValidatedAnswers
        # answers = {"Q1": 4, "Q2": 5, "Q3": 3, "Q4": "some", "Q4_text": "...", "Q5": "not", "Q6": "tiring"}
        # raises QuestionnaireError(problems=[(item_id, message), ...])

Interface keys are ``"pedal"`` (interface 1) and ``"buttons"`` (interface 2); tasks ``"peg"``/``"wire"``;
trial phases ``"task"`` (days 2-3), ``"test"`` (day 4) and ``"practice"``; legs ``"left"``/``"right"``.
"""

from __future__ import annotations

from app.study.definition import (
    BUTTONS,
    DIAGONAL_DIRECTIONS,
    SINGLE_DIRECTIONS,
    StudyDefinition,
    StudyDefinitionError,
    load_study,
    parse_study,
)
from app.study.dominant_leg import DominantLegResult, dominant_leg
from app.study.engine import (
    Action,
    BreakFact,
    CaptureFact,
    DominantLegFacts,
    MappingFact,
    PracticeFact,
    Progress,
    SessionFact,
    SubjectFacts,
    TrialFact,
    next_action,
    progress,
    subject_plan,
)
from app.study.questionnaire import QuestionnaireError, ValidatedAnswers, validate_answers
from app.study.schedule import Assignment, arrangement_for, assign_group, wire_path_for

__all__ = [
    "BUTTONS",
    "DIAGONAL_DIRECTIONS",
    "SINGLE_DIRECTIONS",
    "Action",
    "Assignment",
    "BreakFact",
    "CaptureFact",
    "DominantLegFacts",
    "DominantLegResult",
    "MappingFact",
    "PracticeFact",
    "Progress",
    "QuestionnaireError",
    "SessionFact",
    "StudyDefinition",
    "StudyDefinitionError",
    "SubjectFacts",
    "TrialFact",
    "ValidatedAnswers",
    "arrangement_for",
    "assign_group",
    "dominant_leg",
    "load_study",
    "next_action",
    "parse_study",
    "progress",
    "subject_plan",
    "validate_answers",
    "wire_path_for",
]
