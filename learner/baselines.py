"""Baselines for the Monte Carlo study: random search and unidirectional multi-fidelity.

Both subclass ``MFRLFalsify`` and replace only ``evaluate_state`` (one trajectory), so
``search`` - failure bookkeeping, distinct scenarios, plausibility checks in fidelity D,
the per-iteration log and every sample counter - is the very same code for baselines and
learners. A sample is counted where a simulator's ``sample`` is called, in ``samples[d]``
for search and in ``plausibility.samples`` for plausibility checks, in every algorithm.

* ``RandomSearch``: Monte Carlo falsification. Each iteration runs one trajectory of at
  most ``t_max`` steps in the highest fidelity with uniformly random adversary actions;
  nothing is learned. Every step is a high-fidelity sample, so every failure is
  plausible by construction and no plausibility samples are ever drawn.
* ``UnidirectionalMF``: learn in fidelity d until a whole trajectory is converged there
  (``is_converged``, the learner's own test), then move to d + 1 - planning with Q_d + beta_d as the heuristic
  for pairs d + 1 does not know, exactly as MF-RL-falsify's plan(d + 1) does - and never
  come back down. Transfer is one-way (low -> high), in the spirit of Koren et al. (2021)
  and the unidirectional transfer Cutler et al. (2015) compare against. The marginal
  update (R_inc) applies to converged trajectories in the highest fidelity only: in a
  lower fidelity a converged trajectory is the signal to move up, not to explore further.
"""
from __future__ import annotations

from mfrl.learner.mfrl import MFRLFalsify, Rho, Trajectory, identity_rho
from mfrl.learner.planner import greedy
from mfrl.learner.results import Step
from mfrl.learner.seeding import SeedStream
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.simulator import Simulator, State

BASELINES = ("random", "unidirectional")


class RandomSearch(MFRLFalsify):
    """Uniformly random adversary actions in the highest fidelity (nothing is learned)."""

    def __init__(self, simulator: Simulator, fidelity_name: str | None = None,
                 settings: LearnerSettings | None = None, seed: int = 0) -> None:
        super().__init__([simulator], None if fidelity_name is None else [fidelity_name], settings,
                         seed=seed, algorithm="random")
        self.action_seeds = SeedStream(seed, "baseline")

    def evaluate_state(self, s: State) -> Trajectory:
        f: list[Step] = []
        terminal = False
        while not terminal and len(f) < self.settings.t_max:
            a = self.action_seeds.next() % self.A  # modulo bias of 2^63 mod A is negligible
            z = self.search_seeds.next()
            t = self.episodes.step(0, s, a, z)  # a sample, or a step of the episode
            self.samples[0] += 1
            f.append(Step(s, a, t.next_state, t.reward, self.names[0], t.failure, z))
            s, terminal = t.next_state, t.terminal
        return Trajectory(f, converged=False)


class UnidirectionalMF(MFRLFalsify):
    """Low fidelity until converged, then up, never down (one-way transfer of Q_d + beta)."""

    def __init__(self, simulators: list[Simulator], fidelity_names: list[str] | None = None,
                 settings: LearnerSettings | None = None, seed: int = 0, rho: Rho = identity_rho) -> None:
        if len(simulators) < 2:
            raise ValueError("unidirectional multi-fidelity needs at least two simulators")
        super().__init__(simulators, fidelity_names, settings, seed=seed, rho=rho, algorithm="unidirectional")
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
            step, si, terminal, known = self.sample_and_learn(d, s, si, greedy(self._q(d)[si]))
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
                  settings: LearnerSettings, seed: int, rho: Rho = identity_rho) -> MFRLFalsify:
    """The baseline ``algorithm`` on the configured fidelities (random uses only the highest)."""
    if algorithm == "random":
        return RandomSearch(simulators[-1], names[-1], settings, seed=seed)
    if algorithm == "unidirectional":
        return UnidirectionalMF(simulators, names, settings, seed=seed, rho=rho)
    raise ValueError(f"unknown baseline {algorithm!r}; use one of {BASELINES}")
