"""The study's tables: mean [95% CI] of each metric at fixed iterations, and the first-failure table."""
from __future__ import annotations

import math

import numpy as np
from mfrl.learner.study.data import Arm, Study, at
from mfrl.learner.study.stats import mean_ci

TABLE_ITERATIONS = (10, 50, 100, 500, 1000)

# -- tables and report --------------------------------------------------------------------

METRICS = (("high-fidelity samples", "hf"), ("low-fidelity samples", "lf"), ("high/low sample ratio", "hf_lf_ratio"),
           ("confirmed failures (distinct high-fidelity state paths)", "failures"),
           ("confirmed failures: distinct failure states", "places"),
           ("failures per high-fidelity sample", "efficiency"))


def _metric(arm: Arm, metric: str) -> np.ndarray:
    return {"efficiency": arm.efficiency, "hf_lf_ratio": arm.hf_lf_ratio}.get(metric, lambda: getattr(arm, metric))()


def arm_order(st: Study) -> list[Arm]:
    order = {"sf": 0, "mf": 1, "unidirectional": 2, "random": 3, "cross-entropy": 4}
    return [st.arms[k] for k in sorted(st.arms, key=lambda k: (order.get(k[0], 9), k[1] or 0.0))]


def table_iterations(st: Study) -> list[int]:
    its = [i for i in TABLE_ITERATIONS if i <= st.iterations]
    return its if st.iterations in its else its + [st.iterations]


def metric_table(st: Study, metric: str, arms: list[Arm] | None = None) -> str:
    its = table_iterations(st)
    head = "| algorithm | R_inc | n | " + " | ".join(f"it {i}" for i in its) + " |"
    lines = [head, "|" + " --- |" * (3 + len(its))]
    for arm in arms or arm_order(st):
        if metric in ("lf", "hf_lf_ratio") and arm.algorithm in ("sf", "random", "cross-entropy"):
            continue
        values = _metric(arm, metric)
        cells = [mean_ci(at(values, i)).format() for i in its]
        lines.append(f"| {arm.label} | {'-' if arm.r_inc is None else f'{arm.r_inc:g}'} | {arm.n} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def _median_censored(x: np.ndarray) -> str:
    """Median over every trial, a trial without a confirmed failure counting as 'later than all'."""
    if x.size == 0:
        return "n/a"
    m = float(np.median(np.where(np.isnan(x), np.inf, x)))
    return "not reached" if math.isinf(m) else f"{m:.4g}"


def first_failure_table(st: Study) -> str:
    lines = ["| algorithm | R_inc | found / trials | high-fidelity samples to first failure: median, mean [CI] | "
             "iteration: median | wall time to first failure, s: median, mean [CI] | trial wall time, s: median |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for arm in arm_order(st):
        found = ~np.isnan(arm.first_hf)
        lines.append(f"| {arm.label} | {'-' if arm.r_inc is None else f'{arm.r_inc:g}'} | {int(found.sum())} / {arm.n} "
                     f"| {_median_censored(arm.first_hf)}, {mean_ci(arm.first_hf).format()} "
                     f"| {_median_censored(arm.first_iteration)} "
                     f"| {_median_censored(arm.first_wall)}, {mean_ci(arm.first_wall).format()} "
                     f"| {float(np.median(arm.wall)):.4g} |")
    return "\n".join(lines)
