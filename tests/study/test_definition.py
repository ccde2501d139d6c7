"""The study definition: a3.json carries every SPEC §7 number; bad definitions fail with file + JSON path."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from app.study import (
    BUTTONS,
    DIAGONAL_DIRECTIONS,
    SINGLE_DIRECTIONS,
    StudyDefinition,
    StudyDefinitionError,
    load_study,
    parse_study,
)
from app.study.definition import CalibrationPhase, DominantLegPhase, HabituationPhase

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


def _raw(name: str = "a3.json") -> dict[str, Any]:
    return json.loads((EXPERIMENTS / name).read_text(encoding="utf-8"))


def _problems(data: dict[str, Any]) -> list[tuple[str, str]]:
    with pytest.raises(StudyDefinitionError) as err:
        parse_study(data, source="test.json", base_dir=EXPERIMENTS)
    assert "test.json" in str(err.value)
    return [(p.path, p.message) for p in err.value.problems]


def test_a3_has_every_spec7_number(a3: StudyDefinition) -> None:
    assert a3.subjects_planned == 10
    assert {(i.key, i.number) for i in a3.interfaces} == {("pedal", 1), ("buttons", 2)}
    leg = next(p for _, p in a3.phases() if isinstance(p, DominantLegPhase))
    assert leg.kicks == 3 and leg.target_distance_m == 3.0
    assert set(leg.backup_tests) == {"step_forward", "one_leg_balance"}
    cal = a3.calibration()
    assert cal.interface == "pedal" and cal.without_viewing
    assert sorted(cal.single.directions) == sorted(SINGLE_DIRECTIONS) and len(cal.single.directions) == 8
    assert cal.single.repetitions == 3 and cal.single.hold_s == 1.0
    assert cal.diagonal is not None and sorted(cal.diagonal.directions) == sorted(DIAGONAL_DIRECTIONS)
    assert (
        len(cal.diagonal.directions) == 12
        and cal.diagonal.repetitions == 3
        and cal.diagonal.mode == "optional"
    )
    hab = next(p for _, p in a3.phases() if isinstance(p, HabituationPhase))
    assert hab.interface == "buttons" and sorted(hab.buttons) == sorted(BUTTONS) and hab.rounds == 3
    peg, wire = a3.tasks.peg, a3.tasks.wire
    assert peg.holes == 9 and peg.peg_heights_mm == [60, 40, 35, 25, 20] and peg.button_diameter_mm == 12
    assert peg.time_limit_s == 5 * 60 and peg.arrangements == 2
    assert {(p.width_mm, p.height_mm) for p in wire.paths} == {(120, 90), (120, 70)}
    assert wire.wire_diameter_mm == 2.5 and wire.ring_diameter_mm == 14 and wire.time_limit_s is None
    blocks = {(p.task, p.phase): (day, p) for day, p in a3.task_blocks()}
    day, b = blocks[("peg", "task")]
    assert (
        day,
        b.successes_required,
        b.break_after_successes,
        b.break_s,
        b.layout_change_after_successes,
    ) == (2, 10, 5, 300, 5)
    day, b = blocks[("wire", "task")]
    assert (day, b.successes_required, b.break_after_successes, b.break_s) == (3, 5, 3, 300)
    assert blocks[("peg", "test")][0] == 4 and blocks[("peg", "test")][1].successes_required == 5
    assert blocks[("wire", "test")][0] == 4 and blocks[("wire", "test")][1].successes_required == 5
    assert [d.day for d in a3.days] == [1, 2, 3, 4]
    q = a3.questionnaire
    assert [it.id for it in q.items] == ["Q1", "Q2", "Q3", "Q4", "Q5", "Q6"]
    for qid in ("Q1", "Q2", "Q3"):
        assert [o.value for o in q.item(qid).scale] == [1, 2, 3, 4, 5]
    assert [o.value for o in q.item("Q4").scale] == ["none", "some", "a_lot"]
    assert q.item("Q4").free_text is not None
    for qid in ("Q5", "Q6"):
        assert [o.value for o in q.item(qid).scale] == ["not", "tiring", "very"]


def test_board_file_is_read_when_present(a3: StudyDefinition) -> None:
    board = json.loads((EXPERIMENTS / a3.tasks.peg.board).read_text(encoding="utf-8"))
    assert a3.tasks.peg.board_arrangements == len(board["arrangements"]["sequence"])
    assert a3.tasks.peg.board_seed == board["arrangements"]["seed"]
    assert a3.peg_sequence() == (0, 1)


def test_without_board_file_the_definition_count_stands(tmp_path: Path) -> None:
    shutil.copy(EXPERIMENTS / "a3.json", tmp_path / "a3.json")
    d = load_study(tmp_path / "a3.json")
    assert d.tasks.peg.board_arrangements is None
    assert d.peg_sequence() == (0, 1)


def test_tiny_is_the_same_protocol_shorter(a3: StudyDefinition, tiny: StudyDefinition) -> None:
    assert [d.day for d in tiny.days] == [d.day for d in a3.days]
    assert [[p.kind for p in d.phases] for d in tiny.days] == [[p.kind for p in d.phases] for d in a3.days]
    for (_, tb), (_, ab) in zip(tiny.task_blocks(), a3.task_blocks(), strict=True):
        assert (tb.task, tb.phase) == (ab.task, ab.phase)
        assert tb.successes_required < ab.successes_required
        if ab.break_after_successes is not None:
            assert tb.break_after_successes is not None and tb.break_s < ab.break_s
    assert tiny.questionnaire == a3.questionnaire


def test_break_after_not_below_successes_is_refused() -> None:
    data = _raw()
    data["days"][1]["phases"][0]["break_after_successes"] = 10
    probs = _problems(data)
    assert ("$.days[1].phases[0].break_after_successes", "must be < successes_required (10), got 10") in probs


def test_unknown_direction_is_refused_with_its_path() -> None:
    data = _raw()
    data["days"][0]["phases"][1]["single"]["directions"][2] = "UP"
    [(path, msg)] = _problems(data)
    assert path == "$.days[0].phases[1].single.directions[2]"
    assert "'UP'" in msg and "TU" in msg


def test_unknown_diagonal_and_button_are_refused() -> None:
    data = _raw()
    data["days"][0]["phases"][1]["diagonal"]["directions"][0] = "LR"
    data["days"][0]["phases"][2]["buttons"][5] = "jump"
    paths = [p for p, _ in _problems(data)]
    assert paths == ["$.days[0].phases[1].diagonal.directions[0]", "$.days[0].phases[2].buttons[5]"]


@pytest.mark.parametrize(
    ("mutate", "path"),
    [
        (
            lambda d: d["days"][1]["phases"][0].update(successes_required=0),
            "$.days[1].phases[0].successes_required",
        ),
        (lambda d: d["days"][2]["phases"][0].update(break_s=-5), "$.days[2].phases[0].break_s"),
        (lambda d: d["tasks"]["peg"].update(time_limit_s=0), "$.tasks.peg.time_limit_s"),
        (
            lambda d: d["days"][0]["phases"][1]["single"].update(hold_s="long"),
            "$.days[0].phases[1].single.hold_s",
        ),
        (
            lambda d: d["days"][1]["phases"][0].update(break_after_sucesses=5),
            "$.days[1].phases[0].break_after_sucesses",
        ),
        (lambda d: d["days"][1]["phases"][0].update(task="maze"), "$.days[1].phases[0].task"),
        (lambda d: d.update(subjects_planned=9), "$.subjects_planned"),
        (lambda d: d["days"][0]["phases"][0].update(kicks=2), "$.days[0].phases[0].kicks"),
        (lambda d: d["days"][2].update(day=5), "$.days[2].day"),
        (lambda d: d["days"][1]["phases"][0].update(layout_start=2), "$.days[1].phases[0].layout_start"),
        (lambda d: d["tasks"]["peg"].update(arrangements=9), "$.tasks.peg.arrangements"),
        (lambda d: d["tasks"]["wire"]["paths"][1].update(id="w120x50"), "$.tasks.wire.paths[1].id"),
        (
            lambda d: d["tasks"]["peg"].update(peg_heights_mm=[60, 40, 35, 25, 21]),
            "$.tasks.peg.peg_heights_mm",
        ),
        (
            lambda d: d["questionnaire"]["items"][3]["free_text"].update(allowed_when=["lots"]),
            "$.questionnaire.items[3].free_text.allowed_when",
        ),
        (
            lambda d: d["questionnaire"]["items"][0]["scale"][1].update(value=1),
            "$.questionnaire.items[0].scale",
        ),
    ],
)
def test_bad_values_name_their_json_path(mutate: Any, path: str) -> None:
    data = copy.deepcopy(_raw())
    mutate(data)
    paths = [p for p, _ in _problems(data)]
    assert path in paths


def test_duplicate_block_and_order_rules() -> None:
    data = _raw()
    data["days"][2]["phases"].append(copy.deepcopy(data["days"][2]["phases"][0]))
    assert any("already defined" in m for _, m in _problems(data))
    data = _raw()
    q = data["days"][3]["phases"].pop()  # questionnaire before the day-4 blocks
    data["days"][3]["phases"].insert(0, q)
    assert any("at the end" in m for _, m in _problems(data))
    data = _raw()
    data["days"][0]["phases"].reverse()
    msgs = [m for _, m in _problems(data)]
    assert any("starts with 'dominant_leg'" in m for m in msgs)
    assert any("'fit_mapping' must come after 'calibration'" in m for m in msgs)


def test_load_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "broken.json"
    bad.write_text('{"schema_version": 1,,}', encoding="utf-8")
    with pytest.raises(StudyDefinitionError, match=r"(?s)broken\.json.*not valid JSON.*line 1"):
        load_study(bad)
    with pytest.raises(StudyDefinitionError, match=r"(?s)missing\.json.*cannot read file"):
        load_study(tmp_path / "missing.json")
    data = _raw()
    data["days"][1]["phases"][0]["break_after_successes"] = 12
    f = tmp_path / "study.json"
    f.write_text(json.dumps(data), encoding="utf-8")
    with pytest.raises(StudyDefinitionError) as err:
        load_study(f)
    assert str(f) in str(err.value)
    assert "$.days[1].phases[0].break_after_successes" in str(err.value)


def test_calibration_phase_models_are_typed(a3: StudyDefinition) -> None:
    assert isinstance(a3.calibration(), CalibrationPhase)
    with pytest.raises(KeyError):
        a3.interface("joystick")


def test_every_limit_the_loop_uses_is_the_definitions(a3: StudyDefinition, tiny: StudyDefinition) -> None:
    """A3.4.1: five minutes for the peg task; A3.4.2: no limit for the wire; tiny.json's own 60 s."""
    assert a3.time_limit_s("peg") == 300.0 and a3.time_limit_s("wire") is None
    assert tiny.time_limit_s("peg") == 60.0
    data = _raw("tiny.json")
    data["tasks"]["peg"]["time_limit_s"] = 1.5
    assert parse_study(data, base_dir=EXPERIMENTS).time_limit_s("peg") == 1.5


