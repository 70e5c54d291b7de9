"""The learner's parameters: one documented object, also the [learner] table of a config.

Two profiles. ``LearnerSettings()`` - every field's default - is the paper's profile
(Section IV's values, Algorithm 1's greedy choice and unbounded marginal update). A config
table is resolved by ``resolve_profile``: ``profile = "paper"`` fills every unset key with
the paper's value, ``profile = "product"`` (a config's default) with ``PRODUCT`` - the one
place where the product defaults differ from the paper.
"""
from __future__ import annotations

from typing import Any, Literal

import msgspec

Profile = Literal["paper", "product"]

# The settings compared with rewards or values: what ``reward_units`` measures.
REWARD_KEYS = ("beta", "r_inc", "r_inc_max", "repeat_penalty", "temperature", "vi_tolerance")

# The product defaults, where they differ from the paper's (all other keys: the paper's).
# Chosen by benchmarks/select_defaults.py on the budgeted benchmark's selection seeds
# (1000.., never the table's 0..9); docs/defaults.md says how and shows the figures.
# Every reward-valued key is in units of the largest reward magnitude the simulators announce
# (reward_units = "relative"), so a simulator with rewards x10 gets the very same search: on
# the home domains (|reward| <= 50) beta = 25 is the paper's 1,250 and temperature 0.1 the
# earlier product's 5. A pair whose samples all gave one outcome is known after
# ceil(ln(1/delta) / epsilon) = 3 of them (learn_determinism), whatever the simulator declares.
# A fidelity is also left upwards once m_known pairs in a row became known there without moving
# its optimistic value of the search's start (move_up = "settled": a noisy fidelity's sampled runs
# never give m_known known pairs in a row). A trajectory that ends in a failure path already
# confirmed lowers, by repeat_penalty, the reward of its pair that the fewest confirmed failure
# paths share (down to one reward unit at most), so the search turns to failures it has not found.
PRODUCT: dict[str, Any] = {
    "reward_units": "relative",
    "beta": 25.0,
    "temperature": 0.1,
    "learn_determinism": True,
    "reproduction_tries": 3,
    "move_up": "settled",
    "repeat_penalty": 0.01,
}


