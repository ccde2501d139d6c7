"""Equilibrium converges for every wrench a foot can apply: 10^5 random wrenches up to 100 N and 10 N*m
(far past the springs' ~4 N travel force and the pitch stop's 2.5 N*m), each solved cold (from home) and
warm (from the previous random wrench's solution, the farthest guess a caller can give).

The solves run in two worker processes (the machine's two cores); each returns how many it solved and
the worst residual of the statics at its solutions, so a wrong answer fails as surely as no answer.
The whole 10^5, pedal alone and strapped foot (4 x 10^5 solves), took 21 min 52 s on a shared 2-core host,
all converged, none walked in from half the wrench; the suite runs 2 000 of them (10^4 took a minute
of the suite's ten, 4 000 about 25 s) and `STATION_EQ_WRENCHES=100000` runs them all.
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from hardware.pedal.foot import DEFAULT_FOOT
from hardware.pedal.geometry import DEFAULT_GEOMETRY as G
from hardware.pedal.kinematics import guide_lengths
from hardware.pedal.statics import Equilibrium, FootWrench, equilibrium, resultant

pytestmark = [pytest.mark.integration, pytest.mark.slow]  # 2 000 x 2 x 2 solves in two worker processes

N_WRENCHES = int(os.environ.get("STATION_EQ_WRENCHES", "2000"))
MAX_FORCE_N = 100.0
MAX_TORQUE_NM = 10.0


class _WalkIns(logging.Handler):
    """Counts cold solves that had to be walked in from half the wrench (statics._cold's safety net)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.count += "walking it in" in record.getMessage()


def _solve_chunk(seed: int, n: int, with_foot: bool = False) -> tuple[int, float, float, int]:
    """(solves done, worst force residual N, deepest guide below solid or past its stop mm, walk-ins) over n
    wrenches, cold and warm, on the pedal alone or with the strapped foot."""
    foot = DEFAULT_FOOT if with_foot else None
    walk_ins = _WalkIns()
    log = logging.getLogger(equilibrium.__module__)
    log.addHandler(walk_ins)
    log.setLevel(logging.DEBUG)
    rng = np.random.default_rng(seed)
    w = np.column_stack([rng.uniform(-MAX_FORCE_N, MAX_FORCE_N, (n, 2)),
                         rng.uniform(-MAX_TORQUE_NM, MAX_TORQUE_NM, (n, 2))])
    done, worst, below = 0, 0.0, 0.0
    prev = None
    for row in w:
        wrench = FootWrench(*map(float, row))
        for guess in (None, prev):
            eq = equilibrium(wrench, G, guess=guess, foot=foot)
            # statics at the answer: the cells' forces balance the foot (SPEC §4 resultant)
            a = eq.applied
            res = resultant(eq.pose, eq.forces8[:6], G) + np.array([a.fx_n, a.fy_n, a.m_nm])
            worst = max(worst, float(np.max(np.abs(res[:2]))), float(abs(res[2])) * 10.0)
            lengths = guide_lengths(eq.pose, G)
            below = max(below, float(G.solid_length_mm - lengths.min()), float(lengths.max() - G.extension_stop_mm))
            done += 1
        prev = eq
    return done, worst, below, walk_ins.count


@pytest.mark.parametrize("with_foot", [False, True], ids=["pedal-alone", "strapped-foot"])
def test_equilibrium_converges_for_random_wrenches_up_to_100_n_and_10_nm_cold_and_warm(with_foot: bool) -> None:
    half = N_WRENCHES // 2
    with ProcessPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(_solve_chunk, (13, 14), (half, N_WRENCHES - half), (with_foot, with_foot)))
    assert sum(r[0] for r in results) == 2 * N_WRENCHES
    assert max(r[1] for r in results) < 1e-6, "every answer balances the foot's wrench"
    assert max(r[2] for r in results) < 1e-6, "no guide shorter than solid or longer than its stop"
    # The figures for the record (shown with -s): the walk-in from half the wrench is a safety net only.
    print(f"\n{2 * N_WRENCHES} solves, worst residual {max(r[1] for r in results):.2e} N, deepest past a bound "
          f"{max(r[2] for r in results):.2e} mm, walked in from half {sum(r[3] for r in results)}")


# --- the wrench that once cycled: an extension stop beside a solid guide (found at wrench 49 577 of seed 13) ---

STOP_CORNER = FootWrench(-28.88717198068285, -4.005514847725465, -3.008504344948138, 3.4548005919149)
# The random wrench before it in that run: the warm start that run gave it.
PREDECESSOR = FootWrench(25.405043190829375, 97.02358973332755, -1.6256414699512707, 4.611978801720962)