def test_a_trial_runs_past_a_short_limit_from_a_definition_and_fails() -> None:
    from app.sim.events import PinOffButton, PinOnButton
    from app.tasks import PegScoring, PegScoringConfig

    data = _raw("tiny.json")
    data["tasks"]["peg"]["time_limit_s"] = 1.5
    limit = parse_study(data, base_dir=EXPERIMENTS).time_limit_s("peg")
    assert limit is not None
    m = PegScoring(PegScoringConfig(time_limit_s=limit))
    s = 1_000_000_000
    m.start(0)
    for k, button in enumerate(range(5)):  # one press every 0.5 s: the last light 2 s after the first
        t = s + k * s // 2
        for ms in range(0, 60):
            m.feed(PinOnButton(button, 2.0, 3.0), t + ms * 1_000_000)
        m.feed(PinOffButton(button), t + 60 * 1_000_000)
    r = m.result()
    assert r.completed and not r.success and r.failure_reason == "time_limit"


def test_peg_led_start_and_wrong_areas_are_fields_defaulting_to_the_text(a3: StudyDefinition) -> None:
    assert a3.tasks.peg.led_start == "off"
    assert a3.tasks.peg.wrong_areas == ["peg_side"], "A3.4.1's text names the pegs only"
    data = _raw()
    del data["tasks"]["peg"]["led_start"], data["tasks"]["peg"]["wrong_areas"]
    bare = parse_study(data, base_dir=EXPERIMENTS)
    assert bare.tasks.peg.led_start == "off" and bare.tasks.peg.wrong_areas == ["peg_side"]
    data["tasks"]["peg"]["wrong_areas"] = ["pegs"]
    assert _problems(data)[0][0] == "$.tasks.peg.wrong_areas[0]"


