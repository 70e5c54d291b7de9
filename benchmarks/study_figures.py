#!/usr/bin/env python3
"""The README's extra study figures from a study database: settling, plausibility share, first HF search sample.

    python benchmarks/study_figures.py results/paper-study.sqlite [--study ID]

Per (algorithm, R_inc) arm among SF and MF at R_inc 0 and 5: trials settled (Arm.settle, 100
iterations), the converged share of the last 100 trajectories, high-fidelity (HF) and
low-fidelity samples at the last iteration, plausible failures (sequences, paths), and for MF
the plausibility checks' share of the HF samples - the mean of per-trial ratios and the pooled
share (all checks over all HF samples) - and the iteration of the first HF *search* sample;
then each claim's verdict (learner/study/claims.py).
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from mfrl.learner.study.data import load_study
from mfrl.learner.study.db import StudyDB


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("db")
    ap.add_argument("--study", type=int, default=None)
    args = ap.parse_args(argv)
    with StudyDB(args.db) as db:
        st = load_study(db, args.study)
    print(f"study {st.row.name}: {st.iterations} iterations")
    for alg in ("sf", "mf", "unidirectional"):
        for r in (0.0, 5.0):
            arm = st.arm(alg, r)
            if arm is None:
                continue
            settled = arm.settle(100)
            conv = arm.converged[:, -100:].mean()
            line = (f"{arm.label:4s} R_inc={r:g}: n={arm.n}, settled {int((settled > 0).sum())}/{arm.n}, "
                    f"converged share of the last 100 trajectories {conv:.2f}, HF {arm.hf[:, -1].mean():.0f}, "
                    f"LF {arm.lf[:, -1].mean():.0f}, failures {arm.failures[:, -1].mean():.1f} "
                    f"(paths {arm.paths[:, -1].mean():.1f}, failure states {arm.places[:, -1].mean():.2f})")
            if alg == "mf":
                plaus = arm.hf[:, -1] - arm.hf_search[:, -1]
                per_trial = np.where(arm.hf[:, -1] > 0, plaus / np.maximum(arm.hf[:, -1], 1), np.nan)
                first_search = [int(np.argmax(row > 0)) + 1 if (row > 0).any() else None for row in arm.hf_search]
                seen = sorted(x for x in first_search if x is not None)
                line += (f"; plausibility checks: mean of per-trial shares {np.nanmean(per_trial):.3f}, pooled "
                         f"{plaus.sum():.0f}/{arm.hf[:, -1].sum():.0f} = {plaus.sum() / arm.hf[:, -1].sum():.3f}; "
                         f"first HF search sample: earliest iteration {seen[0] if seen else '-'}, median "
                         f"{np.median(seen) if seen else '-'}, never in {sum(x is None for x in first_search)} trials")
            print(line)
    from mfrl.learner.study.claims import claims

    for c in claims(st):
        extra = ""
        if "sf" in c.numbers and "relative" in c.numbers.get("sf", {}):
            extra = "; ".join(f"{a.upper()} {100 * c.numbers[a]['relative']:+.1f}% (paired {c.numbers[a]['difference'].format()})"
                              for a in ("sf", "mf") if a in c.numbers)
        print(f"claim: {c.title}: {c.verdict}" + (f" [{extra}]" if extra else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
