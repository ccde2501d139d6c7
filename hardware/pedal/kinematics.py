"""Kinematics of the pedal's 6-RPR planar mechanism: guide lengths from a pose, a pose from lengths.

The station turns cell forces into guide lengths (Hooke) and needs the pose to know the springs'
directions; the virtual pedal needs the lengths of a pose. Pose = (x_mm, y_mm, yaw_rad) of the pedal
centre C in the base frame {O}, yaw anticlockwise seen from above (SPEC §3).

Loop closure (report Eq. 1): with B_i in the world = p + R(phi) b_i, the guide vector from A_i to B_i is
d_i = p + R b_i - a_i and l_i = |d_i|. Eq. 1 writes l_i = a_i - R b_i - p, the same vector reversed, so
its norm is the same length. The report's closed-form inverse is not used (SPEC §4: wrong sign of y,
about 9% off in x); forward kinematics is a damped Gauss-Newton on the six equations, started from the
linearisation at home.
"""

from __future__ import annotations

import logging
import math
from functools import lru_cache

import numpy as np

from .geometry import DEFAULT_GEOMETRY, PedalGeometry

logger = logging.getLogger(__name__)

__all__ = [
    "guide_jacobian",
    "guide_lengths",
    "guide_vectors",
    "forward_kinematics",
    "in_workspace",
    "translation_range",
    "yaw_range",
]


def _world_lever(yaw: np.ndarray, geom: PedalGeometry) -> np.ndarray:
    """R(phi) b_i, shape (..., 6, 2): the pedal points relative to C, rotated into {O}."""
    c = np.cos(yaw)[..., None]
    s = np.sin(yaw)[..., None]
    bx, by = geom.b_mm[:, 0], geom.b_mm[:, 1]
    return np.stack([c * bx - s * by, s * bx + c * by], axis=-1)


def guide_vectors(pose: np.ndarray, geom: PedalGeometry = DEFAULT_GEOMETRY) -> tuple[np.ndarray, np.ndarray]:
    """Vectors A_i -> B_i (..., 6, 2) in mm and the lever arms R b_i (..., 6, 2) for poses (..., 3)."""
    pose = np.asarray(pose, dtype=float)
    if pose.shape[-1:] != (3,):
        raise ValueError(f"pose must have shape (..., 3) = (x_mm, y_mm, yaw_rad), got {pose.shape}")
    lever = _world_lever(pose[..., 2], geom)
    d = pose[..., None, :2] + lever - geom.a_mm
    return d, lever


def guide_lengths(pose: np.ndarray, geom: PedalGeometry = DEFAULT_GEOMETRY) -> np.ndarray:
    """Hinge-to-hinge lengths l_i = |p + R(phi) b_i - a_i| (mm), shape (..., 6), for poses (..., 3)."""
    d, _ = guide_vectors(pose, geom)
    return np.sqrt(np.einsum("...k,...k->...", d, d))


def guide_jacobian(pose: np.ndarray, geom: PedalGeometry = DEFAULT_GEOMETRY) -> np.ndarray:
    """d l_i / d(x, y, yaw), shape (..., 6, 3): rows (u_x, u_y, (R b_i x u_i)_z) with u_i = unit A_i -> B_i.

    The same rows, times the spring forces, give the springs' wrench on the pedal (virtual work):
    W = J^T F with the moment in N*mm.
    """
    d, lever = guide_vectors(pose, geom)
    length = np.sqrt(np.einsum("...k,...k->...", d, d))
    u = d / length[..., None]
    moment_arm = lever[..., 0] * u[..., 1] - lever[..., 1] * u[..., 0]
    return np.concatenate([u, moment_arm[..., None]], axis=-1)


_Guide = tuple[float, float, float, float]  # ax, ay, bx, by
_GuideState = tuple[float, float, float, float, float]  # length, ux, uy, arm = Rb x u, along = Rb . u


@lru_cache(maxsize=16)
def _guide_table(geom: PedalGeometry) -> tuple[_Guide, ...]:
    return tuple(
        (float(a[0]), float(a[1]), float(b[0]), float(b[1])) for a, b in zip(geom.a_mm, geom.b_mm, strict=True)
    )


def _state(q: list[float], pts: tuple[_Guide, ...]) -> list[_GuideState]:
    x, y, phi = q
    c, s = math.cos(phi), math.sin(phi)
    out = []
    for ax, ay, bx, by in pts:
        lx = c * bx - s * by
        ly = s * bx + c * by
        dx = x + lx - ax
        dy = y + ly - ay
        length = math.sqrt(dx * dx + dy * dy)
        ux, uy = dx / length, dy / length
        out.append((length, ux, uy, lx * uy - ly * ux, lx * ux + ly * uy))
    return out


def _det3(m: list[list[float]]) -> float:
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


