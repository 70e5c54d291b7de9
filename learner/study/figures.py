"""The study's figures: the paper's Figs. 3-6 and the baseline comparison, as PNGs."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from mfrl.learner.study.data import Study
from mfrl.learner.study.stats import Band, band

# -- figures ------------------------------------------------------------------------------

def _colors(values: list[float]) -> dict[float, Any]:
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    return {r: cmap(0.85 * k / max(1, len(values) - 1)) for k, r in enumerate(values)}


def _plot_band(ax, b: Band, label: str, color: Any, style: str = "-") -> None:
    x = np.arange(1, b.mean.shape[0] + 1)
    ax.plot(x, b.mean, style, color=color, label=label, lw=1.4)
    ok = ~np.isnan(b.low)
    ax.fill_between(x[ok], b.low[ok], b.high[ok], color=color, alpha=0.18, lw=0)


def _decorate(ax, ylabel: str, title: str | None = None, legend_title: str | None = "R_inc") -> None:
    ax.set_xscale("log")
    ax.set_xlabel("search iteration")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=7, title_fontsize=7, title=legend_title)


def figures(st: Study, out: Path) -> dict[str, Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: dict[str, Path] = {}
    sub = f"mean over {max((a.n for a in st.arms.values()), default=0)} trials, 95% t-bands"

    def save(fig, name: str) -> None:
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=130)
        plt.close(fig)
        paths[name] = p

    mf_r = st.r_incs("mf")
    if mf_r:
        colors = _colors(mf_r)
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for r in mf_r:
            arm = st.arm("mf", r)
            _plot_band(ax, band(arm.hf_lf_ratio()), f"{r:g}", colors[r])
        ax.axhline(0.4, color="grey", ls=":", lw=1)
        ax.annotate("paper: ~0.4", (1, 0.4), xytext=(2, 3), textcoords="offset points", fontsize=7, color="grey")
        _decorate(ax, "high / low-fidelity samples (MF)", f"Fig. 3: sample ratio, MF ({sub})")
        save(fig, "fig3_sample_ratio.png")

    panels = [("fig4_high_fidelity_samples.png", "hf", "high-fidelity samples", "Fig. 4: high-fidelity samples"),
              ("fig5_failures.png", "failures", "confirmed failures", "Fig. 5: high-fidelity failures"),
              ("fig6_failures_per_sample.png", "efficiency", "failures per high-fidelity sample",
               "Fig. 6: failures per high-fidelity sample")]
    algs = [a for a in ("sf", "mf") if st.r_incs(a)]
    for name, metric, ylabel, title in panels:
        if not algs:
            break
        fig, axes = plt.subplots(1, len(algs), figsize=(5.2 * len(algs), 4.2), sharey=True, squeeze=False)
        for ax, alg in zip(axes[0], algs):
            rs = st.r_incs(alg)
            colors = _colors(rs)
            for r in rs:
                arm = st.arm(alg, r)
                y = arm.efficiency() if metric == "efficiency" else getattr(arm, metric)
                _plot_band(ax, band(y), f"{r:g}", colors[r])
            _decorate(ax, ylabel, f"{alg.upper()}")
        fig.suptitle(f"{title} ({sub})", fontsize=10)
        save(fig, name)

    compare = [r for r in (0.0, 5.0) if any(st.arm(a, r) is not None for a in ("sf", "mf", "unidirectional"))]
    if not compare:
        rs = sorted({r for a, r in st.arms if r is not None})
        compare = sorted({rs[0], rs[-1]}) if rs else []
    algs_all = [a for a in ("mf", "sf", "unidirectional", "random", "cross-entropy") if any(k[0] == a for k in st.arms)]
    if algs_all and (compare or "random" in algs_all):
        cols = compare or [None]
        style = {"mf": ("C0", "-"), "sf": ("C3", "-"), "unidirectional": ("C2", "--"), "random": ("C7", ":"),
                 "cross-entropy": ("C1", "-.")}
        metrics = [("hf", "high-fidelity samples"), ("failures", "confirmed failures"),
                   ("efficiency", "failures per high-fidelity sample")]
        fig, axes = plt.subplots(len(metrics), len(cols), figsize=(5.2 * len(cols), 3.2 * len(metrics)),
                                 sharex=True, squeeze=False)
        for j, r in enumerate(cols):
            for i, (metric, ylabel) in enumerate(metrics):
                ax = axes[i][j]
                for alg in algs_all:
                    arm = st.arm(alg, r if r is not None else 0.0)
                    if arm is None:
                        continue
                    y = arm.efficiency() if metric == "efficiency" else getattr(arm, metric)
                    color, ls = style[alg]
                    _plot_band(ax, band(y), arm.label, color, ls)
                _decorate(ax, ylabel, f"R_inc = {r:g}" if (i == 0 and r is not None) else None, legend_title=None)
        fig.suptitle(f"MF, SF and baselines on the same initial states ({sub}); random search has no R_inc",
                     fontsize=10)
        save(fig, "fig7_baselines.png")
    return paths
