"""The statistics of the study report: power law of practice, paired comparison, mixed model, order effect.

Why these: A3 compares two interfaces within subjects (every subject uses both, in a counterbalanced
order), so the interface effect is a paired difference per subject; learning is the classic power law of
practice (Newell & Rosenbloom 1981); the mixed model uses every trial at once with a random intercept per
subject. Pure functions on numpy arrays and pandas frames; seeds are arguments, so numbers reproduce.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy import optimize
from scipy import stats as sps

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PowerLawFit:
    """T = a·N^-b (``c`` None), or T = a·N^-b + c; ``b`` is the learning rate."""

    a: float
    b: float
    c: float | None
    n_points: int
    r2: float


def fit_power_law(n: np.ndarray, t: np.ndarray, *, asymptote: bool = False) -> PowerLawFit | None:
    """Fit the power law of practice to measure ``t`` against trial number ``n`` (1-based).

    Without ``asymptote``: T = a·N^-b by least squares on log T = log a - b·log N (two parameters, fine
    with the few trials a block has). With it: T = a·N^-b + c, c ≥ 0 (needs 5 points or more).
    None when there are too few positive points.
    """
    n = np.asarray(n, float)
    t = np.asarray(t, float)
    ok = np.isfinite(n) & np.isfinite(t) & (n > 0) & (t > 0)
    n, t = n[ok], t[ok]
    if len(n) < 2 or len(np.unique(n)) < 2:
        return None
    x, y = np.log(n), np.log(t)
    slope, intercept = np.polyfit(x, y, 1)
    a, b, c = math.exp(intercept), -float(slope), None
    if asymptote:
        if len(n) < 5:
            return None
        try:
            (a, b, c), _ = optimize.curve_fit(lambda nn, aa, bb, cc: aa * nn ** (-bb) + cc, n, t,
                                              p0=(a, max(b, 0.1), 0.0),
                                              bounds=([0, -5, 0], [np.inf, 5, float(t.min())]), maxfev=20_000)
        except (RuntimeError, ValueError):
            return None
    predicted = a * n ** (-b) + (c or 0.0)
    ss_res = float(np.sum((t - predicted) ** 2))
    ss_tot = float(np.sum((t - t.mean()) ** 2))
    return PowerLawFit(a=float(a), b=float(b), c=None if c is None else float(c), n_points=int(len(n)),
                       r2=1.0 - ss_res / ss_tot if ss_tot > 0 else math.nan)


@dataclass(frozen=True)
class PooledRate:
    """The learning rate b shared by every curve, each curve with its own a (log T = α_curve - b·log N)."""

    b: float
    se: float
    ci_low: float
    ci_high: float
    n_points: int
    n_curves: int


def pooled_learning_rate(frame: pd.DataFrame, *, value: str, n: str, curve: str,
                         confidence: float = 0.95) -> PooledRate | None:
    """Least squares of log(value) on log(n) with one intercept per ``curve`` (a fixed-effects fit)."""
    d = frame[[value, n, curve]].dropna()
    d = d[(d[value] > 0) & (d[n] > 0)]
    if d.empty or d[n].nunique() < 2:
        return None
    y = np.log(d[value].to_numpy(float))
    x = np.log(d[n].to_numpy(float))
    # demean within each curve: the slope is then the within-curve slope, the intercepts drop out
    groups = d[curve].to_numpy()
    xm = x - pd.Series(x).groupby(groups).transform("mean").to_numpy()
    ym = y - pd.Series(y).groupby(groups).transform("mean").to_numpy()
    sxx = float(xm @ xm)
    if sxx == 0:
        return None
    slope = float(xm @ ym) / sxx
    k = len(np.unique(groups))
    dof = len(y) - k - 1
    if dof <= 0:
        return None
    sigma2 = float(np.sum((ym - slope * xm) ** 2)) / dof
    se = math.sqrt(sigma2 / sxx)
    q = float(sps.t.ppf(0.5 + confidence / 2, dof))
    b = -slope
    return PooledRate(b=b, se=se, ci_low=b - q * se, ci_high=b + q * se, n_points=len(y), n_curves=k)


@dataclass(frozen=True)
class PairedComparison:
    """Pedal against buttons over subjects (difference = first - second), with a paired test and effect sizes."""

    n: int
    mean_first: float
    mean_second: float
    mean_difference: float
    difference_ci_low: float
    difference_ci_high: float
    t: float
    p_t: float
    p_wilcoxon: float
    dz: float
    dz_ci_low: float
    dz_ci_high: float


def paired_comparison(first: np.ndarray, second: np.ndarray, *, confidence: float = 0.95,
                      n_boot: int = 4000, seed: int = 0) -> PairedComparison | None:
    """Paired t-test (its t-based CI of the mean difference), Wilcoxon signed-rank, and Cohen's d_z
    (mean difference / SD of the differences) with a percentile bootstrap CI over subjects (seeded)."""
    a = np.asarray(first, float)
    b = np.asarray(second, float)
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if len(a) < 2:
        return None
    d = a - b
    mean, sd = float(d.mean()), float(d.std(ddof=1))
    q = float(sps.t.ppf(0.5 + confidence / 2, len(d) - 1))
    half = q * sd / math.sqrt(len(d))
    if sd > 0:
        res = sps.ttest_rel(a, b)
        t_stat, p_t = float(res.statistic), float(res.pvalue)
    else:
        t_stat, p_t = math.nan, math.nan
    try:
        p_w = float(sps.wilcoxon(a, b).pvalue) if np.any(d != 0) else math.nan
    except ValueError:
        p_w = math.nan
    dz = mean / sd if sd > 0 else math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(d), size=(n_boot, len(d)))
    boot = d[idx]
    boot_sd = boot.std(axis=1, ddof=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        boot_dz = np.where(boot_sd > 0, boot.mean(axis=1) / boot_sd, np.nan)
    boot_dz = boot_dz[np.isfinite(boot_dz)]
    alpha = (1 - confidence) / 2
    lo, hi = (np.quantile(boot_dz, [alpha, 1 - alpha]) if len(boot_dz) else (math.nan, math.nan))
    return PairedComparison(n=len(d), mean_first=float(a.mean()), mean_second=float(b.mean()),
                            mean_difference=mean, difference_ci_low=mean - half, difference_ci_high=mean + half,
                            t=t_stat, p_t=p_t, p_wilcoxon=p_w, dz=dz, dz_ci_low=float(lo), dz_ci_high=float(hi))


def mixed_model(frame: pd.DataFrame, *, value: str) -> dict[str, Any]:
    """``value ~ interface * trial + order + (1 | subject)`` by REML (statsmodels MixedLM).

    ``frame`` has columns value, interface (pedal/buttons; buttons the reference), trial (learning index),
    order (the counterbalance group's first interface) and subject. Returns the coefficients with SEs, CIs
    and p values, or ``error`` when the model cannot be fitted (too few subjects, singular design).
    """
    import statsmodels.formula.api as smf  # heavy: imported when a model is fitted

    d = frame[[value, "interface", "trial", "order", "subject"]].dropna()
    if d["subject"].nunique() < 3 or d["interface"].nunique() < 2:
        return {"error": "needs 3 subjects or more with both interfaces"}
    formula = f"{value} ~ C(interface, Treatment('buttons')) * trial"
    if d["order"].nunique() > 1:
        formula += " + C(order, Treatment('buttons'))"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # convergence chatter at small N; the fit is checked below
            result = smf.mixedlm(formula, d, groups=d["subject"]).fit(reml=True)
    except (ValueError, np.linalg.LinAlgError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    ci = result.conf_int()
    terms = {}
    for name in result.fe_params.index:
        terms[_term_name(name)] = {"estimate": float(result.fe_params[name]), "se": float(result.bse_fe[name]),
                                   "ci_low": float(ci.loc[name, 0]), "ci_high": float(ci.loc[name, 1]),
                                   "p": float(result.pvalues[name])}
    return {"formula": formula.replace(f"{value} ~", "measure ~") + " + (1 | subject)", "terms": terms,
            "subject_variance": float(result.cov_re.iloc[0, 0]), "residual_variance": float(result.scale),
            "n": int(result.nobs), "subjects": int(d["subject"].nunique()), "converged": bool(result.converged)}


def _term_name(name: str) -> str:
    """statsmodels' term labels in plain words: ``C(interface, Treatment('buttons'))[T.pedal]`` -> pedal."""
    return (name.replace("C(interface, Treatment('buttons'))[T.pedal]", "interface[pedal]")
            .replace("C(order, Treatment('buttons'))[T.pedal]", "order[pedal first]"))


def welch(first: np.ndarray, second: np.ndarray) -> tuple[float, float, int, int]:
    """Welch's t-test: (t, p, n1, n2); NaN when a group has fewer than two values."""
    a = np.asarray(first, float)
    b = np.asarray(second, float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if len(a) < 2 or len(b) < 2:
        return math.nan, math.nan, len(a), len(b)
    res = sps.ttest_ind(a, b, equal_var=False)
    return float(res.statistic), float(res.pvalue), len(a), len(b)
