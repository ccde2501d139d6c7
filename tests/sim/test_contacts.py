"""Contact events (app.sim.events) from moving the simulated tools against the SPEC §7 boards."""

from __future__ import annotations

import numpy as np
import pytest

from app.sim.arm import ArmConfig, ArmSim
from app.sim.boards import PegBoardSpec, WireBoard
from app.sim.contacts import ContactConfig, WireContacts
from app.sim.events import PinHitWrong, PinOffButton, PinOnButton, RingOnPlate, RingTouchesWire
from app.sim.irb120 import ToolSet

DT = 0.001


def _run(sim: ArmSim, cmd: list[float], ticks: int) -> list[tuple[int, object]]:
    out = []
    for k in range(ticks):
        st = sim.step(cmd, DT)
        out.extend((k, e) for e in st.events)
    return out


def test_pin_pressing_a_button_from_above(pin_sim: ArmSim, peg_spec: PegBoardSpec) -> None:
    board = peg_spec.board(0)
    pin_sim.load_board(board)
    peg = board.pegs[2]
    assert pin_sim.reset(tcp_mm=board.above_button_mm(2, 3.0)).events == ()
    ev = _run(pin_sim, [0.0, 0.0, -10.0, 0.0], 800)  # 8 mm down: 3 mm to the cap, then into it
    presses = [e for _, e in ev if isinstance(e, PinOnButton)]
    assert presses and all(e.button_id == 2 for e in presses)
    assert not any(isinstance(e, PinHitWrong) for _, e in ev)
    first_tick = next(k for k, e in ev if isinstance(e, PinOnButton))
    assert first_tick == pytest.approx(300, abs=2)  # 3 mm at 10 mm/s
    deepest = max(e.depth_mm for e in presses)
    # The cap bottoms out at its travel: the arm is blocked there, not pushed through the peg.
    assert deepest == pytest.approx(peg_spec.button_travel_mm, abs=0.02)
    assert pin_sim.T_world_tcp[2, 3] == pytest.approx(peg.button_top_z_mm - peg_spec.button_travel_mm, abs=0.02)
    for e in presses:
        assert e.force_proxy == pytest.approx(peg_spec.button_stiffness_n_per_mm * e.depth_mm)
    ev = _run(pin_sim, [0.0, 0.0, 10.0, 0.0], 500)
    offs = [e for _, e in ev if isinstance(e, PinOffButton)]
    assert offs == [PinOffButton(button_id=2)]


@pytest.mark.parametrize("peg_id", range(5))
def test_a_descent_that_ends_a_micron_above_the_cap_still_presses(pin_sim: ArmSim, peg_spec: PegBoardSpec,
                                                                  peg_id: int) -> None:
    """Bullet reports contact ~1 µm early; its blocking normal must not hold the pin just above the
    cap top (from 8 mm at 20 mm/s the tick lands there on every peg)."""
    board = peg_spec.board(0)
    pin_sim.load_board(board)
    pin_sim.reset(tcp_mm=board.above_button_mm(peg_id, 8.0))
    ticks = int((8.0 + 3.0) / 20.0 * 1000)
    presses = [e for _, e in _run(pin_sim, [0.0, 0.0, -20.0, 0.0], ticks) if isinstance(e, PinOnButton)]
    assert presses and max(e.depth_mm for e in presses) == pytest.approx(peg_spec.button_travel_mm, abs=0.02)


def test_pin_into_a_peg_side_is_one_wrong_hit(pin_sim: ArmSim, peg_spec: PegBoardSpec, tools: ToolSet) -> None:
    board = peg_spec.board(0)
    pin_sim.load_board(board)
    peg = board.pegs[0]  # the 60 mm peg: its side spans z = 0..60 above the board
    start = np.array([peg.x_mm - 20.0, peg.y_mm, peg_spec.top_z_mm + 30.0])
    pin_sim.reset(tcp_mm=start)
    ev = _run(pin_sim, [10.0, 0.0, 0.0, 0.0], 2000)  # would travel 20 mm: through the peg if not blocked
    wrong = [e for _, e in ev if isinstance(e, PinHitWrong)]
    assert wrong == [PinHitWrong(kind="peg_side", body="peg0")]
    contact_gap = peg_spec.peg_diameter_mm / 2 + tools.pin.diameter_mm / 2
    k = next(k for k, e in ev if isinstance(e, PinHitWrong))
    assert k == pytest.approx((20.0 - contact_gap) / 10.0 / DT, abs=3)
    assert pin_sim.T_world_tcp[0, 3] == pytest.approx(peg.x_mm - contact_gap, abs=0.05)
    # Pulled back and driven in again: a second wrong hit.
    _run(pin_sim, [-10.0, 0.0, 0.0, 0.0], 300)
    ev = _run(pin_sim, [10.0, 0.0, 0.0, 0.0], 600)
    assert [e for _, e in ev if isinstance(e, PinHitWrong)] == [PinHitWrong(kind="peg_side", body="peg0")]


def test_pin_onto_the_board_is_a_board_hit(pin_sim: ArmSim, peg_spec: PegBoardSpec) -> None:
    board = peg_spec.board(0)
    pin_sim.load_board(board)
    free = next(h for h in range(9) if h not in peg_spec.arrangements[0])
    x, y = peg_spec.hole_xy(free)
    pin_sim.reset(tcp_mm=(x, y, peg_spec.top_z_mm + 2.0))
    ev = _run(pin_sim, [0.0, 0.0, -10.0, 0.0], 400)
    assert [e for _, e in ev] == [PinHitWrong(kind="board", body="board")]
    assert pin_sim.T_world_tcp[2, 3] == pytest.approx(peg_spec.top_z_mm, abs=0.05)


