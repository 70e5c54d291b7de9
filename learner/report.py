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

* high-fidelity samples: every call to the highest fidelity's ``sample`` - search samples
  plus plausibility-check samples (both cost a high-fidelity simulation);
* low-fidelity samples: search samples of every lower fidelity;
* failures: distinct failure scenarios found so far that passed the plausibility check in
  the highest fidelity (``plausible_failures`` of the per-iteration log);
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

import json
import math
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mfrl.learner.db import StudyDB, StudyRow
from mfrl.learner.stats import Band, Estimate, band, mean_ci, ratio

TABLE_ITERATIONS = (10, 50, 100, 500, 1000)

# Fixed before the full study was run; never adjusted to the outcome.
CRITERIA = {
    "ratio": "reproduced if at least half of the MF trials at R_inc = 0 settle in high fidelity and the mean "
             "high/low sample ratio at settling is at most 0.5 (0.4, 'about', with 25% slack)",
    "samples": "(a) 'far fewer': at 10% of the iterations, mean MF high-fidelity samples at most half of SF's with "
               "disjoint 95% intervals, at every R_inc; (b) 'about the same rate': over the second half of the "
               "iterations, MF's mean high-fidelity samples per iteration within a factor 1.25 of SF's, at every R_inc. "
               "Reproduced if both hold, partly if one does",
    "efficiency": "reproduced if the peak, over the first 10% of the iterations, of the ratio of mean failures per "
                  "high-fidelity sample MF / SF (where SF's is positive) lies in [3, 12] (within a factor 2 of 6) "
                  "and at the last iteration the ratio lies in [0.67, 1.5] (parity), judged per R_inc",
    "marginal": "reproduced if at the last iteration the mean number of failures at R_inc = 5 exceeds that at "
                "R_inc = 0 by 7.5% to 30% (within a factor 2 of 15%) with a 95% interval of the paired difference "
                "(same initial state and seed) above 0, for SF and for MF; for MF, also at most 10% more "
                "high-fidelity samples ('almost no extra')",
}


# -- loading ------------------------------------------------------------------------------

@dataclass
class Arm:
    """The done trials of one (algorithm, R_inc): curves of shape (trials, iterations)."""

    algorithm: str
    r_inc: float | None
    index: np.ndarray  # trial index of each row (rows sorted by it)
    hf: np.ndarray  # cumulative high-fidelity samples (search + plausibility)
    hf_search: np.ndarray  # cumulative high-fidelity search samples only
    lf: np.ndarray  # cumulative low-fidelity samples (all lower fidelities)
    failures: np.ndarray  # cumulative plausible distinct failure scenarios
    in_high: np.ndarray  # bool: fidelity in use at the end of the iteration is the highest
    converged: np.ndarray  # bool: the iteration's trajectory was converged
    first_hf: np.ndarray  # high-fidelity samples to the first plausible failure (NaN: none)
    first_wall: np.ndarray  # wall time to the first plausible failure, s (NaN: none)
    first_iteration: np.ndarray
    wall: np.ndarray  # wall time of the trial, s
    end_states: np.ndarray  # distinct final (failure) states among a trial's plausible failure scenarios

    @property
    def n(self) -> int:
        return int(self.hf.shape[0])

    @property
    def iterations(self) -> int:
        return int(self.hf.shape[1])

    @property
    def label(self) -> str:
        name = {"sf": "SF", "mf": "MF", "unidirectional": "unidirectional MF", "random": "random search"}
        return name.get(self.algorithm, self.algorithm)

    def efficiency(self) -> np.ndarray:
        return ratio(self.failures, self.hf)

    def hf_lf_ratio(self) -> np.ndarray:
        return ratio(self.hf, self.lf)

    def settle(self, min_stretch: int = 1) -> np.ndarray:
        """Per trial, the settling iteration i (1-based; 0: not settled for ``min_stretch`` iterations at the end)."""
        lf_prev = np.concatenate([np.zeros((self.n, 1)), self.lf[:, :-1]], axis=1)
        ok = self.converged & (self.lf == lf_prev)
        if self.algorithm != "sf":
            ok &= self.in_high
        # suffix_all[j]: ok for every iteration from j to the end
        suffix_all = np.flip(np.logical_and.accumulate(np.flip(ok, axis=1), axis=1), axis=1)
        first = np.argmax(suffix_all, axis=1) + 1
        settled = suffix_all.any(axis=1) & (self.iterations - first + 1 >= min_stretch)
        return np.where(settled, first, 0)