class LearnerSettings(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """Parameters of MF-RL-falsify; defaults are the paper's (Section IV)."""

    profile: Profile = "paper"  # which profile filled the keys a config left unset (see resolve_profile)
    gamma: float = 0.95  # discount factor
    epsilon: float = 0.25  # KWIK accuracy (Hoeffding epsilon)
    delta: float = 0.5  # KWIK confidence (Hoeffding delta)
    beta: float | list[float] = 1250.0  # fidelity bound beta_d between d and d+1 (one value, or one per pair of neighbours)
    m_known: int = 10  # known pairs in a row before moving up a fidelity
    move_up: Literal["run", "settled"] = "run"  # up after m_known known pairs met in a row (the paper's), or also,
    # at a fidelity that has shown noise, after m_known pairs in a row became known there without moving
    # max_a Q_d(s0, a) (learner/mfrl.py)
    m_unknown: int = 5  # unknown pairs in a row before moving down a fidelity
    t_max: int = 20  # steps per trajectory
    r_inc: float = 0.0  # marginal update decrement R_inc (0: no marginal update)
    r_inc_max: float = 0.0  # bound on one pair's total shaping (0: unbounded, the paper's)
    repeat_penalty: float = 0.0  # a failure path found again: lower the reward of its pair the fewest confirmed
    # failure paths share by this much, down to minus the largest announced |reward| (0: off, the paper's)
    temperature: float = 0.0  # softmax temperature of the action choice over Q_d (0: greedy, the paper's)
    optimism: Literal["values", "model"] = "values"  # unknown pairs: fixed optimistic values, or the uniform R_max model
    trust_deterministic: bool = False  # a fidelity whose info says deterministic knows a pair after one sample
    learn_determinism: bool = False  # a pair whose samples all gave one outcome is known after ceil(ln(1/delta) /
    # epsilon) of them (learner/knowledge.py), and unknown again at a second outcome
    reward_units: Literal["absolute", "relative"] = "absolute"  # beta, r_inc, r_inc_max, temperature and
    # vi_tolerance in the simulators' reward units, or in units of the largest announced |reward| (scale-free)
    absolute_keys: tuple[str, ...] = ()  # with reward_units = "relative": the reward-valued keys given in the
    # simulators' reward units all the same (resolve_profile: the ones a product table sets without naming reward_units)
    plausibility_samples: int = 20  # most samples of fidelity D to check one transition (episodic D: most tries)
    confirmation: Literal["failure", "transitions"] = "failure"  # D must give each step with its flags (the last
    # a failure), or - the paper's literal check - each next state alone (learner/plausibility.py)
    episodic_check: tuple[Literal["steps", "closed-loop", "open-loop"], ...] = ("steps", "open-loop")  # episodic D:
    # the checks tried in order until one confirms: each step tried with several seeds (the episode
    # replayed up to it); the scenario's actions, then the learner's policy off its path; the actions
    # replayed whatever D does (learner/plausibility.py)
    reproduction_tries: int = 0  # fresh re-runs in D of every confirmed failure, to measure its likelihood
    fidelity_check: bool = True  # use Q_{d-1} + beta only while |Q_d - Q_{d-1}| <= beta
    convergence: Literal["met", "end"] = "met"  # a trajectory is converged if every pair was known when met, or at its end
    episodic_switch: Literal["replay", "end"] = "replay"  # at a switch into an episodic fidelity: replay the trajectory there, or end it
    reset_seed: Literal["run", "trajectory"] = "run"  # episodes begin with the run's reset seed, or each
    # trajectory with its own (a new scene per trajectory; a campaign without initial_state also starts
    # each trajectory where the highest fidelity's reset puts it for that seed)
    vi_tolerance: float = 1e-6  # value iteration stops when no Q moves by more
    vi_max_sweeps: int = 10_000
    planning: Literal["full", "incremental"] = "full"  # each replan: value iteration over every pair, or
    # prioritized sweeping from the pairs whose model changed, value iteration where a change is not
    # local (learner/sweeping.py); the same Q within the planner's accuracy
    workers: int = 1  # trajectories in flight at once, in lockstep rounds sharing one knowledge base and one
    # planner, each step's samples of a fidelity drawn in one sample_batch (learner/concurrent.py; 1: Algorithm 1's
    # one at a time; > 1: an episodic fidelity gets one simulator object per trajectory slot, learner/slots.py)
    ce_population: int = 25  # cross-entropy baseline: trajectories per generation (N)
    ce_elite_fraction: float = 0.2  # cross-entropy baseline: share of a generation kept as elite (rho)
    ce_smoothing: float = 0.7  # cross-entropy baseline: weight of the elite frequencies in the update (alpha)

    def __post_init__(self) -> None:
        checks = [
            (0.0 < self.gamma < 1.0, f"gamma must be in (0, 1), got {self.gamma}"),
            (self.epsilon > 0, f"epsilon must be positive, got {self.epsilon}"),
            (0.0 < self.delta < 1.0, f"delta must be in (0, 1), got {self.delta}"),
            (self.m_known >= 1, f"m_known must be at least 1, got {self.m_known}"),
            (self.m_unknown >= 1, f"m_unknown must be at least 1, got {self.m_unknown}"),
            (self.t_max >= 1, f"t_max must be at least 1, got {self.t_max}"),
            (self.r_inc >= 0, f"r_inc must be non-negative, got {self.r_inc}"),
            (self.r_inc_max >= 0, f"r_inc_max must be non-negative (0: unbounded), got {self.r_inc_max}"),
            (self.repeat_penalty >= 0, f"repeat_penalty must be non-negative (0: off), got {self.repeat_penalty}"),
            (self.temperature >= 0, f"temperature must be non-negative (0: greedy), got {self.temperature}"),
            (self.plausibility_samples >= 1, f"plausibility_samples must be at least 1, got {self.plausibility_samples}"),
            (self.reproduction_tries >= 0, f"reproduction_tries must be non-negative, got {self.reproduction_tries}"),
            (len(self.episodic_check) >= 1 and len(set(self.episodic_check)) == len(self.episodic_check),
             f"episodic_check must name one or more checks, each once, got {self.episodic_check}"),
            (self.vi_tolerance > 0, f"vi_tolerance must be positive, got {self.vi_tolerance}"),
            (set(self.absolute_keys) <= set(REWARD_KEYS),
             f"absolute_keys must name reward-valued keys {list(REWARD_KEYS)}, got {list(self.absolute_keys)}"),
            (self.vi_max_sweeps >= 1, f"vi_max_sweeps must be at least 1, got {self.vi_max_sweeps}"),
            (self.planning in ("full", "incremental"),
             f"planning must be \"full\" or \"incremental\", got {self.planning!r}"),
            (self.workers >= 1, f"workers must be at least 1, got {self.workers}"),
            (self.ce_population >= 1, f"ce_population must be at least 1, got {self.ce_population}"),
            (0.0 < self.ce_elite_fraction <= 1.0, f"ce_elite_fraction must be in (0, 1], got {self.ce_elite_fraction}"),
            (0.0 < self.ce_smoothing <= 1.0, f"ce_smoothing must be in (0, 1], got {self.ce_smoothing}"),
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


def resolve_profile(table: Any, default: Profile = "product") -> Any:
    """A [learner] table with every unset key filled from its profile (``default`` if unnamed).

    Keys the table sets always win; anything that is not a table is returned unchanged for
    the validator to reject with a message naming it. The product profile's reward-valued keys
    are relative (``reward_units = "relative"``); one the table sets itself, without naming
    ``reward_units``, is in the simulators' reward units as in the paper's profile - it is
    listed in ``absolute_keys`` - so a config written for the paper's units means the same
    under either profile.
    """
    if not isinstance(table, dict):
        return table
    profile = table.get("profile", default)
    base = PRODUCT if profile == "product" else {}
    out = {**base, **table, "profile": profile}
    given = [k for k in REWARD_KEYS if k in table]
    if profile == "product" and given and "reward_units" not in table and "absolute_keys" not in table:
        out["absolute_keys"] = given
    return out


def profile_settings(profile: Profile, **overrides: Any) -> LearnerSettings:
    """The settings of ``profile`` with ``overrides`` (the code-side twin of a config table)."""
    return msgspec.convert(resolve_profile({"profile": profile, **overrides}), LearnerSettings)
