"""Baselines for the Monte Carlo study: random search, cross-entropy, unidirectional multi-fidelity.

Both subclass ``MFRLFalsify`` and replace only ``evaluate_state`` (one trajectory), so
``search`` - failure bookkeeping, distinct scenarios, plausibility checks in fidelity D,
the per-iteration log and every sample counter - is the very same code for baselines and
learners. A sample is counted where a simulator's ``sample`` is called, in ``samples[d]``
for search and in ``plausibility.samples`` for plausibility checks, in every algorithm,
and every search sample goes through ``draw``, which enforces the HF budget.

* ``RandomSearch``: Monte Carlo falsification. Each iteration runs one trajectory of at
  most ``t_max`` steps in the highest fidelity with uniformly random adversary actions;
  nothing is learned. Every step is a high-fidelity sample, so every failure is
  confirmed by construction (its trajectory is its witness) and no check samples are drawn.
* ``CrossEntropy``: the cross-entropy method over the adversary's open-loop action
  sequences of length ``t_max`` in the highest fidelity (the standard sampler of
  falsification toolkits). A categorical distribution P_t over actions per step t, uniform
  at first; each iteration samples one trajectory from it; after every generation of
  ``ce_population`` (N) trajectories the elite - the ceil(``ce_elite_fraction`` * N) closest
  to failure - gives the action frequencies F_t of the elite trajectories that reached step
  t, and P_t <- alpha F_t + (1 - alpha) P_t with alpha = ``ce_smoothing`` (steps no elite
  reached keep P_t). *Closest to failure* is the lowest robustness over the trajectory (the
  smallest ``info["robustness"]`` of its steps, PROTOCOL.md section 1), ties by the higher
  return, then the earlier; a simulator that gives no robustness is ranked by return alone
  (a trajectory missing it counts as farthest). Ranking by return alone fails where the
  best-paying ending is not the failure: on the grid world with the dead-end terminal, walking
  into a dead end in two steps (return -6) out-pays every longer approach, and the
  distribution collapses onto it (issue 17); VerifAI's cross-entropy ranks by robustness for
  that reason. Like random search every step is a high-fidelity sample and every failure
  confirmed by construction. Defaults (N = 25, rho = 0.2, alpha = 0.7) are common textbook
  values, chosen before any run.
* ``UnidirectionalMF``: learn in fidelity d until a whole trajectory is converged there
  (``is_converged``, the learner's own test), then move to d + 1 - planning with Q_d + beta_d as the heuristic
  for pairs d + 1 does not know, exactly as MF-RL-falsify's plan(d + 1) does - and never
  come back down. Transfer is one-way (low -> high), in the spirit of Koren et al. (2021)
  and the unidirectional transfer Cutler et al. (2015) compare against. The marginal
  update (R_inc) applies to converged trajectories in the highest fidelity only: in a
  lower fidelity a converged trajectory is the signal to move up, not to explore further.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mfrl.learner.mfrl import MFRLFalsify, Rho, Trajectory, identity_rho
from mfrl.learner.results import Step
from mfrl.learner.seeding import SeedStream
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.simulator import Simulator, State, Transition

BASELINES = ("random", "cross-entropy", "unidirectional")


class RandomSearch(MFRLFalsify):
    """Uniformly random adversary actions in the highest fidelity (nothing is learned)."""

    def __init__(self, simulator: Simulator, fidelity_name: str | None = None,
                 settings: LearnerSettings | None = None, seed: int = 0, hf_budget: int | None = None,
                 algorithm: str = "random", time_budget_s: float | None = None) -> None:
        super().__init__([simulator], None if fidelity_name is None else [fidelity_name], settings,
                         seed=seed, algorithm=algorithm, hf_budget=hf_budget, time_budget_s=time_budget_s)
        self.action_seeds = SeedStream(seed, "baseline")

    def evaluate_state(self, s: State) -> Trajectory:
        f: list[Step] = []
        terminal = False
        while not terminal and len(f) < self.settings.t_max:
            a = self.action_seeds.next() % self.A  # modulo bias of 2^63 mod A is negligible
            t = self.draw(0, s, a)
            f.append(self.step_of(s, a, t))
            s, terminal = t.next_state, t.terminal
        return Trajectory(f, converged=False)

    def step_of(self, s: State, a: int, t: Transition) -> Step:
        """The trajectory's step for the sample t of (s, a) (the simulator's info kept for a failure)."""
        return Step(s, a, t.next_state, t.reward, self.names[0], t.failure, self.last_seed,
                    dict(t.info) if t.failure else None)


class CrossEntropy(RandomSearch):
    """The cross-entropy method over open-loop action sequences in the highest fidelity."""

    def __init__(self, simulator: Simulator, fidelity_name: str | None = None,
                 settings: LearnerSettings | None = None, seed: int = 0, hf_budget: int | None = None,
                 time_budget_s: float | None = None) -> None:
        super().__init__(simulator, fidelity_name, settings, seed=seed, hf_budget=hf_budget, algorithm="cross-entropy",
                         time_budget_s=time_budget_s)
        s = self.settings
        self.population, self.alpha = s.ce_population, s.ce_smoothing
        self.n_elite = max(1, math.ceil(s.ce_elite_fraction * s.ce_population))
        self.P = np.full((s.t_max, self.A), 1.0 / self.A)  # P_t(a), one row per step
        self.generation: list[Candidate] = []  # this generation's trajectories
        self.generations = 0
        # per finished generation, what it shows of the search's progress (plain data, kept in
        # checkpoints): the lowest and median robustness of its trajectories (None: a simulator
        # without one), how many distinct action sequences it had, and the mean entropy (nats) of
        # P_t it was drawn from - a distribution collapsed onto one sequence has entropy 0
        self.generation_log: list[dict[str, float | int | None]] = []
        self._rng = np.random.Generator(np.random.PCG64(self.action_seeds.next()))

    def evaluate_state(self, s: State) -> Trajectory:
        f: list[Step] = []
        terminal = False
        robustness: float | None = math.inf
        while not terminal and len(f) < self.settings.t_max:
            a = int(self._rng.choice(self.A, p=self.P[len(f)]))
            t = self.draw(0, s, a)
            f.append(self.step_of(s, a, t))
            s, terminal = t.next_state, t.terminal
            robustness = lowest_robustness(robustness, t.info)
        self.generation.append(Candidate([st.action for st in f], sum(st.reward for st in f), robustness))
        if len(self.generation) == self.population:
            self.generation_log.append(self.summary(self.P, self.generation))
            self.P = self.elite_update(self.P, self.generation, self.n_elite, self.alpha)
            self.generation = []
            self.generations += 1
        return Trajectory(f, converged=False)

    @staticmethod
    def summary(P: np.ndarray, generation: list["Candidate"]) -> dict[str, float | int | None]:
        """One generation's entry of ``generation_log`` (drawn from ``P``)."""
        robust = sorted(c.robustness for c in generation if c.robustness is not None)
        with np.errstate(divide="ignore", invalid="ignore"):
            entropy = -np.where(P > 0, P * np.log(P), 0.0).sum(axis=1)
        return {"lowest_robustness": robust[0] if robust else None,
                "median_robustness": float(np.median(robust)) if robust else None,
                "distinct_sequences": len({tuple(c.actions) for c in generation}),
                "entropy": float(entropy.mean())}

    @staticmethod
    def elite(generation: list["Candidate"], n_elite: int) -> list["Candidate"]:
        """The n_elite candidates closest to failure: lowest robustness, then highest return, then earliest."""
        order = sorted(range(len(generation)), key=lambda k: generation[k].rank_key(k))
        return [generation[k] for k in order[:n_elite]]

    @staticmethod
    def elite_update(P: np.ndarray, generation: list["Candidate"], n_elite: int, alpha: float) -> np.ndarray:
        """P_t <- alpha F_t + (1 - alpha) P_t, F_t the elite's action frequencies at step t."""
        counts = np.zeros_like(P)
        for c in CrossEntropy.elite(generation, n_elite):
            for t, a in enumerate(c.actions):
                counts[t, a] += 1
        reached = counts.sum(axis=1, keepdims=True)
        freq = np.divide(counts, reached, out=P.copy(), where=reached > 0)
        return alpha * freq + (1.0 - alpha) * P