@dataclass
class Study:
    row: StudyRow
    arms: dict[tuple[str, float | None], Arm]
    runs: list[dict[str, Any]]
    iterations: int
    pending: int
    failed: int

    def arm(self, algorithm: str, r_inc: float | None) -> Arm | None:
        return self.arms.get((algorithm, None if algorithm == "random" else r_inc))

    def r_incs(self, algorithm: str) -> list[float]:
        return sorted(r for a, r in self.arms if a == algorithm and r is not None)


def load_study(db: StudyDB, study_id: int | None = None) -> Study:
    row = db.study(study_id)
    sid = row.study_id
    n_iter = int(row.config["study"]["iterations"])
    trials = db.trials(sid, status="done")
    by_id = {t["trial_id"]: t for t in trials}
    ids = sorted(by_id, key=lambda i: (by_id[i]["algorithm"], by_id[i]["r_inc"] or 0.0, by_id[i]["trial_index"]))
    pos = {tid: k for k, tid in enumerate(ids)}
    T = len(ids)
    hf = np.zeros((T, n_iter))
    hf_search = np.zeros((T, n_iter))
    lf = np.zeros((T, n_iter))
    fails = np.zeros((T, n_iter))
    in_high = np.zeros((T, n_iter), dtype=bool)
    conv = np.zeros((T, n_iter), dtype=bool)
    tops = {tid: json.loads(t["fidelities"])[-1] for tid, t in by_id.items()}
    c = db.conn
    for tid, it, plaus, pf, fid, cv in c.execute(
            "SELECT i.trial_id, i.iteration, i.plausibility_samples, i.plausible_failures, i.fidelity, i.converged "
            "FROM iterations i JOIN trials t ON t.trial_id = i.trial_id WHERE t.study_id = ? AND t.status = 'done'",
            (sid,)):
        k, j = pos[tid], it - 1
        hf[k, j] += plaus
        fails[k, j] = pf
        in_high[k, j] = fid == tops[tid]
        conv[k, j] = bool(cv)
    for tid, it, fid, n in c.execute(
            "SELECT s.trial_id, s.iteration, s.fidelity, s.samples FROM iteration_samples s "
            "JOIN trials t ON t.trial_id = s.trial_id WHERE t.study_id = ? AND t.status = 'done'", (sid,)):
        if fid == tops[tid]:
            hf[pos[tid], it - 1] += n
            hf_search[pos[tid], it - 1] = n
        else:
            lf[pos[tid], it - 1] += n
    ends: dict[int, set] = {tid: set() for tid in ids}
    for tid, steps in c.execute(
            "SELECT f.trial_id, f.steps FROM failures f JOIN trials t ON t.trial_id = f.trial_id "
            "WHERE t.study_id = ? AND t.status = 'done' AND f.plausible = 1", (sid,)):
        ends[tid].add(tuple(json.loads(steps)[-1][2]))
    arms: dict[tuple[str, float | None], Arm] = {}
    groups: dict[tuple[str, float | None], list[int]] = {}
    for tid in ids:
        t = by_id[tid]
        groups.setdefault((t["algorithm"], t["r_inc"]), []).append(tid)

    def col(tids: list[int], name: str) -> np.ndarray:
        return np.array([np.nan if by_id[i][name] is None else by_id[i][name] for i in tids], dtype=float)

    for key, tids in groups.items():
        rows = [pos[i] for i in tids]
        arms[key] = Arm(key[0], key[1], np.array([by_id[i]["trial_index"] for i in tids]), hf[rows], hf_search[rows], lf[rows],
                        fails[rows], in_high[rows], conv[rows], col(tids, "first_failure_high_fidelity_samples"),
                        col(tids, "first_failure_wall_s"), col(tids, "first_failure_iteration"),
                        col(tids, "wall_time_s"), np.array([len(ends[i]) for i in tids], dtype=float))
    status = db.trial_status(sid)
    return Study(row, arms, db.runs(sid), n_iter, sum(s == "pending" for s in status.values()),
                 sum(s == "failed" for s in status.values()))


