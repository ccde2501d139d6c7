"""The measures on trajectories whose values are known: a polyline's length, a minimum-jerk reach's LDLJ
(an analytic constant), the smoothness trends the definitions promise, and idle time of known commands."""

from __future__ import annotations

import math

import numpy as np

from app.measures import (
    SmoothnessConfig,
    idle_time,
    ldlj,
    path_length,
    smoothness,
    sparc,
    trial_measures,
)

# Minimum-jerk speed v = A/T·30τ²(1-τ)², peak 1.875 A/T; ∫(d²v/dt²)² dt = 720 A²/T⁵, so the dimensionless
# jerk T³/v_peak² · ∫ = 720 / 1.875² whatever A and T (Hogan & Sternad 2009).
MIN_JERK_LDLJ = -math.log(720 / 1.875**2)


def min_jerk(amplitude_mm: float, duration_s: float, fs_hz: float, *, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(0.0, duration_s + 0.5 / fs_hz, 1.0 / fs_hz)
    tau = t / duration_s
    x = amplitude_mm * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    p = np.zeros((len(t), 3))
    p[:, axis] = x
    return t, p


def test_path_length_of_a_known_polyline() -> None:
    # (0,0,0) -> (3,4,0) -> (3,4,12): 5 + 12 mm, with a NaN row (not recorded) skipped
    p = np.array([[0, 0, 0], [3, 4, 0], [np.nan, np.nan, np.nan], [3, 4, 12]], float)
    assert path_length(p) == 17.0
    t, reach = min_jerk(80.0, 1.0, 1000)
    assert abs(path_length(reach) - 80.0) < 1e-9  # a monotonic reach travels its amplitude


def test_min_jerk_ldlj_is_the_analytic_constant() -> None:
    for amplitude, duration in ((10.0, 1.0), (120.0, 1.0), (120.0, 3.0)):
        t, p = min_jerk(amplitude, duration, 1000)
        v = np.linalg.norm(np.gradient(p, 1e-3, axis=0), axis=1)
        assert abs(ldlj(v, 1000) - MIN_JERK_LDLJ) < 0.02
        # through the station's resampling and 10 Hz low-pass: close to it (the filter rounds the jerk)
        _, jerk, peak = smoothness(t, p)
        assert abs(jerk - MIN_JERK_LDLJ) < 0.15
        assert abs(peak - 1.875 * amplitude / duration) < 0.01 * amplitude / duration


def test_smoothness_is_dimensionless_and_falls_with_submovements() -> None:
    t, p = min_jerk(50.0, 1.0, 1000)
    s1, l1, _ = smoothness(t, p)
    s_big, l_big, _ = smoothness(t, p * 4)  # amplitude: no change at all
    assert abs(s_big - s1) < 1e-9 and abs(l_big - l1) < 1e-9
    t3, p3 = min_jerk(50.0, 3.0, 1000)  # duration: no change beyond the resampling's
    s3, l3, _ = smoothness(t3, p3)
    assert abs(s3 - s1) < 0.01 and abs(l3 - l1) < 0.15
    # the same distance in two and in four reaches with rests between: less smooth each time
    previous = (s1, l1)
    for pieces in (2, 4):
        tt, pp, t0, x0 = [], [], 0.0, 0.0
        for _ in range(pieces):
            ts, ps = min_jerk(50.0 / pieces, 1.0, 1000)
            tt.append(t0 + ts)
            pp.append(ps + [x0, 0, 0])
            t0 += 1.3
            x0 += 50.0 / pieces
        s, jerk, _ = smoothness(np.concatenate(tt), np.vstack(pp))
        assert s < previous[0] - 0.3 and jerk < previous[1] - 1.0
        previous = (s, jerk)


def test_no_movement_has_no_smoothness() -> None:
    assert math.isnan(sparc(np.zeros(200), 100.0)) and math.isnan(ldlj(np.zeros(200), 100.0))


def test_idle_time_counts_the_zero_commands() -> None:
    t = np.arange(0, 10.0, 0.001)  # 10 s at 1 kHz
    cmd = np.zeros((len(t), 4))
    cmd[(t >= 2.0) & (t < 5.0), 0] = 10.0  # moving x for 3 s
    cmd[(t >= 7.0) & (t < 8.0), 3] = 0.2  # turning for 1 s
    assert abs(idle_time(t, cmd) - (t[-1] - 4.0)) < 2e-3  # 10 s less the 4 moving, less the last hold


def test_trial_measures_from_a_row_and_samples() -> None:
    t, p = min_jerk(60.0, 2.0, 1000, axis=1)
    t_ns = 5_000_000_000 + np.round(t * 1e9).astype(np.int64)
    v = np.gradient(p[:, 1], 1e-3)
    samples = {"t_ns": t_ns, "tool_x": p[:, 0], "tool_y": p[:, 1], "tool_z": p[:, 2],
               "cmd_vx": np.zeros(len(t)), "cmd_vy": np.where(v > 1.0, v, 0.0), "cmd_vz": np.zeros(len(t)),
               "cmd_wz": np.zeros(len(t))}
    row = {"id": 7, "subject_id": 3, "task": "wire", "interface": "pedal", "phase": "task", "index": 1,
           "day": 3, "status": "completed", "completion_time_s": 1.9, "collisions_count": 2,
           "collisions_duration_s": 0.4, "wrong_movements": 1, "sim_wrong_hits": None, "eye_checks_count": 3,
           "eye_checks_duration_s": 1.5}
    m = trial_measures(row, samples, config=SmoothnessConfig())
    assert m.n_samples == len(t) and abs(m.duration_s - 2.0) < 1e-9
    assert abs(m.path_length_mm - 60.0) < 1e-6 and abs(m.mean_speed_mm_s - 30.0) < 1e-6
    assert abs(m.ldlj - MIN_JERK_LDLJ) < 0.15
    # the speed is below 1 mm/s only where 30τ²(1-τ)²·60/2 < 1 (τ < 0.035 and > 0.965 of 2 s)
    tau = t / 2.0
    expected_idle = float(np.sum(np.diff(t)[(30 * tau**2 * (1 - tau) ** 2 * 30 <= 1.0)[:-1]]))
    assert abs(m.idle_s - expected_idle) < 0.01
    assert (m.collisions_count, m.collisions_s, m.wrong_movements_conductor, m.wrong_movements_sim,
            m.eye_checks_count, m.eye_checks_s) == (2, 0.4, 1, None, 3, 1.5)
