"""The study's figures and report: what the paper plots, and whether its claims hold.

``write_report(db, out)`` reads one study and writes PNGs and ``report.md``:

* the paper's four plots against search iterations (Figs. 3-6): the mean ratio of high- to
  low-fidelity samples (MF), mean high-fidelity samples, mean high-fidelity failures and
  failures per high-fidelity sample (SF and MF), one curve per R_inc, with 95% t-bands
  over trials (``stats.band``);
* one plot comparing MF, SF, unidirectional MF and random search at two R_inc values;
* tables of mean [95% CI] at iterations 10, 50, 100, 500 and 1000;
* one paragraph per claim of the paper, judged by criteria fixed in ``CRITERIA`` before
  the full study was run, with the numbers that decide it.

Definitions (the same for every algorithm):

* high-fidelity samples: every call to the highest fidelity - search samples plus the
  samples of the checks and reproduction re-runs (all cost a high-fidelity simulation);
* low-fidelity samples: search samples of every lower fidelity;
* failures: distinct failures the highest fidelity itself confirmed (``confirmed`` of the
  per-iteration log), one per state path it produced - what "failures" means in the
  claims - and the distinct failure states among them (where the failure happened);
* failures per high-fidelity sample: per trial, failures / high-fidelity samples, then the
  mean over trials (undefined, and left out, where a trial has no high-fidelity sample);
* settled (the paper's "converged" / "optimal high-fidelity policy found"): a trial is
  settled from iteration i on if every trajectory from i to the end is converged (each
  pair known), ends in the highest fidelity and takes no low-fidelity sample; its settling
  point is the end of iteration i - 1, when the learner first held the policy it then
  keeps. For SF the same without the fidelity conditions. A trial counts as settled only
  if this stretch lasts at least the last 10% of the run (otherwise a lucky converged last
  iteration would count as settling).
"""
from __future__ import annotations

import math
import platform
from pathlib import Path

import numpy as np
from mfrl.learner.study.claims import Claim, claims
from mfrl.learner.study.data import Study, at, load_study
from mfrl.learner.study.db import StudyDB
from mfrl.learner.study.figures import figures
from mfrl.learner.study.stats import mean_ci
from mfrl.learner.study.tables import (
    METRICS,
    arm_order,
    first_failure_table,
    metric_table,
)


def baseline_paragraph(st: Study) -> str:
    n_it = st.iterations
    rows = []
    for r in (0.0, 5.0):
        bits = []
        for alg in ("mf", "sf", "unidirectional", "random", "cross-entropy"):
            arm = st.arm(alg, r)
            if arm is None:
                continue
            bits.append(f"{arm.label} {mean_ci(at(arm.failures, n_it)).format()} failures "
                        f"({mean_ci(at(arm.paths, n_it)).format()} state paths, "
                        f"{mean_ci(at(arm.places, n_it)).format()} failure states) with "
                        f"{mean_ci(at(arm.hf, n_it)).format()} high-fidelity samples")
        if bits:
            rows.append(f"At R_inc = {r:g} after {n_it} iterations: " + "; ".join(bits) + ".")
    arms = [a for a in arm_order(st) if a.r_inc in (None, 0.0)]
    if len(arms) > 1:
        most = max(arms, key=lambda a: mean_ci(at(a.failures, n_it)).mean)
        best = max(arms, key=lambda a: mean_ci(at(a.efficiency(), n_it)).mean)
        first = min(arms, key=lambda a: mean_ci(a.first_hf).mean if np.any(~np.isnan(a.first_hf)) else math.inf)
        rows.append(f"Among these (R_inc = 0), {most.label} finds the most distinct failure scenarios, {best.label} the "
                    f"most per high-fidelity sample, and {first.label} needs the fewest high-fidelity samples to its "
                    f"first confirmed failure ({mean_ci(first.first_hf).format()}; see the last table).")
        rows.append("Distinct failure states (where the interception happens) per trial: "
                    + ", ".join(f"{a.label} {mean_ci(a.end_states).format()}" for a in arms) + ".")
        if most.algorithm == "random":
            rows.append("So random search's lead in distinct scenarios (each a distinct (s, a, s') sequence) comes "
                        "from many variants of about as many interceptions as the learners find, not from new ones.")
    return " ".join(rows)