def _potential(pose: np.ndarray, w: FootWrench, foot_pose: tuple[float, float] | None) -> np.ndarray:
    """V = sum k (l_slack - l)^2 / 2 over loaded springs (+ the strapped foot's springs) - foot wrench . q, in
    N*mm: the pedal rests at a minimum of V over the poses its solid lengths and end stops allow."""
    lengths = guide_lengths(pose, G)
    k = G.spring_rate_n_per_mm
    v = 0.5 * k * np.sum(np.where(lengths < G.slack_length_mm, (G.slack_length_mm - lengths) ** 2, 0.0), axis=-1)
    if foot_pose is not None:
        v += 0.5 * DEFAULT_FOOT.lateral_stiffness_n_per_mm * (pose[..., 0] - foot_pose[0]) ** 2
        v += 0.5 * DEFAULT_FOOT.yaw_stiffness_nm_per_rad * 1000.0 * (pose[..., 2] - foot_pose[1]) ** 2
    return v - (w.fx_n * pose[..., 0] + w.fy_n * pose[..., 1] + w.m_nm * 1000.0 * pose[..., 2])


def _check_rest(w: FootWrench, eq: Equilibrium, with_foot: bool) -> None:
    """Balanced, inside the travel, contacts pushing or pulling the right way, and a local minimum of V."""
    a = eq.applied
    np.testing.assert_allclose(resultant(eq.pose, eq.forces8[:6], G) + [a.fx_n, a.fy_n, a.m_nm], 0.0, atol=1e-7)
    lengths = guide_lengths(eq.pose, G)
    assert lengths.min() > G.solid_length_mm - 1e-7 and lengths.max() < G.extension_stop_mm + 1e-7
    assert np.all(eq.strut_n[eq.solid] >= -1e-9) and np.all(eq.strut_n[eq.at_stop] <= 1e-9)
    # 28.9 N sideways is twice the 14.3 N that takes x to its 20 mm limit: some guide must be at a bound.
    assert eq.mode == "isometric" and (eq.solid.any() or eq.at_stop.any())
    foot_pose = DEFAULT_FOOT.commanded_pose(w, G) if with_foot else None
    v0 = _potential(eq.pose, w, foot_pose)
    rng = np.random.default_rng(0)
    poses = eq.pose + rng.normal(size=(2000, 3)) * [0.05, 0.05, 0.05 / 150.0]  # ~0.05 mm at every hinge
    lengths = guide_lengths(poses, G)
    poses = poses[(lengths.min(axis=-1) >= G.solid_length_mm) & (lengths.max(axis=-1) <= G.extension_stop_mm)]
    assert len(poses) > 200  # (the rest are poses the pedal cannot reach)
    lower = _potential(poses, w, foot_pose) < v0 - 1e-9
    assert not lower.any(), f"{w}: {eq.pose} is not a rest pose ({poses[lower][0]} is lower)"


@pytest.mark.parametrize("pitch_nm", [STOP_CORNER.pitch_nm, 0.0])
@pytest.mark.parametrize("with_foot", [False, True], ids=["pedal-alone", "strapped-foot"])
def test_a_stop_beside_a_solid_guide_converges_cold_and_warm_from_its_neighbours(with_foot: bool, pitch_nm: float) -> None:
    foot = DEFAULT_FOOT if with_foot else None
    w = FootWrench(STOP_CORNER.fx_n, STOP_CORNER.fy_n, STOP_CORNER.m_nm, pitch_nm)
    cold = equilibrium(w, G, foot=foot)
    _check_rest(w, cold, with_foot)
    # Neighbours a foot passes on its way there: the same push a little smaller or larger, a newton or a
    # tenth of a N*m off. A small change of load moves the pedal continuously within the same corner, so
    # warm from any of them it ends where the cold solve does.
    near = [FootWrench(s * w.fx_n, s * w.fy_n, s * w.m_nm, pitch_nm) for s in (0.9, 0.99, 1.01, 1.1)]
    near += [FootWrench(w.fx_n + dx, w.fy_n + dy, w.m_nm + dm, pitch_nm)
             for dx, dy, dm in ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 0.1), (0.0, 0.0, -0.1))]
    for n in near:
        warm = equilibrium(w, G, guess=equilibrium(n, G, foot=foot), foot=foot)
        _check_rest(w, warm, with_foot)
        np.testing.assert_allclose(warm.pose, cold.pose, atol=1e-7)
    # The random run's own warm start (a push of 100 N the other way) and home: a rest pose, whichever.
    for guess in (equilibrium(PREDECESSOR, G, foot=foot), equilibrium(FootWrench(), G, foot=foot)):
        _check_rest(w, equilibrium(w, G, guess=guess, foot=foot), with_foot)
