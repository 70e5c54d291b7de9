"""The learner's parameters: one documented object, also the [learner] table of a config."""
from __future__ import annotations

from typing import Literal

import msgspec


class LearnerSettings(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """Parameters of MF-RL-falsify; defaults are the paper's (Section IV)."""

    gamma: float = 0.95  # discount factor
    epsilon: float = 0.25  # KWIK accuracy (Hoeffding epsilon)
    delta: float = 0.5  # KWIK confidence (Hoeffding delta)
    beta: float | list[float] = 1250.0  # fidelity bound beta_d between d and d+1 (one value, or one per pair of neighbours)
    m_known: int = 10  # known pairs in a row before moving up a fidelity
    m_unknown: int = 5  # unknown pairs in a row before moving down a fidelity
    t_max: int = 20  # steps per trajectory
    r_inc: float = 0.0  # marginal update decrement R_inc (0: no marginal update)
    plausibility_samples: int = 20  # most samples of fidelity D to check one transition
    fidelity_check: bool = True  # use Q_{d-1} + beta only while |Q_d - Q_{d-1}| <= beta
    convergence: Literal["met", "end"] = "met"  # a trajectory is converged if every pair was known when met, or at its end
    episodic_switch: Literal["replay", "end"] = "replay"  # at a switch into an episodic fidelity: replay the trajectory there, or end it
    vi_tolerance: float = 1e-6  # value iteration stops when no Q moves by more
    vi_max_sweeps: int = 10_000

    def __post_init__(self) -> None:
        checks = [
            (0.0 < self.gamma < 1.0, f"gamma must be in (0, 1), got {self.gamma}"),
            (self.epsilon > 0, f"epsilon must be positive, got {self.epsilon}"),
            (0.0 < self.delta < 1.0, f"delta must be in (0, 1), got {self.delta}"),
            (self.m_known >= 1, f"m_known must be at least 1, got {self.m_known}"),
            (self.m_unknown >= 1, f"m_unknown must be at least 1, got {self.m_unknown}"),
            (self.t_max >= 1, f"t_max must be at least 1, got {self.t_max}"),
            (self.r_inc >= 0, f"r_inc must be non-negative, got {self.r_inc}"),
            (self.plausibility_samples >= 1, f"plausibility_samples must be at least 1, got {self.plausibility_samples}"),
            (self.vi_tolerance > 0, f"vi_tolerance must be positive, got {self.vi_tolerance}"),
            (self.vi_max_sweeps >= 1, f"vi_max_sweeps must be at least 1, got {self.vi_max_sweeps}"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    def betas(self, n_fidelities: int) -> list[float]:
        """beta_d for d = 1 .. D-1 (between fidelity d and d+1)."""
        if isinstance(self.beta, list):
            if len(self.beta) != n_fidelities - 1:
                raise ValueError(f"beta lists {len(self.beta)} values; {n_fidelities} fidelities need {n_fidelities - 1}")
            return [float(b) for b in self.beta]
        return [float(self.beta)] * max(0, n_fidelities - 1)