# -- numbers behind the claims ------------------------------------------------------------

def at(values: np.ndarray, iteration: int) -> np.ndarray:
    """Column of 1-based ``iteration``."""
    return values[:, iteration - 1]


def early_iteration(n_iter: int) -> int:
    return max(1, round(0.1 * n_iter))


def paired(a: Arm, b: Arm, va: np.ndarray, vb: np.ndarray) -> np.ndarray:
    """va - vb over the trial indices both arms have (same initial state and seed)."""
    common, ia, ib = np.intersect1d(a.index, b.index, return_indices=True)
    return va[ia] - vb[ib]


@dataclass
class Claim:
    title: str
    paper: str
    criterion: str
    verdict: str  # reproduced | partly reproduced | not reproduced | not measured
    text: str
    why: list[str] = field(default_factory=list)  # why it did not (fully) reproduce, from the numbers
    numbers: dict[str, Any] = field(default_factory=dict)


def _est(x: np.ndarray) -> Estimate:
    return mean_ci(x)


def _tail(st: Study) -> int:
    """Length of 'the end of the run': the last 10% of the iterations."""
    return early_iteration(st.iterations)


def _per_iteration(values: np.ndarray, first: int, last: int) -> Estimate:
    """Mean increase per iteration of a cumulative curve over iterations first..last (1-based)."""
    before = values[:, first - 2] if first >= 2 else np.zeros(values.shape[0])
    return _est((values[:, last - 1] - before) / max(1, last - first + 1))


def _span(values: list[float], fmt: str = ".2f") -> str:
    """'a' or 'a-b': the range of ``values``."""
    lo, hi = min(values), max(values)
    return f"{lo:{fmt}}" if f"{lo:{fmt}}" == f"{hi:{fmt}}" else f"{lo:{fmt}}-{hi:{fmt}}"


def _at_r(rs: list[float]) -> str:
    return "R_inc = " + ", ".join(f"{r:g}" for r in rs)


def _verdict(flags: list[bool]) -> str:
    return "reproduced" if flags and all(flags) else "partly reproduced" if any(flags) else "not reproduced"


