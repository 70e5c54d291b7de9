"""isPlausible(f, D): can every transition of a failure scenario happen in fidelity D?

A step is plausible in the highest fidelity D if

1. it was sampled in D itself, or
2. D's knowledge has observed the same transition (s, a) -> s', or
3. sampling D from s with a, up to ``max_samples`` times, produces s'.

Samples of (3) are counted apart from search samples and never enter the learner's
knowledge, so checking a scenario as soon as it is found does not change the search.
Their seeds depend only on (run seed, state, action, draw number), and the draws are kept
per pair, so a transition's verdict does not depend on when it is checked: the final set
equals the paper's filter at the end of search (``recheck`` applies rule 2 once more with
D's final knowledge).

A deterministic fidelity D (its info says so and the learner trusts it) needs one draw per
pair: every further draw would repeat it. Before every draw the checker asks ``may_sample``
(the learner's HF budget); when it says no, the check raises ``BudgetExhausted`` and the
search records the scenario as unchecked.

Concurrent draws: when ``budget_left()`` covers every draw a check could take, ``judge``
draws in rounds - each round the next draw of every (s, a) pair of the scenario still short
of a match, all in one ``sample_batch`` where the simulator has one (a pool of remote
instances answers it concurrently). Each pair gets exactly the draws, with exactly the
seeds, that judging the steps one by one takes, so verdicts and counts are the same; where
the budget could cut the check, it goes step by step, so the cut falls where it always did.
"""
from __future__ import annotations

from typing import Callable

from mfrl.learner.knowledge import Knowledge, StateIndex
from mfrl.learner.results import Step
from mfrl.learner.seeding import derived_seed
from mfrl.protocol.simulator import Simulator, State, Transition


class BudgetExhausted(Exception):
    """The next fidelity-D sample would exceed the HF budget (never leaves the search)."""


def zigzag(x: int) -> int:
    """An int as a non-negative int, one to one (0, -1, 1, -2, ... -> 0, 1, 2, 3, ...)."""
    return 2 * x if x >= 0 else -2 * x - 1


def sample_many(sim: Simulator, states: list[State], actions: list[int], seeds: list[int]) -> list[Transition]:
    """Independent samples: one ``sample_batch`` call where ``sim`` has one, else one by one."""
    batch = getattr(sim, "sample_batch", None)
    if batch is not None and len(states) > 1:
        return list(batch(states, actions, seeds))
    return [sim.sample(s, a, z) for s, a, z in zip(states, actions, seeds)]


class PlausibilityChecker:
    def __init__(self, sim: Simulator, fidelity: str, knowledge: Knowledge, states: StateIndex,
                 max_samples: int, seed: int, deterministic: bool = False,
                 may_sample: Callable[[], bool] = lambda: True,
                 budget_left: Callable[[], float] = lambda: float("inf")) -> None:
        self.sim = sim
        self.fidelity = fidelity
        self.knowledge = knowledge
        self.states = states
        self.max_samples = 1 if deterministic else max_samples
        self.may_sample = may_sample
        self.budget_left = budget_left
        self.seed = seed
        self.samples = 0
        self._draws: dict[tuple[State, int], list[State]] = {}

    def _observed_in_d(self, step: Step) -> bool:
        s, s_next = self.states.get(step.state), self.states.get(step.next_state)
        return s is not None and s_next is not None and self.knowledge.observed(s, step.action, s_next)

    def step_plausible(self, step: Step) -> bool:
        if step.fidelity == self.fidelity or self._observed_in_d(step):
            return True
        pair = (step.state, step.action)
        draws = self._draws.setdefault(pair, [])
        if step.next_state in draws:
            return True
        key = [zigzag(x) for x in step.state]
        while len(draws) < self.max_samples:
            if not self.may_sample():
                raise BudgetExhausted
            z = derived_seed(self.seed, "plausibility", *key, step.action, len(draws))
            draws.append(self.sim.sample(step.state, step.action, z).next_state)
            self.samples += 1
            if draws[-1] == step.next_state:
                return True
        return False

    def check(self, steps: list[Step]) -> list[int]:
        """Indices of the implausible steps (empty: the scenario is plausible)."""
        return [i for i, step in enumerate(steps) if not self.step_plausible(step)]

    def _open(self, steps: list[Step]) -> list[int]:
        return [i for i, step in enumerate(steps) if not (step.fidelity == self.fidelity or self._observed_in_d(step))]

    def _most_draws(self, steps: list[Step], open_: list[int]) -> int:
        """The most draws judging these steps could take."""
        pairs = {(steps[i].state, steps[i].action) for i in open_}
        return sum(max(0, self.max_samples - len(self._draws.get(p, []))) for p in pairs)

    def _in_rounds(self, steps: list[Step], open_: list[int]) -> list[int]:
        """Judge the open steps drawing in rounds (the same draws as one by one; see the module doc)."""
        while True:
            wanted: dict[tuple[State, int], int] = {}  # pair -> number of its next draw
            for i in open_:
                step = steps[i]
                draws = self._draws.setdefault((step.state, step.action), [])
                if step.next_state not in draws and len(draws) < self.max_samples:
                    wanted[(step.state, step.action)] = len(draws)
            if not wanted:
                break
            pairs = list(wanted)
            seeds = [derived_seed(self.seed, "plausibility", *[zigzag(x) for x in s], a, n)
                     for (s, a), n in wanted.items()]
            for pair, t in zip(pairs, sample_many(self.sim, [s for s, _ in pairs], [a for _, a in pairs], seeds)):
                self._draws[pair].append(t.next_state)
                self.samples += 1
        return [i for i in open_ if steps[i].next_state not in self._draws[(steps[i].state, steps[i].action)]]

    def judge(self, steps: list[Step]) -> tuple[list[int], bool]:
        """Like ``check``, but a check the budget cuts ends there: (implausible or undecided
        step indices, whether the budget cut it)."""
        open_ = self._open(steps)
        if self._most_draws(steps, open_) <= self.budget_left():
            return self._in_rounds(steps, open_), False
        bad: list[int] = []
        for i, step in enumerate(steps):
            try:
                ok = self.step_plausible(step)
            except BudgetExhausted:
                return bad + list(range(i, len(steps))), True
            if not ok:
                bad.append(i)
        return bad, False

    def recheck(self, steps: list[Step], implausible: list[int]) -> list[int]:
        """Re-judge implausible steps against D's current knowledge (no new samples)."""
        return [i for i in implausible if not (steps[i].fidelity == self.fidelity or self._observed_in_d(steps[i]))]
