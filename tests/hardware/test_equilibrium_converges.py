"""Equilibrium converges for every wrench a foot can apply: 10^5 random wrenches up to 100 N and 10 N*m
(far past the springs' ~4 N travel force and the pitch stop's 2.5 N*m), each solved cold (from home) and
warm (from the previous random wrench's solution, the farthest guess a caller can give).

The solves run in two worker processes (the machine's two cores); each returns how many it solved and
the worst residual of the statics at its solutions, so a wrong answer fails as surely as no answer.
The whole 10^5 (2 x 10^5 solves) took 6 min 42 s here on a loaded 2-core host, all converged; the suite
runs 10^4 of them (about 30-40 s) and `STATION_EQ_WRENCHES=100000` runs them all.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from hardware.pedal.foot import DEFAULT_FOOT
from hardware.pedal.geometry import DEFAULT_GEOMETRY as G
from hardware.pedal.kinematics import guide_lengths
from hardware.pedal.statics import FootWrench, equilibrium, resultant

N_WRENCHES = int(os.environ.get("STATION_EQ_WRENCHES", "10000"))
MAX_FORCE_N = 100.0
MAX_TORQUE_NM = 10.0


def _solve_chunk(seed: int, n: int, with_foot: bool = False) -> tuple[int, float, float]:
    """(solves done, worst force residual N, deepest guide below solid or past its stop mm) over n wrenches,
    cold and warm, on the pedal alone or with the strapped foot."""
    foot = DEFAULT_FOOT if with_foot else None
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
    return done, worst, below


@pytest.mark.parametrize("with_foot", [False, True], ids=["pedal-alone", "strapped-foot"])
def test_equilibrium_converges_for_random_wrenches_up_to_100_n_and_10_nm_cold_and_warm(with_foot: bool) -> None:
    half = N_WRENCHES // 2
    with ProcessPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(_solve_chunk, (13, 14), (half, N_WRENCHES - half), (with_foot, with_foot)))
    assert sum(r[0] for r in results) == 2 * N_WRENCHES
    assert max(r[1] for r in results) < 1e-6, "every answer balances the foot's wrench"
    assert max(r[2] for r in results) < 1e-6, "no guide shorter than solid or longer than its stop"
