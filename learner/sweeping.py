"""Incremental replanning (``planning = "incremental"``): prioritized sweeping on the knowledge model.

Full value iteration (learner/planner.py) backs up every pair of fidelity d on every replan,
although a replan follows one small change: a pair became known (or unknown again), or the
shaping of one pair was lowered. Prioritized sweeping (Moore and Atkeson 1993) backs up only
the pairs whose model changed, then the predecessors of every state whose value moved, the
largest move first, until no value moves by more than the planner's tolerance.

What this planner keeps for one fidelity d, beside Q_d itself:

* ``seen``: per state, the value V(s) = max_a Q_d(s, a) its predecessors were last backed up
  against. A state whose V has moved from ``seen`` by more than ``tolerance`` waits in the
  queue (priority: the size of the move); popping it backs up all its predecessors.
* the predecessor index: next state -> pairs with an outcome slot to it, in the knowledge of
  d and every fidelity above (whose knowledge d reads through), and the pair -> slots index;
  both built vectorised once, then extended slot by slot as the knowledge grows.
* cursors into each knowledge's change log (``Knowledge.changed``: every sample of a pair
  known before or after it) and into the shaping log (``KnowledgeBase.shaped``): the pairs
  whose model changed since the last plan of d.

Accuracy. After a full value iteration that stopped on its rule (no Q moved by more than
tol), every pair's Q is its backup against a V within tol of ``seen``. Sweeping keeps that
invariant (a pair is backed up against the current V, every state stays within tol of
``seen`` or is queued, and popping a state re-backs-up all its predecessors against it), so
when the queue is empty every known pair's Bellman residual is at most gamma * 2 tol, and
Q is within 2 tol gamma / (1 - gamma) of the model's fixed point Q* - twice the bound of
value iteration's own stopping rule (tol gamma / (1 - gamma)). Incremental and full Q
therefore differ by at most 3 tol gamma / (1 - gamma). Unknown pairs hold their heuristic
exactly, as in full value iteration.

The learner (``MFRLFalsify.plan``) uses this only where a change is local: it falls back to
full value iteration for the first plan, after a full plan that did not converge, with
``optimism = "model"`` (an unknown pair's value depends on the mean of all V), at d > 0 when
rho is not the identity, Q_{d-1} was replanned (the heuristic changed everywhere) or the
in-fidelity test changed its verdict (its Q, planned with Q_{d-1} for the unknown pairs, is
swept by a planner of its own), and when a sweep would back up more than 2% of the pairs (at least
1,000: past that a sweep costs about what value iteration does; value iteration then starts
from the partly swept Q, which only warms it).
"""
from __future__ import annotations

import heapq

import numpy as np

from mfrl.learner.knowledge import KnowledgeBase


class _SlotIndex:
    """key -> values over the outcome slots of some knowledges: a CSR block built once, vectorised,
    and a dict for the slots added since."""

    def __init__(self, keys: np.ndarray, values: np.ndarray, n_keys: int) -> None:
        order = np.argsort(keys, kind="stable")
        self.values = values[order]
        self.start = np.zeros(n_keys + 1, dtype=np.int64)
        np.cumsum(np.bincount(keys, minlength=n_keys), out=self.start[1:])
        self.n_keys = n_keys
        self.extra: dict[int, list[int]] = {}

    def add(self, key: int, value: int) -> None:
        self.extra.setdefault(key, []).append(value)

    def get(self, key: int) -> list[int]:
        out = self.values[self.start[key]:self.start[key + 1]].tolist() if key < self.n_keys else []
        more = self.extra.get(key)
        return out + more if more else out