def claim_ratio(st: Study) -> Claim:
    title, paper = "High/low sample ratio where the high-fidelity policy is found", (
        "the optimal high-fidelity policy was found at a high/low-fidelity sample ratio below about 0.4; "
        "R_inc = 5 raises exploration in low fidelity (Fig. 3)")
    base = st.arm("mf", 0.0)
    if base is None:
        return Claim(title, paper, CRITERIA["ratio"], "not measured", "The study has no MF trials at R_inc = 0.")
    n_it, tail = st.iterations, _tail(st)
    parts, numbers = [], {}
    for r in st.r_incs("mf"):
        arm = st.arm("mf", r)
        assert arm is not None
        settle = arm.settle(min_stretch=tail)
        done = settle > 0
        # settling point: the end of iteration i - 1 (i >= 2 for MF, which always starts in low fidelity)
        vals = np.array([arm.hf[k, settle[k] - 2] / arm.lf[k, settle[k] - 2]
                         if settle[k] >= 2 and arm.lf[k, settle[k] - 2] > 0 else np.nan for k in np.nonzero(done)[0]])
        numbers[r] = {"settled": int(done.sum()), "n": arm.n, "ratio": _est(vals),
                      "iteration": _est(settle[done].astype(float)), "final_ratio": _est(arm.hf_lf_ratio()[:, -1])}
        e, it = numbers[r]["ratio"], numbers[r]["iteration"]
        parts.append(f"R_inc = {r:g}: {int(done.sum())}/{arm.n} settled"
                     + (f" (iteration {it.format()}, ratio {e.format()})" if e.n else "")
                     + f", ratio at iteration {n_it} {numbers[r]['final_ratio'].format()}")
    b = numbers[0.0]
    ok = bool(b["settled"] >= b["n"] / 2 and b["ratio"].n and b["ratio"].mean <= 0.5)
    curve = band(base.hf_lf_ratio()).mean
    below = np.nonzero(curve <= 0.4)[0]
    conv_tail = float(base.converged[:, -tail:].mean())
    lf_tail = _per_iteration(base.lf, n_it - tail + 1, n_it)
    plaus_share = _est(ratio(at(base.hf, n_it) - _search_hf(base, n_it), at(base.hf, n_it)))
    text = (f"At R_inc = 0, {b['settled']} of {b['n']} MF trials settled in high fidelity (converged, high-fidelity-only "
            f"trajectories for at least the last {tail} iterations)"
            + (f", at iteration {b['iteration'].format()}, with a high/low ratio of {b['ratio'].format()} at settling"
               if b["ratio"].n else "")
            + ". The mean ratio curve (Fig. 3) is at most 0.4 "
            + (f"from iteration {below[0] + 1} to {below[-1] + 1}" if below.size else "nowhere")
            + f" and ends at {curve[-1]:.2f}. Per R_inc: " + "; ".join(parts) + ".")
    why = []
    if not ok:
        why.append(f"MF is still exploring at the end of the run: over the last {tail} iterations only "
                   f"{100 * conv_tail:.0f}% of its trajectories are converged and it still takes "
                   f"{lf_tail.format()} low-fidelity samples per iteration, so few trials have a settling point, and "
                   f"those that settle late do so after the ratio has climbed")
        why.append(f"plausibility checks are {100 * plaus_share.mean:.0f}% of MF's high-fidelity samples at iteration "
                   f"{n_it} (we count them; the paper may not)")
    r5 = st.arm("mf", 5.0)
    if r5 is not None:
        d = _est(paired(r5, base, at(r5.lf, n_it), at(base.lf, n_it)))
        numbers["lf_increase_r5"] = d
        text += (f" Low-fidelity samples at iteration {n_it}, R_inc = 5 minus R_inc = 0 (paired): {d.format()}, "
                 f"against {_est(at(base.lf, n_it)).format()} at R_inc = 0"
                 + (" - no clear extra low-fidelity exploration at R_inc = 5." if d.n >= 2 and d.low <= 0 <= d.high
                    else "."))
    return Claim(title, paper, CRITERIA["ratio"], "reproduced" if ok else "not reproduced", text, why, numbers)


def _search_hf(arm: Arm, iteration: int) -> np.ndarray:
    """High-fidelity search samples (without plausibility samples) at ``iteration``."""
    return at(arm.hf_search, iteration)


def claim_samples(st: Study) -> Claim:
    title, paper = "High-fidelity samples, SF vs MF", (
        "MF needs far fewer high-fidelity samples until it converges; then both grow at about the same rate (Fig. 4)")
    rs = [r for r in st.r_incs("mf") if st.arm("sf", r) is not None]
    if not rs:
        return Claim(title, paper, CRITERIA["samples"], "not measured", "The study lacks SF or MF trials.")
    early, n_it = early_iteration(st.iterations), st.iterations
    half = n_it // 2
    flags_a, flags_b, parts, numbers, why = [], [], [], {}, []
    for r in rs:
        sf, mf = st.arm("sf", r), st.arm("mf", r)
        assert sf is not None and mf is not None
        es, em = _est(at(sf.hf, early)), _est(at(mf.hf, early))
        frac = em.mean / es.mean if es.mean > 0 else math.nan
        a = bool(frac <= 0.5 and em.high < es.low)
        rate_s, rate_m = _per_iteration(sf.hf, half + 1, n_it), _per_iteration(mf.hf, half + 1, n_it)
        rr = rate_m.mean / rate_s.mean if rate_s.mean > 0 else math.nan
        b = bool(0.8 <= rr <= 1.25)
        flags_a.append(a)
        flags_b.append(b)
        lf_rate = _per_iteration(mf.lf, half + 1, n_it)
        numbers[r] = {"sf_early": es, "mf_early": em, "fraction": frac, "rate_sf": rate_s, "rate_mf": rate_m,
                      "rate_ratio": rr, "mf_lf_rate": lf_rate}
        parts.append(f"R_inc = {r:g}: at iteration {early} MF {em.format()} vs SF {es.format()} high-fidelity samples "
                     f"(MF/SF = {frac:.2f}); per iteration over iterations {half + 1}-{n_it}: MF {rate_m.format()} vs "
                     f"SF {rate_s.format()} (MF/SF = {rr:.2f})")
    text = ("'Far fewer' " + ("holds" if all(flags_a) else "does not hold") + " at every R_inc; 'about the same rate' "
            + ("holds" if all(flags_b) else "holds at " + f"{sum(flags_b)} of {len(rs)}") + ". " + "; ".join(parts) + ".")
    bad_a = [r for r, ok in zip(rs, flags_a) if not ok]
    bad_b = [r for r, ok in zip(rs, flags_b) if not ok]
    if bad_a:
        why.append(f"at {_at_r(bad_a)} MF used {_span([numbers[r]['fraction'] for r in bad_a])} of SF's early "
                   "high-fidelity samples")
    if bad_b:
        why.append(f"at {_at_r(bad_b)} MF's late rate is {_span([numbers[r]['rate_ratio'] for r in bad_b])} of SF's "
                   f"because MF has not converged: it still takes "
                   f"{_span([numbers[r]['mf_lf_rate'].mean for r in bad_b])} low-fidelity samples per iteration in the "
                   "second half, returning to low fidelity whenever it meets unknown pairs, so part of every "
                   "trajectory is sampled there; the paper's 'same rate' describes the phase after convergence, "
                   "which these runs mostly do not reach")
    verdict = _verdict([all(flags_a), all(flags_b)])
    return Claim(title, paper, CRITERIA["samples"], verdict, text, why, numbers)