def test_the_fit_method_is_one_the_fit_route_can_map() -> None:
    from typing import get_args

    from app.mapping.model import METHODS
    from app.study.definition import FitMethod

    assert set(get_args(FitMethod)) <= set(METHODS)
    data = _raw()
    data["days"][0]["phases"][3]["method"] = "knn"
    [(path, _msg)] = _problems(data)
    assert path == "$.days[0].phases[3].method"


def test_task_days_have_a_morning_and_an_afternoon_part(a3: StudyDefinition) -> None:
    for day in a3.days[1:]:
        assert day.parts is not None and day.parts.names == ["morning", "afternoon"], day.day
        assert day.parts.min_rest_s == 3600
    assert a3.days[0].parts is None
    data = _raw()
    data["days"][0]["parts"] = {"names": ["morning", "afternoon"]}  # day 1 has no task block to split
    data["days"][1]["parts"]["names"] = ["am", "am"]
    probs = dict(_problems(data))
    assert "$.days[0].parts" in probs and "$.days[1].parts.names" in probs


def test_the_mapping_is_fitted_at_the_reports_stated_rate(a3: StudyDefinition, tiny: StudyDefinition) -> None:
    """Ch. 3: the report sampled the pedal at 50 Hz; its zero bands and accuracies are at that rate."""
    for d in (a3, tiny):
        phase = d.fit_phase()
        assert phase is not None and phase.rate_hz == 50.0
    data = _raw()
    data["days"][0]["phases"][3]["rate_hz"] = 0
    assert _problems(data)[0][0] == "$.days[0].phases[3].rate_hz"
