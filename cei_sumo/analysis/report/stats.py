"""Statistics of the report: proportions and means with 95 % intervals, logistic regressions.

Logistic regressions of ``merged_first`` (paper IV-C) are fitted with statsmodels (``Logit``,
maximum likelihood) on the runs that merged. Predictor coding (the paper does not give its
own): ``gap_m`` in metres, ``dv_kmh`` in km/h (the speed *difference*, positive = merging
vehicle slower), ``rho_merge`` and ``rho_through`` raw (dimensionless, ~0.6). A fit that is not
possible is reported, not raised: a single outcome, a predictor with one value, too few runs,
perfect separation, or no convergence.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import pandas as pd


def wilson_interval(successes: int, n: int, alpha: float = 0.05) -> tuple[float, float]:
    """Wilson score interval of a proportion (statsmodels; default 95 %); ``(nan, nan)`` for ``n = 0``."""
    if n == 0:
        return (math.nan, math.nan)
    from statsmodels.stats.proportion import proportion_confint

    lo, hi = proportion_confint(successes, n, alpha=alpha, method="wilson")
    return (max(0.0, float(lo)), min(1.0, float(hi)))


def mean_interval(values: np.ndarray | pd.Series) -> tuple[float, float, float, int]:
    """Mean and its 95 % t interval of the finite ``values``: ``(mean, low, high, n)``."""
    from scipy import stats

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    n = len(v)
    if n == 0:
        return (math.nan, math.nan, math.nan, 0)
    mean = float(v.mean())
    if n == 1:
        return (mean, math.nan, math.nan, 1)
    half = float(stats.t.ppf(0.975, n - 1) * v.std(ddof=1) / math.sqrt(n))
    return (mean, mean - half, mean + half, n)


@dataclass(frozen=True)
class Coefficient:
    """One slope of a logistic regression: log-odds per unit of ``name``."""

    name: str
    b: float
    se: float
    p: float


@dataclass(frozen=True)
class LogitFit:
    """A logistic regression ``formula`` on ``n`` runs; ``problem`` says why there is no fit."""

    formula: str
    n: int
    coefficients: dict[str, Coefficient] = field(default_factory=dict)
    problem: str | None = None

    @property
    def ok(self) -> bool:
        return self.problem is None


def fit_logit(data: pd.DataFrame, outcome: str, predictors: list[str]) -> LogitFit:
    """Fit ``outcome ~ predictors`` (statsmodels Logit with an intercept) on the rows of ``data``
    where all are present; a fit that cannot be made has ``problem`` set (see module docstring)."""
    import statsmodels.api as sm
    from statsmodels.tools import sm_exceptions as sme

    formula = f"{outcome} ~ {' + '.join(predictors)}"
    rows = data[[outcome, *predictors]].dropna()
    n = len(rows)
    y = rows[outcome].astype(int).to_numpy()
    if n < len(predictors) + 2:
        return LogitFit(formula, n, problem=f"not estimable: {n} run(s) for {len(predictors) + 1} coefficients")
    if len(np.unique(y)) < 2:
        return LogitFit(formula, n, problem=f"not estimable: {outcome} is {bool(y[0])} in all {n} runs")
    for name in predictors:
        values = rows[name].unique()
        if len(values) < 2:
            return LogitFit(formula, n, problem=f"not estimable: {name} has a single value ({values[0]:g})")
    separated = _separating_predictor(rows, outcome, predictors)
    if separated:
        return LogitFit(formula, n, problem=f"perfect separation: {separated}; the maximum-likelihood slope is infinite")
    X = sm.add_constant(rows[predictors].astype(float), has_constant="add")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", sme.ConvergenceWarning)
            warnings.simplefilter("error", sme.PerfectSeparationWarning)
            warnings.simplefilter("error", sme.HessianInversionWarning)
            warnings.simplefilter("ignore", RuntimeWarning)
            fit = sm.Logit(y, X).fit(disp=False, maxiter=100)
    except (sme.PerfectSeparationError, sme.PerfectSeparationWarning) as exc:
        return LogitFit(formula, n, problem=f"perfect separation ({str(exc).splitlines()[0]})")
    except (sme.ConvergenceWarning, sme.HessianInversionWarning, np.linalg.LinAlgError) as exc:
        return LogitFit(formula, n, problem=f"not estimable: {type(exc).__name__} (quasi-separation or collinear "
                                            f"predictors?)")
    if not np.all(np.isfinite(fit.bse)):
        return LogitFit(formula, n, problem="not estimable: infinite standard errors (quasi-separation?)")
    coefficients = {name: Coefficient(name, float(fit.params[name]), float(fit.bse[name]), float(fit.pvalues[name]))
                    for name in predictors}
    return LogitFit(formula, n, coefficients)


def _separating_predictor(rows: pd.DataFrame, outcome: str, predictors: list[str]) -> str | None:
    """A predictor whose values split the outcomes completely (one side all 0, the other all 1)."""
    y = rows[outcome].astype(bool)
    for name in predictors:
        x = rows[name].astype(float)
        lo1, hi1, lo0, hi0 = x[y].min(), x[y].max(), x[~y].min(), x[~y].max()
        if hi0 < lo1 or hi1 < lo0:
            where = f"{name} <= {hi0:g}" if hi0 < lo1 else f"{name} >= {lo0:g}"
            return f"{outcome} is false exactly where {where}"
    return None
