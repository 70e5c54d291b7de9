"""One study loaded from its database: per-arm curves, and the helpers the claims read them with."""
from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from mfrl.learner.study.db import StudyDB, StudyRow
from mfrl.learner.study.stats import ratio

# -- loading ------------------------------------------------------------------------------

@dataclass
class Arm:
    """The done trials of one (algorithm, R_inc): curves of shape (trials, iterations)."""

    algorithm: str
    r_inc: float | None
    index: np.ndarray  # trial index of each row (rows sorted by it)
    hf: np.ndarray  # cumulative high-fidelity samples (search + checks and re-runs)
    hf_search: np.ndarray  # cumulative high-fidelity search samples only
    lf: np.ndarray  # cumulative low-fidelity samples (all lower fidelities)
    failures: np.ndarray  # cumulative distinct confirmed failures (one per highest-fidelity state path)
    paths: np.ndarray  # the same count (a confirmed failure is its state path; kept for the figures' names)
    places: np.ndarray  # cumulative distinct failure states among the confirmed failures
    in_high: np.ndarray  # bool: fidelity in use at the end of the iteration is the highest
    converged: np.ndarray  # bool: the iteration's trajectory was converged
    first_hf: np.ndarray  # high-fidelity samples to the first confirmed failure (NaN: none)
    first_wall: np.ndarray  # wall time to the first confirmed failure, s (NaN: none)
    first_iteration: np.ndarray
    wall: np.ndarray  # wall time of the trial, s
    end_states: np.ndarray  # distinct failure states among a trial's confirmed failures

    @property
    def n(self) -> int:
        return int(self.hf.shape[0])

    @property
    def iterations(self) -> int:
        return int(self.hf.shape[1])

    @property
    def label(self) -> str:
        name = {"sf": "SF", "mf": "MF", "unidirectional": "unidirectional MF", "random": "random search",
                "cross-entropy": "cross-entropy"}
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
        return self.arms.get((algorithm, None if algorithm in ("random", "cross-entropy") else r_inc))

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
    paths = np.zeros((T, n_iter))
    places = np.zeros((T, n_iter))
    last = np.zeros(T, dtype=np.int64)  # iterations a trial ran (fewer than n_iter: its HF budget ended it)
    in_high = np.zeros((T, n_iter), dtype=bool)
    conv = np.zeros((T, n_iter), dtype=bool)
    tops = {tid: json.loads(t["fidelities"])[-1] for tid, t in by_id.items()}
    c = db.conn
    for tid, it, plaus, pf, pp, ps, fid, cv in c.execute(
            "SELECT i.trial_id, i.iteration, i.plausibility_samples, i.confirmed_failures, i.confirmed_failures, "
            "i.confirmed_failure_states, i.fidelity, i.converged "
            "FROM iterations i JOIN trials t ON t.trial_id = i.trial_id WHERE t.study_id = ? AND t.status = 'done'",
            (sid,)):
        k, j = pos[tid], it - 1
        hf[k, j] += plaus
        fails[k, j] = pf
        paths[k, j], places[k, j] = pp, ps
        last[k] = max(last[k], it)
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
    # A trial its HF budget ended early keeps its final counts for the iterations it did not run.
    for k in np.flatnonzero((last < n_iter) & (last > 0)):
        j = last[k]
        for curve in (hf, hf_search, lf, fails, paths, places):  # not in_high, converged: it did not settle
            curve[k, j:] = curve[k, j - 1]
    ends: dict[int, set] = {tid: set() for tid in ids}
    for tid, place in c.execute(
            "SELECT f.trial_id, f.failure_state FROM failures f JOIN trials t ON t.trial_id = f.trial_id "
            "WHERE t.study_id = ? AND t.status = 'done'", (sid,)):
        ends[tid].add(tuple(json.loads(place)))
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
                        fails[rows], paths[rows], places[rows], in_high[rows], conv[rows], col(tids, "first_failure_high_fidelity_samples"),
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
