"""Mapping figures (SPEC §8): FastICA fit on 120 000 x 8 samples, per-sample apply, batch throughput.

Ratios are against plain alternatives measured in the same run: scikit-learn's `FastICA.transform`
called per sample, and a Python loop over the batch.
"""

from __future__ import annotations

import time

import numpy as np


def _per_call_us(fn, n: int, *, repeats: int = 5) -> float:
    """Best of `repeats` runs of n calls, in microseconds per call (the machine is shared)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - start) / n)
    return best * 1e6


def main() -> None:
    from sklearn.decomposition import FastICA

    from app.mapping.directions import SINGLE_DIRECTIONS
    from app.mapping.fit import fit_mapping
    from app.mapping.synthetic import SyntheticSubject

    subject = SyntheticSubject.from_seed(7)
    train, _ = subject.record(SINGLE_DIRECTIONS, reps=3, session_seed=1)
    # 120 000 x 8: the subject's single-direction samples repeated with fresh sensor noise (a 40-minute
    # 50 Hz calibration), so FastICA sees the same structure at the SPEC's size.
    rng = np.random.default_rng(0)
    reps = int(np.ceil(120_000 / len(train)))
    big = np.tile(train.forces, (reps, 1))[:120_000] + rng.normal(0, 0.05, size=(120_000, 8))
    ica = FastICA(n_components=4, random_state=0, whiten="unit-variance", max_iter=1000, tol=1e-4)
    start = time.perf_counter()
    ica.fit(big)
    fit_s = time.perf_counter() - start
    print(f"FastICA fit, 120000 x 8 -> 4 components: {fit_s:.2f} s (target <= 2 s), {ica.n_iter_} iterations")

    # The whole fit of the station's model on the same size: 4 deterministic FastICA restarts, the
    # assignment on the labelled holds, the statics scale and the zero regions.
    from app.mapping.recordings import Recording

    idx = np.resize(np.arange(len(train)), 120_000)
    big_rec = Recording(train.subject[idx], train.direction[idx], train.rep[idx] + 10 * (np.arange(120_000)
                        // len(train)), train.t[idx], big)
    start = time.perf_counter()
    fit_mapping(big_rec, "global_ica")
    full_s = time.perf_counter() - start
    print(f"fit_mapping('global_ica') on 120000 rows (4 restarts, statics scale, zero regions): {full_s:.2f} s "
          f"({full_s / fit_s:.1f}x one FastICA fit)")

    model = fit_mapping(train, "global_ica")
    sample = train.forces[len(train) // 2].copy()
    row = sample[None, :]
    n = 20_000
    ours = _per_call_us(lambda: model.apply_one(sample), n)
    sk = _per_call_us(lambda: ica.transform(row), 2_000)
    print(f"one sample, fitted ICA model apply_one: {ours:.2f} us (target <= 10 us)")
    print(f"one sample, sklearn FastICA.transform:   {sk:.1f} us  -> ours is {sk / ours:.0f}x faster")

    statics = fit_mapping(train, "statics")
    st = _per_call_us(lambda: statics.apply_one(sample), 300)
    print(f"one sample, statics (forward kinematics each call): {st:.0f} us ({st / ours:.0f}x the ICA path)")

    batch = np.tile(train.forces, (10, 1))
    vec_s = float("inf")
    for _ in range(5):  # best of 5: the machine is shared
        start = time.perf_counter()
        model.apply(batch)
        vec_s = min(vec_s, time.perf_counter() - start)
    start = time.perf_counter()
    for x in batch[:5000]:
        model.apply_one(x)
    loop_s = (time.perf_counter() - start) / 5000 * len(batch)
    print(f"batch of {len(batch)}: vectorised {len(batch) / vec_s / 1e6:.1f} M samples/s, "
          f"per-sample loop {len(batch) / loop_s / 1e6:.2f} M samples/s ({loop_s / vec_s:.0f}x)")
    start = time.perf_counter()
    statics.apply(batch)
    st_b = time.perf_counter() - start
    print(f"batch statics: {len(batch) / st_b / 1e3:.1f} k samples/s ({st_b / vec_s:.0f}x slower than ICA)")


if __name__ == "__main__":
    main()
