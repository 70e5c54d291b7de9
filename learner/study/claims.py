"""The paper's claims, each judged by a criterion fixed before the full study was run.

Every claim counts failures as distinct confirmed failures - failures the highest fidelity
itself produced, one per state path it visited (issue 16; before it, distinct plausible (s, a,
s') sequences); each criterion says so (``COUNTED``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mfrl.learner.study.data import Arm, Study, at, early_iteration, paired
from mfrl.learner.study.stats import Band, Estimate, band, mean_ci, ratio

COUNTED = "failures counted as distinct confirmed failures (one per high-fidelity state path)"

# Fixed before the full study was run; never adjusted to the outcome.
CRITERIA = {
    "ratio": "reproduced if at least half of the MF trials at R_inc = 0 settle in high fidelity and the mean "
             "high/low sample ratio at settling is at most 0.5 (0.4, 'about', with 25% slack)",
    "samples": "(a) 'far fewer': at 10% of the iterations, mean MF high-fidelity samples at most half of SF's with "
               "disjoint 95% intervals, at every R_inc; (b) 'about the same rate': over the second half of the "
               "iterations, MF's mean high-fidelity samples per iteration within a factor 1.25 of SF's, at every R_inc. "
               "Reproduced if both hold, partly if one does",
    "efficiency": f"({COUNTED}) reproduced if the peak, over the first 10% of the iterations, of the ratio of mean failures per "
                  "high-fidelity sample MF / SF (where SF's is positive) lies in [3, 12] (within a factor 2 of 6) "
                  "and at the last iteration the ratio lies in [0.67, 1.5] (parity), judged per R_inc",
    "marginal": f"({COUNTED}) reproduced if at the last iteration the mean number of failures at R_inc = 5 exceeds that at "
                "R_inc = 0 by 7.5% to 30% (within a factor 2 of 15%) with a 95% interval of the paired difference "
                "(same initial state and seed) above 0, for SF and for MF; for MF, also at most 10% more "
                "high-fidelity samples ('almost no extra')",
    # Added before the study was first run with the dead-end terminal (issue 9); the four criteria above are unchanged.
    "marginal_paths": "the R_inc = 5 claim judged again on distinct failure state paths (the states visited, actions "
                      "aside) instead of (s, a, s') sequences, with the same thresholds as 'marginal' (7.5% to 30% more "
                      "at the last iteration, paired 95% interval above 0, for SF and MF; MF at most 10% more "
                      "high-fidelity samples). Reported next to the verdict on sequences, which stays the claim's verdict",
}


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
    paths_text, numbers["paths"] = _marginal_on_paths(st)
    criterion = CRITERIA["marginal"] + ". Beside it, " + CRITERIA["marginal_paths"]
    return Claim(title, paper, criterion, _verdict(oks), "; ".join(parts) + ". " + paths_text,
                 why if not all(oks) else [], numbers)


def _marginal_on_paths(st: Study) -> tuple[str, dict[str, Any]]:
    """The R_inc = 5 claim on distinct failure state paths (criterion ``marginal_paths``), beside the verdict."""
    n_it, parts, oks, numbers = st.iterations, [], [], {}
    for alg in ("sf", "mf"):
        r0, r5 = st.arm(alg, 0.0), st.arm(alg, 5.0)
        if r0 is None or r5 is None:
            continue
        p0, p5 = at(r0.paths, n_it), at(r5.paths, n_it)
        diff, m0 = _est(paired(r5, r0, p5, p0)), _est(p0)
        rel = (_est(p5).mean - m0.mean) / m0.mean if m0.mean > 0 else math.nan
        h0 = _est(at(r0.hf, n_it)).mean
        hrel = (_est(at(r5.hf, n_it)).mean - h0) / h0 if h0 > 0 else math.nan
        ok = bool(0.075 <= rel <= 0.30 and diff.n >= 2 and diff.low > 0 and (alg == "sf" or hrel <= 0.10))
        oks.append(ok)
        numbers[alg] = {"relative": rel, "difference": diff, "ok": ok}
        parts.append(f"{alg.upper()} {100 * rel:+.1f}% (paired difference {diff.format()})")
    if not oks:
        return "", numbers
    return ("Counted as distinct failure state paths (criterion 'marginal_paths'): " + "; ".join(parts)
            + f" - {_verdict(oks)} on that count.", numbers)



def claims(st: Study) -> list[Claim]:
    out = [claim_ratio(st), claim_samples(st), claim_efficiency(st), claim_marginal(st)]
    return out