def claim_efficiency(st: Study) -> Claim:
    title, paper = "Failures per high-fidelity sample, SF vs MF", (
        "MF finds up to about 6 times as many failures per high-fidelity sample as SF early on, approaching parity "
        "after convergence (Fig. 6)")
    rs = [r for r in st.r_incs("mf") if st.arm("sf", r) is not None]
    if not rs:
        return Claim(title, paper, CRITERIA["efficiency"], "not measured", "The study lacks SF or MF trials.")
    early, n_it = early_iteration(st.iterations), st.iterations
    peaks_ok, parity_ok, parts, numbers, why = [], [], [], {}, []
    for r in rs:
        sf, mf = st.arm("sf", r), st.arm("mf", r)
        assert sf is not None and mf is not None
        bs, bm = band(sf.efficiency()), band(mf.efficiency())
        with np.errstate(invalid="ignore", divide="ignore"):
            rr = np.where(bs.mean > 0, bm.mean / bs.mean, np.nan)
        window = rr[:early]
        peak_at = int(np.nanargmax(window)) + 1 if np.any(~np.isnan(window)) else 0
        peak = float(window[peak_at - 1]) if peak_at else math.nan
        final = float(rr[-1])
        p_ok, f_ok = bool(3.0 <= peak <= 12.0), bool(0.67 <= final <= 1.5)
        peaks_ok.append(p_ok)
        parity_ok.append(f_ok)
        hf_frac = _est(at(mf.hf, n_it)).mean / max(1e-12, _est(at(sf.hf, n_it)).mean)
        numbers[r] = {"peak": peak, "peak_at": peak_at, "final": final, "at_early": float(rr[early - 1]),
                      "hf_fraction_final": hf_frac}
        parts.append(f"R_inc = {r:g}: MF/SF peaks at {peak:.2f} (iteration {peak_at}), is {float(rr[early - 1]):.2f} "
                     f"at iteration {early} and {final:.2f} at iteration {n_it} (MF {_band_at(bm, n_it)} vs SF "
                     f"{_band_at(bs, n_it)} failures per high-fidelity sample)")
    bad_p = [r for r, ok in zip(rs, peaks_ok) if not ok]
    bad_f = [r for r, ok in zip(rs, parity_ok) if not ok]
    if bad_p:
        why.append(f"at {_at_r(bad_p)} the early peak is {_span([numbers[r]['peak'] for r in bad_p])}"
                   + ("; SF's mean is barely above zero there, and a ratio of small means is large and noisy"
                      if max(numbers[r]["peak"] for r in bad_p) > 12 else ""))
    if bad_f:
        why.append(f"at {_at_r(bad_f)} there is no parity at iteration {n_it} "
                   f"(MF/SF {_span([numbers[r]['final'] for r in bad_f])}): MF has used only "
                   f"{_span([100 * numbers[r]['hf_fraction_final'] for r in bad_f], '.0f')}% of SF's high-fidelity "
                   "samples by then and neither has converged, so the phase in which both sample high fidelity at the "
                   "same rate, which would bring the ratios together, has barely begun")
    text = (f"Early peak within [3, 12]: {sum(peaks_ok)} of {len(rs)} R_inc values; parity at the end: "
            f"{sum(parity_ok)} of {len(rs)}. " + "; ".join(parts) + ".")
    return Claim(title, paper, CRITERIA["efficiency"], _verdict([all(peaks_ok), all(parity_ok)]), text, why, numbers)