def pose_state(
    x_mm: float, y_mm: float, yaw_rad: float, geom: PedalGeometry = DEFAULT_GEOMETRY
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pose's lengths (6,), unit vectors A_i -> B_i (6, 2) and lever arms R b_i (6, 2).

    The same maths as `guide_vectors` with as few numpy calls as possible (for one-pose callers).
    """
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    b = geom.b_mm
    lever = b @ np.array([[c, s], [-s, c]])  # rows R b_i
    d = lever + (np.array([x_mm, y_mm]) - geom.a_mm)
    length = np.sqrt(np.einsum("ik,ik->i", d, d))
    return length, d / length[:, None], lever


def _jacobian_rows(u: np.ndarray, lever: np.ndarray) -> np.ndarray:
    """(6, 3) rows (u_x, u_y, lever x u) of one pose."""
    jac = np.empty((6, 3))
    jac[:, :2] = u
    jac[:, 2] = lever[:, 0] * u[:, 1] - lever[:, 1] * u[:, 0]
    return jac


@lru_cache(maxsize=16)
def _home_pinv(geom: PedalGeometry) -> np.ndarray:
    """Pseudo-inverse of the home Jacobian: the linearised inverse used as the starting guess."""
    pinv = np.linalg.pinv(guide_jacobian(np.zeros(3), geom))
    pinv.setflags(write=False)
    return pinv


def forward_kinematics(
    lengths: np.ndarray,
    geom: PedalGeometry = DEFAULT_GEOMETRY,
    *,
    guess: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    tol_mm: float = 1e-9,
    max_iter: int = 30,
) -> np.ndarray:
    """Pose(s) (..., 3) = (x_mm, y_mm, yaw_rad) whose guide lengths best match `lengths` (..., 6).

    Weighted least squares on l_i(pose) - lengths_i, solved by Levenberg-Marquardt (Gauss-Newton with
    a damping that grows only when a step fails). `guess` defaults to the linearisation at home
    (pinv of the home Jacobian applied to the length change), within about 1.4 mm over the workspace,
    so a few iterations reach `tol_mm`. `weights` (..., 6) >= 0 lets callers drop guides
    whose length is unknown (a slack spring); at least three independent guides must keep weight.
    """
    lengths = np.asarray(lengths, dtype=float)
    if lengths.shape[-1:] != (6,):
        raise ValueError(f"lengths must have shape (..., 6), got {lengths.shape}")
    batch = lengths.shape[:-1]
    if not batch:
        return _forward_single(lengths, geom, guess=guess, weights=weights, tol_mm=tol_mm, max_iter=max_iter)
    target = lengths.reshape(-1, 6)
    w = np.ones_like(target) if weights is None else np.broadcast_to(weights, lengths.shape).reshape(-1, 6)
    if guess is None:
        q = (target - geom.home_length_mm) @ _home_pinv(geom).T
    else:
        q = np.broadcast_to(np.asarray(guess, dtype=float), batch + (3,)).reshape(-1, 3).copy()
    # Scale yaw by a typical lever (mm) so the normal equations are well conditioned.
    scale = np.array([1.0, 1.0, 1.0 / 150.0])
    mu = np.full(q.shape[0], 1e-6)
    eye = np.eye(3)

    def cost(qq: np.ndarray, rows: np.ndarray | slice) -> tuple[np.ndarray, np.ndarray]:
        r = guide_lengths(qq, geom) - target[rows]
        return r, np.sum(w[rows] * r * r, axis=-1)

    r, c = cost(q, slice(None))
    active = np.ones(q.shape[0], dtype=bool)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        jac = guide_jacobian(q[idx], geom) * scale  # columns in mm per scaled unit
        wj = jac * w[idx, :, None]
        jtj = np.einsum("nik,nil->nkl", wj, jac)
        jtr = np.einsum("nik,ni->nk", wj, r[idx])
        diag = np.einsum("nkk->nk", jtj)[..., None] * eye
        step = -np.linalg.solve(jtj + mu[idx, None, None] * (diag + 1e-12 * eye), jtr[..., None])[..., 0]
        step *= scale
        trial = q[idx] + step
        r_t, c_t = cost(trial, idx)
        better = c_t <= c[idx]
        ok = idx[better]
        q[ok], r[ok], c[ok] = trial[better], r_t[better], c_t[better]
        mu[ok] = np.maximum(mu[ok] / 4.0, 1e-9)
        mu[idx[~better]] *= 8.0
        small = np.max(np.abs(step[:, :2]), axis=-1) + 150.0 * np.abs(step[:, 2]) < tol_mm
        active[idx[small & better]] = False
        active[idx[~better & (mu[idx] > 1e8)]] = False  # cannot improve further (inconsistent lengths)
    return q.reshape(batch + (3,))


def _forward_single(
    target: np.ndarray,
    geom: PedalGeometry,
    *,
    guess: np.ndarray | None,
    weights: np.ndarray | None,
    tol_mm: float,
    max_iter: int,
) -> np.ndarray:
    """Gauss-Newton with step halving for one set of lengths, on Python floats (per-sample callers)."""
    pts = _guide_table(geom)
    tgt = [float(v) for v in target]
    w = [1.0] * 6 if weights is None else [float(v) for v in np.asarray(weights, dtype=float).reshape(6)]
    start = (target - geom.home_length_mm) @ _home_pinv(geom).T if guess is None else np.asarray(guess, float)
    q = [float(v) for v in start]

    def cost(st: list[_GuideState]) -> float:
        return sum(wi * (g[0] - ti) ** 2 for g, ti, wi in zip(st, tgt, w, strict=True))

    st = _state(q, pts)
    c = cost(st)
    for _ in range(max_iter):
        axx = axy = axm = ayy = aym = amm = bx = by = bm = 0.0
        for (length, ux, uy, arm, _along), ti, wi in zip(st, tgt, w, strict=True):
            r = wi * (length - ti)
            axx += wi * ux * ux
            axy += wi * ux * uy
            axm += wi * ux * arm
            ayy += wi * uy * uy
            aym += wi * uy * arm
            amm += wi * arm * arm
            bx -= r * ux
            by -= r * uy
            bm -= r * arm
        a = [[axx, axy, axm], [axy, ayy, aym], [axm, aym, amm]]
        det = _det3(a)
        if det <= 0.0:
            raise ValueError("forward kinematics needs at least three independent guides with weight")
        step = []
        for j in range(3):
            aj = [row[:] for row in a]
            for r_, val in zip(aj, (bx, by, bm), strict=True):
                r_[j] = val
            step.append(_det3(aj) / det)
        for _halving in range(30):
            trial = [q[0] + step[0], q[1] + step[1], q[2] + step[2]]
            st_t = _state(trial, pts)
            c_t = cost(st_t)
            if c_t <= c:
                break
            step = [0.5 * v for v in step]
        else:
            break  # no descent left: inconsistent lengths, q is the least-squares fit
        q, st, c = trial, st_t, c_t
        if abs(step[0]) + abs(step[1]) + 150.0 * abs(step[2]) < tol_mm:
            break
    return np.array(q)


def in_workspace(pose: np.ndarray, geom: PedalGeometry = DEFAULT_GEOMETRY, *, tol_mm: float = 0.0) -> np.ndarray:
    """True where no guide is shorter than its solid length or longer than its extension stop."""
    lengths = guide_lengths(pose, geom)
    return np.all(
        (lengths >= geom.solid_length_mm - tol_mm) & (lengths <= geom.extension_stop_mm + tol_mm), axis=-1
    )


def _boundary(
    point: np.ndarray, direction: np.ndarray, geom: PedalGeometry, *, step: float, limit: float, tol: float
) -> float:
    """Distance along `direction` from `point` (inside) to the first pose where a guide goes solid or
    reaches its extension stop."""

    def margin(t: float) -> float:
        lengths = guide_lengths(point + t * direction, geom)
        return float(min(np.min(lengths) - geom.solid_length_mm, geom.extension_stop_mm - np.max(lengths)))

    if margin(0.0) < 0:
        raise ValueError(
            f"pose {point.tolist()} is outside the workspace (a guide is shorter than solid or past its stop)"
        )
    lo, t = 0.0, step
    while margin(t) >= 0:
        lo, t = t, t + step
        if t > limit:
            return math.inf
    hi = t
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if margin(mid) >= 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def translation_range(
    geom: PedalGeometry = DEFAULT_GEOMETRY,
    *,
    axis: int = 0,
    yaw_rad: float = 0.0,
    other_mm: float = 0.0,
    tol_mm: float = 1e-9,
) -> tuple[float, float]:
    """(min, max) of x (axis=0) or y (axis=1) in mm, at a given yaw and other coordinate, before a
    guide goes solid, walking out from the given line's point at 0 mm (Table 3, Fig. 22)."""
    if axis not in (0, 1):
        raise ValueError("axis must be 0 (x) or 1 (y)")
    start = np.array([0.0, 0.0, yaw_rad])
    start[1 - axis] = other_mm
    e = np.zeros(3)
    e[axis] = 1.0
    hi = _boundary(start, e, geom, step=0.5, limit=200.0, tol=tol_mm)
    lo = _boundary(start, -e, geom, step=0.5, limit=200.0, tol=tol_mm)
    return -lo, hi


def yaw_range(
    geom: PedalGeometry = DEFAULT_GEOMETRY, *, x_mm: float = 0.0, y_mm: float = 0.0, tol_rad: float = 1e-12
) -> tuple[float, float]:
    """(min, max) yaw in rad at a fixed centre position before a guide goes solid (Table 3)."""
    start = np.array([x_mm, y_mm, 0.0])
    e = np.array([0.0, 0.0, 1.0])
    hi = _boundary(start, e, geom, step=math.radians(0.5), limit=math.pi / 2, tol=tol_rad)
    lo = _boundary(start, -e, geom, step=math.radians(0.5), limit=math.pi / 2, tol=tol_rad)
    return -lo, hi