def render(st: Study, figs: dict[str, Path], cl: list[Claim]) -> str:
    cfg = st.row.config
    s = cfg["study"]
    n_done = sum(a.n for a in st.arms.values())
    wall = [r["wall_time_s"] for r in st.runs if r["wall_time_s"] is not None]
    lines = [f"# Monte Carlo study report: {st.row.name} (study {st.row.study_id})", "",
             f"{s['trials']} trials per algorithm and R_inc, {s['iterations']} search iterations, study seed "
             f"{st.row.seed}, R_inc in {s['r_inc']}, algorithms {', '.join(s['algorithms'])}, high-fidelity "
             f"delay {s['high_fidelity_delay_s']} s per sample"
             + (f", high-fidelity budget {s['hf_budget']} samples per trial" if s.get("hf_budget") is not None else "")
             + f". {n_done} trials done"
             + (f", {st.pending} pending, {st.failed} failed (the report uses the done ones only)"
                if st.pending or st.failed else "")
             + f"; {len(st.runs)} run(s), {sum(wall):.1f} s of wall time in total. Learner: "
             + ", ".join(f"{k} = {v}" for k, v in cfg["learner"].items() if k in
                         ("profile", "gamma", "epsilon", "delta", "beta", "m_known", "m_unknown", "t_max",
                          "plausibility_samples", "temperature", "r_inc_max", "optimism", "trust_deterministic"))
             + ". Versions: " + ", ".join(f"{k} {v}" for k, v in st.row.versions.items() if k != "platform")
             + f"; {st.row.versions.get('platform', platform.platform())}.", "",
             "Definitions: high-fidelity samples count every call to the highest fidelity (search, checks and "
             "reproduction re-runs); failures are distinct failures the highest fidelity itself confirmed, one per "
             "state path it produced (every claim below uses this count), and failure states count where they "
             "happened; "
             "failures per high-fidelity sample are per-trial ratios averaged over trials; intervals are 95% "
             "Student-t intervals over trials. Initial states are drawn per trial index (uniform, with the "
             "grid world's rejection rule) and shared by all algorithms and R_inc values of that index, and so are "
             "the seeds: trials of one algorithm and index at different R_inc coincide until their first marginal "
             "update, which is why their early curves overlap (a paired design). The x axes are logarithmic. "
             "Verdicts follow criteria fixed before the full study was run.", ""]
    # section markers: the docs include these parts of a report (pymdownx.snippets), never retype them
    lines += ["<!-- --8<-- [start:claims] -->", "## Claims of the paper", ""]
    for c in cl:
        why = "; ".join(c.why)
        lines += [f"### {c.title}: {c.verdict}", "", f"*Paper:* {c.paper}. *Criterion:* {c.criterion}.", "",
                  c.text + (f" **Why not:** {why}." if why else ""), ""]
    bp = baseline_paragraph(st)
    if bp:
        lines += ["### All algorithms", "", bp, ""]
    lines += ["<!-- --8<-- [end:claims] -->", "", "## Figures", ""]
    for name in figs:
        lines += [f"![{name}]({name})", ""]
    lines += ["## Tables (mean [95% CI] over trials)", ""]
    for title, metric in METRICS:
        lines += [f"### {title}", "", metric_table(st, metric), ""]
    lines += ["## Time to the first confirmed failure", "",
              f"High-fidelity delay: {s['high_fidelity_delay_s']} s per sample"
              + (" (no delay: wall times measure computation only)" if not s["high_fidelity_delay_s"] else "")
              + ". Medians are over every trial, one without a confirmed failure counting as later than all others; "
              "means and intervals are over the trials that found one (so they flatter an algorithm that sometimes "
              "finds none).", "",
              "<!-- --8<-- [start:first-failure] -->", first_failure_table(st), "<!-- --8<-- [end:first-failure] -->",
              ""]
    return "\n".join(lines)


def write_report(db_path: str | Path, out_dir: str | Path, study_id: int | None = None) -> Path:
    """Figures and report.md of one study (default: the latest) of the database at ``db_path``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with StudyDB(db_path) as db:
        st = load_study(db, study_id)
    figs = figures(st, out)
    text = render(st, figs, claims(st))
    path = out / "report.md"
    path.write_text(text)
    return path
