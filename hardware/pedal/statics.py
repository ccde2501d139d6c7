"""Statics of the pedal: spring forces, the foot's command wrench from the 8 cells, and equilibrium.

Two directions of use:
- station (cells -> command): `command_wrench` / `command_from_tared` turn the eight cell forces into the
  foot's wrench (Fx, Fy, Fz, M) with SPEC §3 signs. This is the report's statics mapping (3.7, 4.3)
  with Eq. (3)'s sign corrected (SPEC §4).
- virtual pedal (foot wrench -> cells): `equilibrium` finds where the pedal comes to rest under a foot
  wrench and what the eight cells read, in both the elastic mode and the isometric mode where guides
  are solid and the pitch is at its stop (3.4, 3.7.2).

Units inside: mm, N, rad, moments in N*mm; the public wrench moment and torques are N*m.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Literal

import numpy as np

from .geometry import DEFAULT_GEOMETRY, PedalGeometry
from .kinematics import _jacobian_rows, forward_kinematics, guide_jacobian, pose_state

logger = logging.getLogger(__name__)

__all__ = [
    "Equilibrium",
    "EquilibriumError",
    "FootWrench",
    "command_from_tared",
    "command_matrix",
    "command_wrench",
    "equilibrium",
    "implied_lengths",
    "pitch_cells",
    "resultant",
    "spring_forces",
]

MM_PER_M = 1000.0


def spring_forces(lengths: np.ndarray, geom: PedalGeometry = DEFAULT_GEOMETRY) -> np.ndarray:
    """Compression spring forces (N), (..., 6), for guide lengths (..., 6) in mm.

    F_i = F0 + k (l0 - l_i) between solid and slack; 0 when the guide is longer than the slack length
    (the spring is at its free length and nothing pushes). A length below solid is impossible; it is
    read as solid, which gives the spring's force at solid (9.6 N). A cell on a solid guide can read
    more than that (the strut carries the rest of the load): `equilibrium` gives that reading.
    """
    length = np.maximum(np.asarray(lengths, dtype=float), geom.solid_length_mm)
    force = geom.preload_n + geom.spring_rate_n_per_mm * (geom.home_length_mm - length)
    return np.where(length > geom.slack_length_mm, 0.0, force)


def implied_lengths(forces6: np.ndarray, geom: PedalGeometry = DEFAULT_GEOMETRY) -> np.ndarray:
    """Guide lengths (mm) implied by cell forces through Hooke's law, clamped to [solid, slack].

    l_i = l0 - (F_i - F0) / k: a harder-pressed spring is shorter. (Report Eq. 3 has + here; SPEC §4.)
    A reading above the solid force means a solid guide (its length is the solid length); a reading of
    0 or less means a slack guide whose length is only known to be at least the slack length.
    """
    forces6 = np.asarray(forces6, dtype=float)
    length = geom.home_length_mm - (forces6 - geom.preload_n) / geom.spring_rate_n_per_mm
    return np.clip(length, geom.solid_length_mm, geom.slack_length_mm)


def resultant(pose: np.ndarray, forces6: np.ndarray, geom: PedalGeometry = DEFAULT_GEOMETRY) -> np.ndarray:
    """The springs' wrench on the pedal, (..., 3) = (Fx N, Fy N, M N*m about C, anticlockwise +).

    Each spring pushes the pedal along u_i = unit(A_i -> B_i); M = sum (R b_i x F_i u_i) . z.
    """
    jac = guide_jacobian(pose, geom)
    wrench = np.einsum("...i,...ik->...k", np.asarray(forces6, dtype=float), jac)
    return wrench * np.array([1.0, 1.0, 1.0 / MM_PER_M])


def pitch_cells(pitch_nm: float, geom: PedalGeometry = DEFAULT_GEOMETRY) -> tuple[float, float, float, bool]:
    """(pitch_rad, F7, F8, at_stop) for a foot pitch torque (N*m, toe up +).

    Model (the report gives no numbers, see PedalGeometry): two antagonistic torsion springs, each
    bearing on its cell at `pitch_lever_mm` from the axis. Toe up winds the toe-side spring up and
    relieves the heel side, so F7 rises and F8 falls by the same amount and Fz = dF7 - dF8 > 0
    (SPEC §3). At the stop the angle stops; the stop block sits behind the loaded spring's cell, so
    the extra torque flows through that cell (it keeps reading the rising torque, like a solid guide)
    while the relieved spring keeps its deflection. In both modes Fz = pitch torque / lever arm.
    """
    lever_m = geom.pitch_lever_mm / MM_PER_M
    stop_torque = geom.pitch_torque_at_stop_nm
    spring_torque = min(max(pitch_nm, -stop_torque), stop_torque)
    pitch = spring_torque / geom.pitch_stiffness_nm_per_rad
    half = 0.5 * spring_torque / lever_m
    extra = (pitch_nm - spring_torque) / lever_m  # through the stop, into the loaded cell
    f7 = geom.pitch_preload_n + half + max(extra, 0.0)
    f8 = geom.pitch_preload_n - half + max(-extra, 0.0)
    return pitch, f7, f8, abs(pitch_nm) > stop_torque


def command_wrench(
    forces8_abs: np.ndarray, geom: PedalGeometry = DEFAULT_GEOMETRY, *, pose: np.ndarray | None = None
) -> np.ndarray:
    """The foot's command wrench (..., 4) = (Fx N, Fy N, Fz N, M N*m) from absolute cell forces (..., 8).

    (Fx, Fy, M) = -(springs' resultant): the foot's wrench balances the springs (3.7.1), so a push to
    the right gives Fx > 0 (SPEC §3). The springs' directions need the pose: unless given, it comes
    from forward kinematics of the lengths the cells imply (`implied_lengths`); slack guides (length
    unknown) are left out of that fit. Fz = (F7 - preload) - (F8 - preload), the pitch torque over the
    lever arm. Readings are used as given (no clipping), so noise passes through linearly.
    """
    forces8 = np.asarray(forces8_abs, dtype=float)
    if forces8.shape[-1:] != (8,):
        raise ValueError(f"cell forces must have shape (..., 8) = F1..F8, got {forces8.shape}")
    f6 = forces8[..., :6]
    if pose is None:
        lengths = implied_lengths(f6, geom)
        known = lengths < geom.slack_length_mm
        weights = np.where(np.sum(known, axis=-1, keepdims=True) >= 3, known, True).astype(float)
        pose = forward_kinematics(lengths, geom, weights=weights)
    planar = -resultant(pose, f6, geom)
    rest = geom.pitch_preload_n
    fz = (forces8[..., 6] - rest) - (forces8[..., 7] - rest)
    return np.stack([planar[..., 0], planar[..., 1], fz, planar[..., 2]], axis=-1)


def command_from_tared(tared8: np.ndarray, geom: PedalGeometry = DEFAULT_GEOMETRY) -> np.ndarray:
    """`command_wrench` of tared readings (deviations from rest): adds the rest forces back first."""
    return command_wrench(geom.rest_forces_n + np.asarray(tared8, dtype=float), geom)


@lru_cache(maxsize=16)
def command_matrix(geom: PedalGeometry = DEFAULT_GEOMETRY) -> np.ndarray:
    """(8, 4) matrix C with command ~= tared8 @ C: `command_from_tared` linearised at home.

    Small cell changes dF move the pedal by dq = -pinv(J0) dF / k and turn the springs, so the
    resultant changes by J0^T dF + Kg dq, with Kg = sum F0 H_i the preload's geometric stiffness (the
    F0/l terms). Exact to first order; use it for bulk conversion of recordings that stay near home.
    Its error grows with the squared displacement (see docs/mechanics.md for figures).
    """
    jac = guide_jacobian(np.zeros(3), geom)
    k_geo = _geometric_stiffness(np.zeros(3), np.full(6, geom.preload_n), geom)
    d_wrench = jac.T - k_geo @ np.linalg.pinv(jac) / geom.spring_rate_n_per_mm  # (3, 6) per dF
    out = np.zeros((8, 4))
    out[:6, 0] = -d_wrench[0]
    out[:6, 1] = -d_wrench[1]
    out[:6, 3] = -d_wrench[2] / MM_PER_M
    out[6, 2], out[7, 2] = 1.0, -1.0
    out.setflags(write=False)
    return out


def _geometric_stiffness(pose: np.ndarray, tension: np.ndarray, geom: PedalGeometry) -> np.ndarray:
    """sum_i t_i d^2 l_i / dq^2 (3, 3) in N per mm / N*mm per rad: the turning of loaded guides."""
    length, u, lever = pose_state(float(pose[0]), float(pose[1]), float(pose[2]), geom)
    return _hessian_sum(length, u, lever, tension)


def _hessian_sum(length: np.ndarray, u: np.ndarray, lever: np.ndarray, tension: np.ndarray) -> np.ndarray:
    # d^2 l / dq^2 = v v^T / l - e3 e3^T (R b . u), v = (-u_y, u_x, R b . u): the guide's transverse
    # motion turns it (v v^T / l) and rotating R b along itself shortens the guide (the e3 term).
    along = lever[:, 0] * u[:, 0] + lever[:, 1] * u[:, 1]
    v = np.empty((6, 3))
    v[:, 0] = -u[:, 1]
    v[:, 1] = u[:, 0]
    v[:, 2] = along
    out = (v.T * (tension / length)) @ v
    out[2, 2] -= float(tension @ along)
    return out


def _positive_on_free_directions(hess: np.ndarray, g_act: np.ndarray, metric: np.ndarray) -> np.ndarray:
    """Add tau * diag(metric) to `hess` until it is positive definite on the null space of the contacts.

    Inside the stable workspace this is a no-op (the springs' Hessian is positive there); where the
    springs are unstable it turns Newton into a downhill step instead of a step towards a saddle.
    """
    if g_act.shape[0] == 0:
        z = None
    else:
        _, sv, vt = np.linalg.svd(g_act)
        rank = int(np.sum(sv > 1e-9 * max(sv[0], 1.0)))
        if rank >= 3:
            return hess
        z = vt[rank:].T
    dmat = np.diag(metric)
    tau = 0.0
    base = float(np.max(np.abs(np.diag(hess)) / metric)) * 1e-3 + 1e-6
    for _ in range(30):
        trial = hess + tau * dmat
        reduced = trial if z is None else z.T @ trial @ z
        try:
            np.linalg.cholesky(reduced)
            return trial
        except np.linalg.LinAlgError:
            tau = base if tau == 0.0 else tau * 4.0
    return hess + tau * dmat


@dataclass(frozen=True, slots=True)
class FootWrench:
    """External wrench of the foot on the pedal, SPEC §3 signs: +x right, +y forward, M anticlockwise
    seen from above (supination), pitch toe up. Forces in N, torques in N*m."""

    fx_n: float = 0.0
    fy_n: float = 0.0
    m_nm: float = 0.0
    pitch_nm: float = 0.0


Mode = Literal["elastic", "isometric"]


@dataclass(frozen=True, slots=True)
class Equilibrium:
    """Where the pedal rests under a foot wrench and what the eight cells read."""

    pose: np.ndarray  # (x_mm, y_mm, yaw_rad) of the pedal centre C in {O}
    pitch_rad: float  # treadle angle, toe up +
    forces8: np.ndarray  # absolute cell readings F1..F8 in N
    mode: Mode  # "isometric" when a guide is solid or the pitch is at its stop
    solid: np.ndarray  # (6,) bool, guides at solid length carrying strut force
    pitch_at_stop: bool
    strut_n: np.ndarray = field(default_factory=lambda: np.zeros(6))  # force above the spring's, N
    iterations: int = 0  # Newton iterations used (diagnostics)


class EquilibriumError(RuntimeError):
    """The equilibrium solve did not converge (a wrench far outside anything a foot can apply)."""


def equilibrium(
    wrench: FootWrench,
    geom: PedalGeometry = DEFAULT_GEOMETRY,
    *,
    guess: Equilibrium | np.ndarray | None = None,
    tol_n: float = 1e-9,
    max_iter: int = 80,
) -> Equilibrium:
    """Rest pose and cell readings under the foot wrench (elastic or isometric).

    Planar part: the pedal rests at a local minimum of the potential V(q) = sum_i E_i(l_i(q)) - W_foot . q
    (spring energies E_i = k (l_slack - l)^2 / 2, zero when slack) subject to l_i(q) >= l_solid. Its KKT
    conditions are the statics: J(q)^T (F_spring(q) + lambda) + W_foot = 0 with strut forces lambda_i >= 0
    on the solid guides S and lambda_i (l_i - l_solid) = 0 (a complementarity problem). Solved by a
    primal active-set SQP: Newton steps on the KKT system of the current S (Hessian made positive on
    the free directions where the springs are unstable, so every step goes downhill), a step that would
    take another guide below solid is cut at the boundary and that guide joins S, and at convergence a
    strut with lambda < 0 (pulling) leaves S. Each solid guide is a one-sided rigid strut in series with
    its cell, which reads spring-at-solid + lambda. Minimising (not just zeroing the residual) matters:
    in the workspace's far lobes (yaw beyond ~12.4 degrees with |y| ~ 20-35 mm) the springs are unstable
    and a residual-only Newton cycles. Pitch is linear up to the stop (`pitch_cells`).

    Pass the previous result as `guess` at control rate: it starts from that pose and active set (the
    pedal's history, as in the real device) and usually needs one or two iterations.
    """
    w_ext = np.array([wrench.fx_n, wrench.fy_n, wrench.m_nm * MM_PER_M])
    if not np.all(np.isfinite(w_ext)) or not math.isfinite(wrench.pitch_nm):
        raise ValueError(f"foot wrench must be finite, got {wrench}")
    solid_len, slack_len = geom.solid_length_mm, geom.slack_length_mm
    k = geom.spring_rate_n_per_mm
    q = np.zeros(3)
    active = np.zeros(6, dtype=bool)
    lam = np.zeros(6)
    if isinstance(guess, Equilibrium):
        q, active = np.array(guess.pose, dtype=float), np.array(guess.solid, dtype=bool)
        lam = np.where(active, guess.strut_n, 0.0)
    elif guess is not None:
        q = np.array(guess, dtype=float)
    length, u, lever = pose_state(q[0], q[1], q[2], geom)
    if np.any(length < solid_len - 1e-6):
        q, active, lam = np.zeros(3), np.zeros(6, dtype=bool), np.zeros(6)  # impossible guess: go home
        length, u, lever = pose_state(0.0, 0.0, 0.0, geom)

    def potential(length_: np.ndarray, q_: np.ndarray) -> float:
        stretch = np.minimum(length_ - slack_len, 0.0)
        return float(0.5 * k * (stretch @ stretch) - w_ext @ q_)

    # Residual scaling: N for forces, N*mm / 100 for the moment; yaw measured at a 150 mm lever.
    res_scale = np.array([1.0, 1.0, 0.01])
    metric = np.array([1.0, 1.0, 150.0**2])
    tol_len = tol_n / k
    iterations = 0
    while True:
        iterations += 1
        if iterations > max_iter:
            raise EquilibriumError(f"pedal equilibrium did not converge for {wrench} in {max_iter} iterations")
        jac = _jacobian_rows(u, lever)
        elastic = length <= slack_len
        spring = np.where(elastic, k * (slack_len - length), 0.0)
        grad = -(spring @ jac) - w_ext  # dV/dq
        idx = np.flatnonzero(active)
        g_act = jac[idx]
        gap = length[idx] - solid_len
        stationarity = grad - lam[idx] @ g_act  # = -(spring wrench + strut wrench + foot wrench)
        if np.all(np.abs(stationarity * res_scale) < tol_n) and np.all(np.abs(gap) < tol_len):
            if idx.size and lam[idx].min() < -tol_n:
                drop = idx[np.argmin(lam[idx])]
                active[drop], lam[drop] = False, 0.0
                continue
            break
        # Hessian of the Lagrangian V - sum lambda (l - l_solid), in mm / rad.
        hess = (jac.T * np.where(elastic, k, 0.0)) @ jac - _hessian_sum(length, u, lever, spring + lam)
        hess = _positive_on_free_directions(hess, g_act, metric)
        m = idx.size
        kkt = np.zeros((3 + m, 3 + m))
        kkt[:3, :3] = hess
        kkt[:3, 3:] = -g_act.T
        kkt[3:, :3] = g_act
        rhs = -np.concatenate([grad, gap])
        if m <= 3:
            try:
                sol = np.linalg.solve(kkt, rhs)
            except np.linalg.LinAlgError:
                sol = np.linalg.lstsq(kkt, rhs, rcond=1e-12)[0]
        else:  # more contacts than freedoms: strut forces are not unique, take the least-norm split
            sol = np.linalg.lstsq(kkt, rhs, rcond=1e-12)[0]
        dq, lam_new = sol[:3], sol[3:]
        # Cut the step where a free guide would pass its solid length (first-order prediction); that
        # guide joins the active set.
        pred = length + jac @ dq
        hits = ~active & (pred < solid_len) & (length > pred)
        ratios = np.where(hits, (length - solid_len) / np.where(hits, length - pred, 1.0), np.inf)
        alpha = min(float(ratios.min()), 1.0)
        if alpha < 1.0:
            alpha = max(alpha, 0.0)
            q = q + alpha * dq
            lam[idx] += alpha * (lam_new - lam[idx])
            active |= hits & (ratios <= alpha + 1e-9)
            length, u, lever = pose_state(q[0], q[1], q[2], geom)
        else:
            # l1 merit V + rho sum |gap|: the SQP step is downhill on it when rho > max |lambda|.
            rho = 2.0 * float(np.max(np.abs(lam_new), initial=0.0)) + 1.0
            merit0 = potential(length, q) + rho * float(np.sum(np.abs(gap)))
            slope = float(grad @ dq) - rho * float(np.sum(np.abs(gap)))
            for _ in range(40):
                q_t = q + alpha * dq
                length_t, u_t, lever_t = pose_state(q_t[0], q_t[1], q_t[2], geom)
                merit = potential(length_t, q_t) + rho * float(np.sum(np.abs(length_t[idx] - solid_len)))
                if merit <= merit0 + 1e-4 * alpha * min(slope, 0.0) + 1e-12 * (1.0 + abs(merit0)):
                    break
                alpha *= 0.5
            q, length, u, lever = q_t, length_t, u_t, lever_t
            lam[idx] += alpha * (lam_new - lam[idx])
        # Curvature can still carry a free guide slightly past solid: make it a contact.
        active |= length < solid_len - tol_len

    pitch, f7, f8, at_stop = pitch_cells(wrench.pitch_nm, geom)
    spring = np.where(length <= slack_len, k * (slack_len - length), 0.0)
    strut = np.where(active, lam, 0.0)
    forces8 = np.empty(8)
    forces8[:6] = spring + strut
    forces8[6], forces8[7] = f7, f8
    isometric = bool(active.any()) or at_stop
    return Equilibrium(
        pose=q,
        pitch_rad=pitch,
        forces8=forces8,
        mode="isometric" if isometric else "elastic",
        solid=active.copy(),
        pitch_at_stop=at_stop,
        strut_n=strut,
        iterations=iterations,
    )
