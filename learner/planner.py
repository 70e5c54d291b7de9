"""Value iteration on a learned (knowledge) model, vectorised with numpy.

The model is sparse: a list of outcomes (pair, next state, probability, terminal).
One sweep computes, for every pair at once,

    Q(s, a) = R(s, a) + gamma * sum_{s'} T(s' | s, a) * [not terminal] * max_a' Q(s', a')

for known pairs, and holds unknown pairs at their optimistic value H(s, a) - or, for the
pairs in ``uniform`` (the paper's literal initial model), backs them up as if they had
reward R_max and uniform transitions over the S states planned on:

    Q(s, a) = R_max + gamma * (1 / S) * sum_{s'} max_a' Q(s', a').
 Sweeps run
until no Q moves by more than ``tolerance`` (or ``max_sweeps``), warm-started from the
previous Q of the same fidelity.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PlannerSettings:
    gamma: float = 0.95
    tolerance: float = 1e-6
    max_sweeps: int = 10_000


@dataclass
class PlanningModel:
    """A finite MDP over ``n_states`` x ``n_actions`` pairs, known pairs modelled, others not.

    ``out_pair`` holds flat pair indices ``s * n_actions + a``; ``out_prob`` sums to 1 over
    the outcomes of every known pair. ``heuristic`` is the optimistic value of unknown pairs.
    """

    n_states: int
    n_actions: int
    known: np.ndarray  # (S, A) bool
    reward: np.ndarray  # (S, A) expected reward of known pairs (shaping included)
    heuristic: np.ndarray  # (S, A) value of unknown pairs
    out_pair: np.ndarray
    out_next: np.ndarray
    out_prob: np.ndarray
    out_terminal: np.ndarray
    uniform: np.ndarray | None = None  # (S, A) bool: unknown pairs modelled as R_max + uniform transitions
    uniform_reward: float = 0.0  # R_max, the reward of the ``uniform`` pairs


@dataclass(frozen=True)
class PlanResult:
    q: np.ndarray
    sweeps: int
    converged: bool
    residual: float


def value_iteration(model: PlanningModel, q0: np.ndarray | None, settings: PlannerSettings) -> PlanResult:
    """Solve ``model`` by value iteration, starting from ``q0`` (rows beyond it start at H)."""
    S, A = model.n_states, model.n_actions
    known = model.known.ravel()
    base = np.where(known, model.reward.ravel(), model.heuristic.ravel())
    uniform = None if model.uniform is None else model.uniform.ravel() & ~known
    if uniform is not None:
        base = np.where(uniform, model.uniform_reward, base)
    # Outcomes of unknown pairs do not enter the backup; terminal outcomes add no future value.
    keep = known[model.out_pair] & ~model.out_terminal
    pair, nxt = model.out_pair[keep], model.out_next[keep]
    weight = settings.gamma * model.out_prob[keep]

    q = model.heuristic.ravel().copy()
    if q0 is not None:
        rows = min(q0.shape[0], S)
        q[: rows * A] = q0[:rows].ravel()
    q = np.where(known if uniform is None else known | uniform, q, base)

    residual, sweeps = np.inf, 0
    while sweeps < settings.max_sweeps:
        v = q.reshape(S, A).max(axis=1)
        future = np.bincount(pair, weights=weight * v[nxt], minlength=S * A)
        q_new = base + future
        if uniform is not None:
            q_new = q_new + np.where(uniform, settings.gamma * v.mean(), 0.0)
        residual = float(np.max(np.abs(q_new - q))) if q.size else 0.0
        q = q_new
        sweeps += 1
        if residual <= settings.tolerance:
            break
    return PlanResult(q=q.reshape(S, A), sweeps=sweeps, converged=residual <= settings.tolerance, residual=residual)


def greedy(q_row: np.ndarray) -> int:
    """The greedy action of one Q row; ties go to the lowest action index."""
    return int(np.argmax(q_row))


def marginal(q_row: np.ndarray) -> float:
    """Best minus second-best Q of one state (0 with a single action)."""
    if q_row.shape[0] < 2:
        return 0.0
    top2 = np.partition(q_row, -2)[-2:]
    return float(top2[1] - top2[0])
