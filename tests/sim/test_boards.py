"""Boards and tools as data (SPEC §7): the shipped JSON agrees with its generators and with the SPEC."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from app.sim.arm import ArmConfig, DLSController
from app.sim.boards import (
    PEG_BOARD_FILE,
    BoardError,
    PegBoardSpec,
    WireBoard,
    default_files,
    dumps,
    generate_arrangements,
    load_peg_board,
    load_wire_boards,
    wire_polyline,
)
from app.sim.contacts import ContactConfig, WireContacts
from app.sim.irb120 import ToolSet


def test_shipped_files_equal_what_the_generators_write() -> None:
    for path, content in default_files().items():
        assert path.read_text() == dumps(content), f"{path.name} is stale: run python -m app.sim.boards"


def test_peg_board_matches_spec(peg_spec: PegBoardSpec) -> None:
    assert peg_spec.peg_heights_mm == (60.0, 40.0, 35.0, 25.0, 20.0)
    assert peg_spec.button_diameter_mm == 12.0
    holes = {peg_spec.hole_xy(h) for h in range(9)}
    assert len(holes) == 9
    # Pegs in neighbouring holes must not touch, and every peg fits on the plate.
    assert peg_spec.hole_pitch_mm > peg_spec.peg_diameter_mm
    for x, y in holes:
        assert abs(x - peg_spec.centre_mm[0]) + peg_spec.peg_diameter_mm / 2 <= peg_spec.plate_size_mm[0] / 2
        assert abs(y - peg_spec.centre_mm[1]) + peg_spec.peg_diameter_mm / 2 <= peg_spec.plate_size_mm[1] / 2


def test_arrangement_sequence_regenerates_from_its_seed(peg_spec: PegBoardSpec) -> None:
    seq = peg_spec.arrangements
    assert generate_arrangements(peg_spec.arrangement_seed, len(seq)) == seq
    for a in seq:
        assert len(a) == 5 and len(set(a)) == 5 and all(0 <= h < 9 for h in a)
    assert all(a != b for a, b in zip(seq, seq[1:], strict=False))
    # A different seed is a different sequence (the seed really determines it).
    assert generate_arrangements(peg_spec.arrangement_seed + 1, len(seq)) != seq


def test_arrangement_switches_after_five_successes(peg_spec: PegBoardSpec) -> None:
    assert peg_spec.switch_after_successes == 5
    assert [peg_spec.arrangement_index(s) for s in range(11)] == [0] * 5 + [1] * 5 + [2]
    board = peg_spec.board(1)
    assert [pg.hole for pg in board.pegs] == list(peg_spec.arrangements[1])
    assert [pg.height_mm for pg in board.pegs] == [60.0, 40.0, 35.0, 25.0, 20.0]
    top = peg_spec.top_z_mm + 60.0 + peg_spec.button_height_mm
    assert board.pegs[0].button_top_z_mm == pytest.approx(top)


@pytest.mark.parametrize(("name", "w", "h"), [("w120x90", 120.0, 90.0), ("w120x70", 120.0, 70.0)])
def test_wire_paths_have_spec_boxes_in_a_vertical_plane(wire_boards: dict[str, WireBoard], name: str, w: float, h: float) -> None:
    b = wire_boards[name]
    pts = b.points_mm
    assert b.wire_diameter_mm == 2.5
    assert np.ptp(pts[:, 0]) == pytest.approx(w, abs=0.01)
    assert np.ptp(pts[:, 2]) == pytest.approx(h, abs=0.01)
    assert np.ptp(pts[:, 1]) == 0.0  # vertical plane y = const
    # Smooth bends: no bend tighter than the ring's own 7 mm inner radius (SPEC §7 14 mm ring).
    d = np.diff(pts[:, [0, 2]], axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    turn = np.abs(np.diff(np.unwrap(np.arctan2(d[:, 1], d[:, 0]))))
    assert np.min(0.5 * (seg[1:] + seg[:-1]) / np.maximum(turn, 1e-12)) > 7.0
    # Steepest slope the horizontal ring can pass: Rc cos(phi) > tube + wire radius (1 + 1.25 mm).
    assert np.max(np.abs(np.arctan2(d[:, 1], d[:, 0]))) < math.acos(2.25 / 8.0)
    # Polyline regenerates from its control points.
    regen = wire_polyline(np.array(b.control_xz_mm), b.bbox_mm)
    np.testing.assert_allclose(regen, pts[:, [0, 2]] - np.array(b.origin_xz_mm), atol=1e-3)  # JSON keeps 4 decimals
    # End plates sit at the two wire ends, outside the path.
    a_box, b_box = b.plates[0].box, b.plates[1].box
    assert a_box.hi[0] == pytest.approx(pts[0, 0]) and b_box.lo[0] == pytest.approx(pts[-1, 0])


@pytest.mark.parametrize("name", ["w120x90", "w120x70"])
def test_ring_can_follow_each_path_without_touching(wire_boards: dict[str, WireBoard], tools: ToolSet, name: str) -> None:
    """The 14 mm ring held horizontal (its axis along x) passes every point of the wire untouched."""
    board = wire_boards[name]
    wc = WireContacts(board=board, ring=tools.ring, config=ContactConfig())
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # tool pointing down, ring axis along world x
    gaps = []
    for pt in board.points_mm[5:-5]:
        T[:3, 3] = pt
        gaps.append(wc.wire_gap_mm(T)[0])
    assert min(gaps) > 0.5
    # Centred on a flat stretch, the free gap is (14 - 2.5) / 2 mm all round.
    T[:3, 3] = board.points_mm[3]
    assert wc.wire_gap_mm(T)[0] == pytest.approx((14.0 - 2.5) / 2, abs=0.05)


def test_every_target_is_reachable_with_the_tool_down(peg_spec: PegBoardSpec, wire_boards: dict[str, WireBoard], tools: ToolSet) -> None:
    pin = DLSController(ArmConfig(), tools.T_flange_tcp("pin"))
    for k in range(len(peg_spec.arrangements)):
        for peg in peg_spec.board(k).pegs:
            pin.solve_ik(np.array([peg.x_mm, peg.y_mm, peg.button_top_z_mm]), 0.0)
    ring = DLSController(ArmConfig(), tools.T_flange_tcp("ring"))
    for b in wire_boards.values():
        for pt in b.points_mm[::20]:
            ring.solve_ik(pt, 0.0)


def test_bad_board_files_are_rejected_with_the_field_named(tmp_path: Path) -> None:
    data = json.loads(PEG_BOARD_FILE.read_text())
    data["arrangements"]["sequence"][2] = [0, 0, 1, 2, 3]
    bad = tmp_path / "peg.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(BoardError, match=r"peg.json: arrangements.sequence\[2\]"):
        load_peg_board(bad)
    data["arrangements"]["sequence"][2] = [0, 1, 2, 3, 4]
    del data["peg_diameter_mm"]
    bad.write_text(json.dumps(data))
    with pytest.raises(BoardError, match="peg_diameter_mm"):
        load_peg_board(bad)
    bad.write_text("{not json")
    with pytest.raises(BoardError, match="peg.json"):
        load_peg_board(bad)
    wire = tmp_path / "wire.json"
    wire.write_text(json.dumps({"wire_diameter_mm": 2.5, "plate_size_mm": [2, 30, 30], "paths": [{"name": "x"}]}))
    with pytest.raises(BoardError, match=r"paths\[0\]: missing field 'bbox_mm'"):
        load_wire_boards(wire)
