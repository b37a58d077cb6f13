"""Who goes first: proportions per condition and logistic regressions (paper Fig. 7, SPEC §8).

    python analysis/tactics.py RESULTS_DIR [--figure tactics.png]

Reads ``RESULTS_DIR/summary.parquet`` of a batch (e.g. ``cei-sumo batch scenarios/paper.toml``)
and prints, per (gap, dv) cell, the share of runs in which the merging vehicle went first,
then logistic regressions of ``merged_first`` on

- the kinematic condition, with the predictors coded as condition *levels* (gap 20/30/40 m ->
  -1/0/+1, dv 20/30/40 km/h -> -1/0/+1; the paper does not say how it coded them: compare signs,
  significance and ratios: paper b_gap = 0.42, b_dv = -0.58; Baumann et al. 0.27 and -1.27),
  and in raw units (per m, per km/h);
- the risk thresholds ``rho_merge`` and ``rho_through`` (paper: b = 22.9, p = 0.01 and b = 8.6,
  p = 0.2).

Runs without a merge, failed runs and collisions are excluded and counted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd


def load(results_dir: Path) -> pd.DataFrame:
    summary = pd.read_parquet(results_dir / "summary.parquet")
    ok = summary.get("status", pd.Series("ok", index=summary.index)).eq("ok")
    merged = summary["merged"].fillna(False).astype(bool)
    collision = summary["collision"].fillna(False).astype(bool)
    print(f"{len(summary)} runs: {int((~ok).sum())} failed, {int((ok & collision).sum())} collisions, "
          f"{int((ok & ~merged).sum())} without a merge")
    data = summary[ok & merged & ~collision].copy()
    data["merged_first"] = data["merged_first"].astype(bool).astype(int)
    return data


def logit(data: pd.DataFrame, formula: str) -> None:
    import warnings

    import statsmodels.formula.api as smf

    if data["merged_first"].nunique() < 2:
        print(f"  {formula}: not estimable (every run has the same outcome)")
        return
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # perfect separation / no convergence: say so, don't fit
            fit = smf.logit(formula, data=data).fit(disp=False)
    except Exception as exc:  # perfect separation, singular design, ...
        print(f"  {formula}: not estimable ({type(exc).__name__}: {exc})")
        return
    print(f"  {formula}  (n = {int(fit.nobs)})")
    for name in fit.params.index:
        if name == "Intercept":
            continue
        print(f"    b_{name} = {fit.params[name]:+.3f}  (SE {fit.bse[name]:.3f}, p = {fit.pvalues[name]:.3g})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path, help="a batch results folder with summary.parquet")
    parser.add_argument("--figure", type=Path, default=None, help="write a Fig. 7-style PNG here")
    args = parser.parse_args(argv)
    data = load(args.results)
    if data.empty:
        print("no merges to analyse")
        return 1
    table = data.groupby(["gap_m", "dv_kmh"])["merged_first"].agg(["mean", "count"]).unstack("dv_kmh")
    print("\nshare of runs with the merging vehicle first (rows: gap m, columns: dv km/h)")
    print(table["mean"].round(2).to_string())
    data["gap_level"] = (data["gap_m"] - data["gap_m"].mean()) / 10.0
    data["dv_level"] = (data["dv_kmh"] - data["dv_kmh"].mean()) / 10.0
    print("\nlogistic regressions of merged_first")
    if data["gap_m"].nunique() > 1 and data["dv_kmh"].nunique() > 1:
        logit(data, "merged_first ~ gap_level + dv_level")
        logit(data, "merged_first ~ gap_m + dv_kmh")
    if data["rho_merge"].nunique() > 1:
        logit(data, "merged_first ~ rho_merge + rho_through")
    if args.figure is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.5))
        for dv, grp in data.groupby("dv_kmh"):
            share = grp.groupby("gap_m")["merged_first"].agg(["mean", "count"])
            se = np.sqrt(share["mean"] * (1 - share["mean"]) / share["count"])
            ax.errorbar(share.index, share["mean"], yerr=1.96 * se, marker="o", capsize=3, label=f"dv {dv:g} km/h")
        ax.set(xlabel="initial gap (m)", ylabel="P(merging vehicle first)", ylim=(-0.05, 1.05))
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.figure, dpi=120)
        print(f"\nwrote {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