def test_ring_moved_across_the_wire_touches_and_releases(wire_boards: dict[str, WireBoard], tools: ToolSet) -> None:
    board = wire_boards["w120x90"]
    # Without blocking the ring goes straight through, so both edges of the contact are seen.
    with ArmSim(ArmConfig(block_on_contact=False), tool="ring") as sim:
        sim.load_board(board)
        start = board.points_mm[4].copy()  # on the flat first stretch, ring centred on the wire
        sim.reset(tcp_mm=start)
        ev = _run(sim, [0.0, 0.0, 10.0, 0.0], 1500)
    touches = [(k, e) for k, e in ev if isinstance(e, RingTouchesWire)]
    assert [e for _, e in touches] == [RingTouchesWire(True), RingTouchesWire(False)]
    r_wire, ring = board.wire_diameter_mm / 2, tools.ring
    # The wire meets the inside of the tube after (14 - 2.5) / 2 mm and leaves its outside after
    # inner radius + 2 tube radii + wire radius (+ the release hysteresis).
    on = (ring.inner_diameter_mm / 2 - r_wire) / 10.0 / DT
    off = (ring.inner_diameter_mm / 2 + ring.tube_diameter_mm + r_wire + ContactConfig().release_mm) / 10.0 / DT
    assert touches[0][0] == pytest.approx(on, abs=3)
    assert touches[1][0] == pytest.approx(off, abs=3)


def test_ring_blocked_by_the_wire_slides_instead_of_passing(ring_sim: ArmSim, wire_boards: dict[str, WireBoard]) -> None:
    board = wire_boards["w120x70"]
    ring_sim.load_board(board)
    ring_sim.reset(tcp_mm=board.points_mm[4])
    ev = _run(ring_sim, [0.0, 0.0, -10.0, 0.0], 1500)
    assert [e for _, e in ev if isinstance(e, RingTouchesWire)] == [RingTouchesWire(True)]
    det = WireContacts(board=board, ring=ring_sim.tools.ring, config=ContactConfig())
    assert det.wire_gap_mm(ring_sim.T_world_tcp)[0] > -0.05  # resting on the wire, not through it


def test_plates_start_and_finish(wire_boards: dict[str, WireBoard], tools: ToolSet) -> None:
    board = wire_boards["w120x90"]
    with ArmSim(tool="ring") as sim:
        sim.load_board(board)
        st = sim.reset(tcp_mm=board.start_tcp_mm("a"))
        assert st.events == (RingOnPlate(plate="a", touching=True),)
        ev = _run(sim, [10.0, 0.0, 0.0, 0.0], 300)
        assert [e for _, e in ev] == [RingOnPlate(plate="a", touching=False)]
    # Arriving at the other end (pure numpy detector walked along the wire): plate b is touched.
    det = WireContacts(board=board, ring=tools.ring, config=ContactConfig())
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    events = []
    for x in np.linspace(board.points_mm[-1, 0] - 4.0, board.plates[1].box.lo[0] + 0.5, 60):  # flat end
        T[:3, 3] = board.points_mm[-1] + [x - board.points_mm[-1, 0], 0.0, 0.0]
        events.extend(det.update(T).events)
    assert events == [RingOnPlate(plate="b", touching=True)]


def test_wire_gap_matches_an_independent_brute_force(wire_boards: dict[str, WireBoard], tools: ToolSet) -> None:
    """Closed-form circle distance on resampled wire vs dense ring points against polyline segments."""
    board = wire_boards["w120x70"]
    det = WireContacts(board=board, ring=tools.ring, config=ContactConfig())
    a, b = board.points_mm[:-1], board.points_mm[1:]
    ab = b - a
    rng = np.random.default_rng(5)
    ang = np.linspace(0.0, 2 * np.pi, 2880, endpoint=False)
    checked = 0
    for _ in range(150):
        yaw = rng.uniform(-0.4, 0.4)
        c, s = np.cos(yaw), np.sin(yaw)
        T = np.eye(4)
        T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = board.points_mm[rng.integers(10, len(board.points_mm) - 10)] + rng.uniform(-7.0, 7.0, 3) * [1, 0.3, 1]
        ring_pts = T[:3, 3] + tools.ring.centre_radius_mm * (np.cos(ang)[:, None] * T[:3, 1] + np.sin(ang)[:, None] * T[:3, 2])
        t = np.clip(np.einsum("nmk,mk->nm", ring_pts[:, None] - a[None], ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
        dist = np.linalg.norm(ring_pts[:, None] - (a[None] + t[..., None] * ab[None]), axis=2).min()
        brute = dist - tools.ring.tube_diameter_mm / 2 - board.wire_diameter_mm / 2
        gap = det.wire_gap_mm(T)[0]
        if -0.5 < brute < ContactConfig().query_distance_mm:  # around the touch threshold, where it matters
            checked += 1
            assert gap == pytest.approx(brute, abs=0.01)
        elif brute >= ContactConfig().query_distance_mm:
            assert gap > ContactConfig().touch_mm
        else:
            assert gap < ContactConfig().touch_mm  # deep overlap: still a touch
    assert checked > 10