@dataclass(frozen=True)
class Candidate:
    """One trajectory of a cross-entropy generation: its actions, return, and lowest robustness
    (None: some step gave no robustness; ``math.inf``: no step yet)."""

    actions: list[int]
    ret: float
    robustness: float | None = None

    def rank_key(self, index: int) -> tuple[float, float, int]:
        return (math.inf if self.robustness is None else self.robustness, -self.ret, index)


def lowest_robustness(so_far: float | None, info: dict) -> float | None:
    """The running minimum of ``info["robustness"]`` over a trajectory; None once a step lacks one
    (or gives something that is not a finite number)."""
    r = info.get("robustness") if isinstance(info, dict) else None
    if so_far is None or isinstance(r, bool) or not isinstance(r, (int, float)) or not math.isfinite(r):
        return None
    return min(so_far, float(r))


class UnidirectionalMF(MFRLFalsify):
    """Low fidelity until converged, then up, never down (one-way transfer of Q_d + beta)."""

    def __init__(self, simulators: list[Simulator], fidelity_names: list[str] | None = None,
                 settings: LearnerSettings | None = None, seed: int = 0, rho: Rho = identity_rho,
                 known_samples: list[int | None] | None = None, hf_budget: int | None = None,
                 lf_budget: int | None = None, time_budget_s: float | None = None) -> None:
        if len(simulators) < 2:
            raise ValueError("unidirectional multi-fidelity needs at least two simulators")
        super().__init__(simulators, fidelity_names, settings, seed=seed, rho=rho, algorithm="unidirectional",
                         known_samples=known_samples, hf_budget=hf_budget, lf_budget=lf_budget,
                         time_budget_s=time_budget_s)
        self.switch_iterations: list[int] = []  # trajectories completed before each move up
        self._trajectories = 0

    def evaluate_state(self, s: State) -> Trajectory:
        t_max, d = self.settings.t_max, self.d
        f: list[Step] = []
        si = self.K.index(s)
        terminal = met_unknown = False
        while not terminal and len(f) < t_max:
            # the learner's own step (sample d, learn while unknown, replan once known);
            # change_d, which it may set, only matters for moving down, which never happens here
            step, si, terminal, known = self.sample_and_learn(d, s, si, self.choose(self._q(d)[si]))
            met_unknown |= not known
            f.append(step)
            s = step.next_state

        self._trajectories += 1
        converged = self.is_converged(f, met_unknown)
        if converged and d < self.D - 1:
            self.Q[d + 1] = self.plan(d + 1)
            self._switch(d + 1)
            self.switch_iterations.append(self._trajectories)
        elif converged and self.settings.r_inc > 0:
            self.marginal_update(f)
        return Trajectory(f, converged)


def make_baseline(algorithm: str, simulators: list[Simulator], names: list[str],
                  settings: LearnerSettings, seed: int, rho: Rho = identity_rho,
                  known_samples: list[int | None] | None = None, hf_budget: int | None = None,
                  lf_budget: int | None = None, time_budget_s: float | None = None) -> MFRLFalsify:
    """The baseline ``algorithm`` on the configured fidelities (random, cross-entropy: the highest only,
    so an LF budget does not apply to them)."""
    if algorithm == "random":
        return RandomSearch(simulators[-1], names[-1], settings, seed=seed, hf_budget=hf_budget,
                            time_budget_s=time_budget_s)
    if algorithm == "cross-entropy":
        return CrossEntropy(simulators[-1], names[-1], settings, seed=seed, hf_budget=hf_budget,
                            time_budget_s=time_budget_s)
    if algorithm == "unidirectional":
        return UnidirectionalMF(simulators, names, settings, seed=seed, rho=rho, known_samples=known_samples,
                                hf_budget=hf_budget, lf_budget=lf_budget, time_budget_s=time_budget_s)
    raise ValueError(f"unknown baseline {algorithm!r}; use one of {BASELINES}")