class SweepingPlanner:
    """Prioritized sweeping for fidelity d of ``K`` (see the module docstring)."""

    def __init__(self, K: KnowledgeBase, d: int, gamma: float, tolerance: float, unit: float) -> None:
        """``tolerance``: value iteration's (in planning units); ``unit``: the reward unit the
        learner plans in (learned rewards are divided by it, as in ``MFRLFalsify.planning_model``)."""
        self.K, self.d, self.gamma, self.tolerance, self.unit = K, d, gamma, tolerance, unit
        K.log_changes = True  # the logs this planner reads (full planning keeps none)
        self.valid = False  # a converged full plan gave the baseline
        self.seen = np.zeros(0)
        self.cursors = [0] * len(K.levels)  # per level >= d: position in its change log
        self.shaped = 0  # position in K.shaped
        self.indexed = [0] * len(K.levels)  # per level: outcome slots already in the indexes
        self.preds: _SlotIndex | None = None  # next state -> pairs
        self.slots: list[_SlotIndex | None] = [None] * len(K.levels)  # per level: pair -> slots
        self.backups = 0  # pairs backed up by the last sweep

    # -- bookkeeping -------------------------------------------------------------------

    def pending(self) -> set[int]:
        """The flat pairs whose model may have changed since the last plan of d (and consumes them)."""
        K, dirty = self.K, set()
        for L in range(self.d, len(K.levels)):
            log = K.levels[L].changed
            dirty.update(log[self.cursors[L]:])
            self.cursors[L] = len(log)
        dirty.update(K.shaped[self.shaped:])
        self.shaped = len(K.shaped)
        return dirty

    def rebase(self, q: np.ndarray, rows: int, valid: bool) -> None:
        """After a full value iteration giving ``q``: every change so far is in it. ``valid``: it
        converged and the next change may be swept (else the next plan is value iteration too,
        and ``seen`` is not worth computing)."""
        self.pending()
        self.valid = valid
        if valid:
            self.seen = q[:rows].max(axis=1) if rows else np.zeros(0)

    def _index(self) -> None:
        """Bring the predecessor and slot indexes up to date with the knowledge (new slots only)."""
        K, A = self.K, self.K.n_actions
        levels = range(self.d, len(K.levels))
        if self.preds is None:
            rows = max(len(K.states), 1)
            nexts = [K.levels[L].out_next[:K.levels[L].n_outcomes] for L in levels]
            pairs = [K.levels[L].out_pair[:K.levels[L].n_outcomes] for L in levels]
            self.preds = _SlotIndex(np.concatenate(nexts), np.concatenate(pairs), rows)
            for L in levels:
                n = K.levels[L].n_outcomes
                self.slots[L] = _SlotIndex(K.levels[L].out_pair[:n], np.arange(n), rows * A)
                self.indexed[L] = n
        for L in levels:
            level, slots = K.levels[L], self.slots[L]
            for k in range(self.indexed[L], level.n_outcomes):
                self.preds.add(int(level.out_next[k]), int(level.out_pair[k]))
                slots.add(int(level.out_pair[k]), k)  # type: ignore[union-attr]
            self.indexed[L] = level.n_outcomes

    # -- the sweep ---------------------------------------------------------------------

    def sweep(self, q: np.ndarray, rows: int, lower: np.ndarray | None, bonus: float, work_limit: int) -> bool:
        """Update ``q`` (Q_d, at least ``rows`` rows) in place; False if more than ``work_limit``
        backups were needed (``q`` is then partly swept: a warm start for value iteration).

        Unknown pairs take ``lower[s, a] + bonus`` (``lower`` None: ``bonus``), as plan(d)'s heuristic.
        """
        K, A, d, gamma, tol = self.K, self.K.n_actions, self.d, self.gamma, self.tolerance
        self._index()
        if self.seen.shape[0] < rows:  # states discovered since: all their pairs at the heuristic
            self.seen = np.concatenate([self.seen, q[self.seen.shape[0]:rows].max(axis=1)])
        seen, levels, shaping, unit = self.seen, K.levels, K.shaping, self.unit
        top = range(len(levels) - 1, d - 1, -1)
        preds, slot_index = self.preds, self.slots

        def backup(p: int) -> float:
            s, a = divmod(p, A)
            for L in top:
                level = levels[L]
                if level.known(s, a):
                    break
            else:
                return bonus if lower is None else float(lower[s, a]) + bonus
            n = level.count[s, a]
            base = level.reward_sum[s, a] / n / unit + shaping[s, a]
            future = 0.0
            for k in slot_index[L].get(p):  # type: ignore[union-attr]
                if not level.out_terminal[k]:
                    future += gamma * (level.out_count[k] / n) * q[level.out_next[k]].max()
            return float(base + future)

        heap: list[tuple[float, int]] = []
        self.backups = 0

        def back_up(pairs) -> None:
            states = set()
            for p in pairs:
                s, a = divmod(p, A)
                q[s, a] = backup(p)
                states.add(s)
            self.backups += len(pairs)
            for s in states:
                move = abs(float(q[s].max()) - seen[s])
                if move > tol:
                    heapq.heappush(heap, (-move, s))

        back_up(self.pending())
        while heap:
            if self.backups > work_limit:
                return False
            _, s = heapq.heappop(heap)
            v = float(q[s].max())
            if abs(v - seen[s]) <= tol:
                continue  # a stale entry: already propagated
            seen[s] = v
            back_up(set(preds.get(s)))  # type: ignore[union-attr]
        return True
