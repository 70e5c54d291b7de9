"""Re-running a failure in the highest fidelity: from its witness, or with fresh seeds.

``rerun`` gives the transitions fidelity D produces for a witness's start and actions, each
step with the seed given (a generative D samples each step from where the last one ended;
an episodic D begins with the witness's begin arguments and steps its episode). With the
witness's own seeds it reproduces the witness bit for bit; with fresh step seeds it is one
try of ``reproduce``, which counts how often the same actions make D fail again (a failure
at any of the actions' steps), the failure's likelihood given its actions (AST's "most
likely failure" is the question it answers). The learner spends ``reproduction_tries`` such
tries on every confirmed failure, in its HF budget; ``mfrl-learner replay --fresh N`` runs
N of them.
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

from mfrl.learner.results import Reproduction, Step, Witness
from mfrl.learner.seeding import derived_seed
from mfrl.protocol.simulator import AnySimulator, Simulator, Transition, end_episode, is_episodic, sample_many


class BudgetExhausted(Exception):
    """The next sample would exceed a budget (never leaves the search). ``budget`` names it
    ("hf_budget", "lf_budget", "time_budget"; None: the learner's budgets say which)."""

    def __init__(self, budget: str | None = None) -> None:
        super().__init__(budget or "budget")
        self.budget = budget


def rerun(sim: AnySimulator, witness: Witness, seeds: Sequence[int],
          may_sample: Callable[[], bool] = lambda: True, counted: Callable[[], None] = lambda: None,
          states: list | None = None) -> list[Transition]:
    """D's transitions for the witness's start and actions, step i drawn with ``seeds[i]``;
    stops at a terminal step. ``may_sample`` before every step may refuse it (BudgetExhausted);
    ``counted`` is called after every sample; ``states``, if given, receives the first state."""
    out: list[Transition] = []
    episodic = is_episodic(sim)
    if episodic:
        state = tuple(sim.begin(witness.begin_state, witness.begin_seed or 0))  # type: ignore[union-attr]
    else:
        state = witness.steps[0].state
    if states is not None:
        states.append(state)
    try:
        for step, z in zip(witness.steps, seeds):
            if not may_sample():
                raise BudgetExhausted
            t = sim.step(step.action, z) if episodic else sim.sample(state, step.action, z)  # type: ignore[union-attr]
            counted()
            out.append(t)
            state = t.next_state
            if t.terminal:
                break
    finally:
        if episodic:
            end_episode(sim)
    return out


def rerun_together(sim: Simulator, witness: Witness, seeds: list[Sequence[int]],
                   counted: Callable[[], None] = lambda: None) -> list[list[Transition]]:
    """``rerun`` of a generative D once per seed list, in lockstep: step i of every re-run not yet
    ended in one ``sample_batch`` (no budget check: the caller made room)."""
    states = [witness.steps[0].state] * len(seeds)
    out: list[list[Transition]] = [[] for _ in seeds]
    for i, step in enumerate(witness.steps):
        live = [r for r in range(len(seeds)) if not (out[r] and out[r][-1].terminal)]
        if not live:
            break
        for r, t in zip(live, sample_many(sim, [states[r] for r in live], [step.action] * len(live),
                                          [int(seeds[r][i]) for r in live])):
            counted()
            out[r].append(t)
            states[r] = t.next_state
    return out


def same_as_witness(witness: Witness, transitions: list[Transition]) -> bool:
    """Whether re-run transitions are the witness's, bit for bit (states, rewards, flags), ending in its failure."""
    if len(transitions) != len(witness.steps):
        return False
    for step, t in zip(witness.steps, transitions):
        if (tuple(t.next_state), float(t.reward), bool(t.failure)) != (tuple(step.next_state), float(step.reward),
                                                                        bool(step.failure)):
            return False
    return bool(transitions) and transitions[-1].failure


def witness_transitions(sim: AnySimulator, witness: Witness) -> list[Transition]:
    """The witness re-run with its own seeds."""
    return rerun(sim, witness, [int(s.seed) for s in witness.steps])  # type: ignore[arg-type]


def fresh_seeds(seed: int, witness: Witness, k: int) -> list[int]:
    """Step seeds of try k: a function of (seed, the witness's actions, k) only."""
    actions = witness.actions
    return [derived_seed(seed, "reproduction", len(actions), *actions, k, i) for i in range(len(actions))]


def reproduce(sim: AnySimulator, witness: Witness, tries: int, seed: int, first_try: int = 0,
              may_sample: Callable[[], bool] = lambda: True, counted: Callable[[], None] = lambda: None,
              into: Reproduction | None = None, budget_left: Callable[[], float] = lambda: float("inf"),
              together: bool = False) -> Reproduction:
    """``tries`` re-runs of the witness's actions with fresh step seeds (tries first_try, first_try+1,
    ...); a try counts as a failure when D fails at any of its steps. A try the budget cuts is not
    counted (BudgetExhausted propagates, ``into`` holds the tries done).

    ``together`` (the concurrent search's, ``workers`` > 1): in a generative D whose budget
    (``budget_left``: samples) has room for every try's every step, the tries run side by side
    (``rerun_together``: each step of all of them in one ``sample_batch``, which a pool of
    instances serves at once), with the same outcome; a batch that fails is not counted (as the
    concurrent search's)."""
    rep = into if into is not None else Reproduction()
    if together and tries > 1 and not is_episodic(sim) and tries * len(witness.steps) <= budget_left() and may_sample():
        for ts in rerun_together(sim, witness, [fresh_seeds(seed, witness, k)
                                                for k in range(first_try, first_try + tries)], counted):
            rep.tries += 1
            rep.failures += any(t.failure for t in ts)
        return rep
    for k in range(first_try, first_try + tries):
        ts = rerun(sim, witness, fresh_seeds(seed, witness, k), may_sample, counted)
        rep.tries += 1
        rep.failures += any(t.failure for t in ts)
    return rep


def witness_of(transitions: list[Transition], states_before: list, actions: list[int], seeds: list[int],
               fidelity: str, kind: str, begin_state: Any = None, begin_seed: int | None = None) -> Witness:
    """A witness from D's own transitions (``states_before[i]``: where step i started)."""
    steps = [Step(tuple(s), a, tuple(t.next_state), float(t.reward), fidelity, bool(t.failure), z,
                  dict(t.info) if t.failure else None)
             for s, a, z, t in zip(states_before, actions, seeds, transitions)]
    return Witness(fidelity, kind, steps, None if begin_state is None else tuple(begin_state), begin_seed)