def _band_at(b: Band, iteration: int) -> str:
    j = iteration - 1
    return Estimate(float(b.mean[j]), float(b.low[j]), float(b.high[j]), int(b.n[j])).format()


def _verdict_part(rel: float, diff: Estimate, hf_rel: float | None) -> str:
    bits = []
    if not 0.075 <= rel <= 0.30:
        bits.append(f"{100 * rel:+.1f}% failures, outside 7.5-30%")
    if diff.n < 2 or diff.low <= 0:
        bits.append("the paired interval of the difference reaches zero")
    if hf_rel is not None and hf_rel > 0.10:
        bits.append(f"{100 * hf_rel:+.1f}% high-fidelity samples, more than 10%")
    return ", ".join(bits) or "criterion met"


def claim_marginal(st: Study) -> Claim:
    title, paper = "More failures with the marginal update (R_inc = 5)", (
        "without the marginal update SF stops finding new failures at convergence; R_inc = 5 yields about 15% more "
        "failures, in MF with almost no extra high-fidelity samples (Fig. 5)")
    n_it, half = st.iterations, st.iterations // 2
    parts, numbers, oks, why = [], {}, [], []
    for alg in ("sf", "mf"):
        r0, r5 = st.arm(alg, 0.0), st.arm(alg, 5.0)
        if r0 is None or r5 is None:
            continue
        f0, f5 = at(r0.failures, n_it), at(r5.failures, n_it)
        diff = _est(paired(r5, r0, f5, f0))
        m0, m5 = _est(f0), _est(f5)
        rel = (m5.mean - m0.mean) / m0.mean if m0.mean > 0 else math.nan
        h0, h5 = _est(at(r0.hf, n_it)), _est(at(r5.hf, n_it))
        hrel = (h5.mean - h0.mean) / h0.mean if h0.mean > 0 else math.nan
        ok = bool(0.075 <= rel <= 0.30 and diff.n >= 2 and diff.low > 0)
        if alg == "mf":
            ok = ok and bool(hrel <= 0.10)
        oks.append(ok)
        late0 = _est(at(r0.failures, n_it) - (at(r0.failures, half) if half >= 1 else 0))
        updates = _est(r5.converged.sum(axis=1).astype(float))  # each converged trajectory triggers one update
        numbers[alg] = {"r0": m0, "r5": m5, "relative": rel, "difference": diff, "hf_relative": hrel,
                        "late_new_r0": late0, "updates": updates}
        parts.append(f"{alg.upper()}: {m5.format()} failures at R_inc = 5 vs {m0.format()} at R_inc = 0, "
                     f"{100 * rel:+.1f}% (paired difference {diff.format()}), with {100 * hrel:+.1f}% high-fidelity "
                     f"samples; at R_inc = 0 it still finds {late0.format()} new failures in iterations "
                     f"{half + 1}-{n_it}")
        if not ok:
            why.append(f"{alg.upper()}: {_verdict_part(rel, diff, hrel if alg == 'mf' else None)}; at R_inc = 5 a trial "
                       f"had {updates.format()} converged trajectories, each of which triggers a marginal update (when some "
                       "step has a positive gap)")
    if not oks:
        return Claim(title, paper, CRITERIA["marginal"], "not measured", "The study lacks R_inc = 0 or 5 for SF and MF.")
    if not all(oks):
        why.append("the updates happen but move little: each lowers one pair's reward by R_inc = 5, small next to the "
                   "failure reward (+50) and to the gaps between best and second-best Q it has to close before the "
                   "greedy action changes (our reading, not measured by the study; the paper gives no mechanism for "
                   "its 15%)")
    sf = numbers.get("sf")
    if sf is not None and sf["late_new_r0"].mean > 0:
        why.append("SF at R_inc = 0 does not stop finding new failures: it has not converged, and with puddles even "
                   "a fixed policy produces new distinct (s, a, s') sequences")
    return Claim(title, paper, CRITERIA["marginal"], _verdict(oks), "; ".join(parts) + ".", why if not all(oks) else [],
                 numbers)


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
              ("fig5_failures.png", "failures", "plausible failure scenarios", "Fig. 5: high-fidelity failures"),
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
    algs_all = [a for a in ("mf", "sf", "unidirectional", "random") if any(k[0] == a for k in st.arms)]
    if algs_all and (compare or "random" in algs_all):
        cols = compare or [None]
        style = {"mf": ("C0", "-"), "sf": ("C3", "-"), "unidirectional": ("C2", "--"), "random": ("C7", ":")}
        metrics = [("hf", "high-fidelity samples"), ("failures", "plausible failure scenarios"),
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


# -- tables and report --------------------------------------------------------------------

METRICS = (("high-fidelity samples", "hf"), ("low-fidelity samples", "lf"), ("high/low sample ratio", "hf_lf_ratio"),
           ("plausible failure scenarios", "failures"), ("failures per high-fidelity sample", "efficiency"))


def _metric(arm: Arm, metric: str) -> np.ndarray:
    return {"efficiency": arm.efficiency, "hf_lf_ratio": arm.hf_lf_ratio}.get(metric, lambda: getattr(arm, metric))()


def _arm_order(st: Study) -> list[Arm]:
    order = {"sf": 0, "mf": 1, "unidirectional": 2, "random": 3}
    return [st.arms[k] for k in sorted(st.arms, key=lambda k: (order.get(k[0], 9), k[1] or 0.0))]


def table_iterations(st: Study) -> list[int]:
    its = [i for i in TABLE_ITERATIONS if i <= st.iterations]
    return its if st.iterations in its else its + [st.iterations]


def metric_table(st: Study, metric: str, arms: list[Arm] | None = None) -> str:
    its = table_iterations(st)
    head = "| algorithm | R_inc | n | " + " | ".join(f"it {i}" for i in its) + " |"
    lines = [head, "|" + " --- |" * (3 + len(its))]
    for arm in arms or _arm_order(st):
        if metric in ("lf", "hf_lf_ratio") and arm.algorithm in ("sf", "random"):
            continue
        values = _metric(arm, metric)
        cells = [mean_ci(at(values, i)).format() for i in its]
        lines.append(f"| {arm.label} | {'-' if arm.r_inc is None else f'{arm.r_inc:g}'} | {arm.n} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def _median_censored(x: np.ndarray) -> str:
    """Median over every trial, a trial without a plausible failure counting as 'later than all'."""
    if x.size == 0:
        return "n/a"
    m = float(np.median(np.where(np.isnan(x), np.inf, x)))
    return "not reached" if math.isinf(m) else f"{m:.4g}"


def first_failure_table(st: Study) -> str:
    lines = ["| algorithm | R_inc | found / trials | high-fidelity samples to first failure: median, mean [CI] | "
             "iteration: median | wall time to first failure, s: median, mean [CI] | trial wall time, s: median |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for arm in _arm_order(st):
        found = ~np.isnan(arm.first_hf)
        lines.append(f"| {arm.label} | {'-' if arm.r_inc is None else f'{arm.r_inc:g}'} | {int(found.sum())} / {arm.n} "
                     f"| {_median_censored(arm.first_hf)}, {mean_ci(arm.first_hf).format()} "
                     f"| {_median_censored(arm.first_iteration)} "
                     f"| {_median_censored(arm.first_wall)}, {mean_ci(arm.first_wall).format()} "
                     f"| {float(np.median(arm.wall)):.4g} |")
    return "\n".join(lines)


def claims(st: Study) -> list[Claim]:
    out = [claim_ratio(st), claim_samples(st), claim_efficiency(st), claim_marginal(st)]
    return out


def baseline_paragraph(st: Study) -> str:
    n_it = st.iterations
    rows = []
    for r in (0.0, 5.0):
        bits = []
        for alg in ("mf", "sf", "unidirectional", "random"):
            arm = st.arm(alg, r)
            if arm is None:
                continue
            bits.append(f"{arm.label} {mean_ci(at(arm.failures, n_it)).format()} failures with "
                        f"{mean_ci(at(arm.hf, n_it)).format()} high-fidelity samples")
        if bits:
            rows.append(f"At R_inc = {r:g} after {n_it} iterations: " + "; ".join(bits) + ".")
    arms = [a for a in _arm_order(st) if a.r_inc in (None, 0.0)]
    if len(arms) > 1:
        most = max(arms, key=lambda a: mean_ci(at(a.failures, n_it)).mean)
        best = max(arms, key=lambda a: mean_ci(at(a.efficiency(), n_it)).mean)
        first = min(arms, key=lambda a: mean_ci(a.first_hf).mean if np.any(~np.isnan(a.first_hf)) else math.inf)
        rows.append(f"Among these (R_inc = 0), {most.label} finds the most distinct failure scenarios, {best.label} the "
                    f"most per high-fidelity sample, and {first.label} needs the fewest high-fidelity samples to its "
                    f"first plausible failure ({mean_ci(first.first_hf).format()}; see the last table).")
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
             f"delay {s['high_fidelity_delay_s']} s per sample. {n_done} trials done"
             + (f", {st.pending} pending, {st.failed} failed (the report uses the done ones only)"
                if st.pending or st.failed else "")
             + f"; {len(st.runs)} run(s), {sum(wall):.1f} s of wall time in total. Learner: "
             + ", ".join(f"{k} = {v}" for k, v in cfg["learner"].items() if k in
                         ("gamma", "epsilon", "delta", "beta", "m_known", "m_unknown", "t_max", "plausibility_samples"))
             + ". Versions: " + ", ".join(f"{k} {v}" for k, v in st.row.versions.items() if k != "platform")
             + f"; {st.row.versions.get('platform', platform.platform())}.", "",
             "Definitions: high-fidelity samples count every call to the highest fidelity (search and "
             "plausibility checks); failures are distinct failure scenarios that passed the plausibility check; "
             "failures per high-fidelity sample are per-trial ratios averaged over trials; intervals are 95% "
             "Student-t intervals over trials. Initial states are drawn per trial index (uniform, with the "
             "grid world's rejection rule) and shared by all algorithms and R_inc values of that index, and so are "
             "the seeds: trials of one algorithm and index at different R_inc coincide until their first marginal "
             "update, which is why their early curves overlap (a paired design). The x axes are logarithmic. "
             "Verdicts follow criteria fixed before the full study was run.", ""]
    lines += ["## Claims of the paper", ""]
    for c in cl:
        why = "; ".join(c.why)
        lines += [f"### {c.title}: {c.verdict}", "", f"*Paper:* {c.paper}. *Criterion:* {c.criterion}.", "",
                  c.text + (f" **Why not:** {why}." if why else ""), ""]
    bp = baseline_paragraph(st)
    if bp:
        lines += ["### All algorithms", "", bp, ""]
    lines += ["## Figures", ""]
    for name in figs:
        lines += [f"![{name}]({name})", ""]
    lines += ["## Tables (mean [95% CI] over trials)", ""]
    for title, metric in METRICS:
        lines += [f"### {title}", "", metric_table(st, metric), ""]
    lines += ["## Time to the first plausible failure", "",
              f"High-fidelity delay: {s['high_fidelity_delay_s']} s per sample"
              + (" (no delay: wall times measure computation only)" if not s["high_fidelity_delay_s"] else "")
              + ". Medians are over every trial, one without a plausible failure counting as later than all others; "
              "means and intervals are over the trials that found one (so they flatter an algorithm that sometimes "
              "finds none).", "",
              first_failure_table(st), ""]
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
