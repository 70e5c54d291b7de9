"""isPlausible(f, D), read strictly: a failure scenario is confirmed when fidelity D itself reports it.

The search finds failure scenarios in whichever fidelities it samples; the report holds only
failures of the highest fidelity D. A check ends with a ``Verdict``: confirmed with a
``Witness`` - the trajectory D produced and everything D was given, so that re-running it
gives the same transitions (learner/reproduction.py) - or not, with the steps D has not
reproduced. Two checks, by D's kind:

``TransitionCheck`` (a generative D). Step i of a scenario of n steps must come out of D
*with its flags*: the same next state, not terminal for i < n - 1, terminal and a failure
for the last step (``rule = "failure"``, the default). ``rule = "transitions"`` is the
paper's literal check - the next state alone - kept under its own name: a failure it
confirms need not be one D reports (its witness's last step says whether D did). A step has
D's evidence if

1. it was sampled in D itself, or
2. D's knowledge has observed that outcome of (s, a) (``Knowledge.witnesses``: seed,
   reward and failure info of its first sample), or
3. sampling D from s with a, up to ``max_samples`` times, produces it.

Samples of (3) are counted apart from search samples and never enter the learner's
knowledge, so checking a scenario as soon as it is found does not change the search. Their
seeds depend only on (run seed, state, action, draw number), and the draws are kept per
pair, so a step's verdict does not depend on when it is checked. A scenario that is not
confirmed is *watched*: when D's knowledge later observes an outcome one of its open steps
needs (rule 2), ``confirmable`` names it and the learner re-judges it without sampling - the
paper's filter at the end of search, applied at the moment it can change a verdict.

A deterministic D (its info says so and the learner trusts it) needs one draw per pair.
Before every draw the checker asks ``may_sample`` (the learner's HF budget); when it says no
the check ends there, cut (``Verdict.cut``). When ``budget_left()`` covers every draw a check
could take, ``judge`` draws in rounds - each round the next draw of every pair still short of
a match, in one ``sample_batch`` where the simulator has one (a pool of instances answers it
concurrently); each pair gets exactly the draws, with exactly the seeds, that judging the
steps one by one takes, so verdicts and counts are the same.

``EpisodeCheck`` (an episodic D, which can only begin an episode and step it). A scenario
sampled wholly in D is one episode of D: confirmed by itself. Any other is tried in episodes
of D, each begun as the campaign's episodes begin, with seeds derived from (run seed,
actions, ...), by the checks of ``modes`` in turn until one confirms it (default: "steps",
then "open-loop"):

* ``"steps"``: the episodic twin of ``TransitionCheck``. D must give step i of the scenario,
  with its flags, from the state its own episode reached: step i is tried with up to
  ``max_samples`` seeds; a seed that gives it is kept, and after one that does not, the
  episode is begun again and the kept steps replayed with their seeds (the same seeds, the
  same episode, hidden state included) before the next seed is tried. The witness is the
  episode of the kept seeds. A scenario of n steps costs about sum_i (i + 1) / p_i samples
  where p_i is the chance D gives step i.
* ``"open-loop"``: the scenario's actions in order whatever D does (up to their number of
  steps), in up to ``max_samples`` tries; a failure at any step confirms (with the episode of
  that try as its witness). The check before issue 16.
* ``"closed-loop"``: the scenario's actions while D stays on the scenario's states; once D
  leaves them it goes on with ``policy`` - the learner's own greedy choice - from the state D
  reached, up to ``t_max`` steps in all, in up to ``max_samples`` tries.

Why this default, measured (MF product defaults; HF samples to the first confirmed failure).
FrozenLake's figures are ``docs/results/confirm-modes.md``, written by ``python
benchmarks/bench_confirm.py --parts modes --mode-domains frozenlake`` (selection seeds
1000-1002, HF budget 10,000); highway's were measured once by hand on its old high fidelity
(seeds 0-1, HF budget 1,000; the benchmark's highway modes take hours at ~330 ms a step):

* FrozenLake 8x8 slippery, served episodic, the three far holes as failures: "steps" (and the
  default) 310 median, closed-loop 1,904, open-loop 8,819 (one seed none in 10,000). When two
  moves in three slip, a
  whole episode almost never follows a path: from the first scenario MF finds, closed-loop
  tries fail in 99.75% of cases, and even the best policy (exact dynamic programming on the
  slippery lake) reaches a far hole within 20 steps in only 2-3%. "steps" asks D for the
  scenario's own steps one at a time, as a generative check does.
* highway-env (its noisy dynamic high fidelity): open-loop 75 and 5; "steps" then
  closed-loop: none within 1,000. With continuous noise D rarely lands in the very cell of a
  step, while the scenario's actions still make it fail (a failure there recurs in 40-85% of
  fresh runs): the whole episode must be replayed. Closed-loop spoils it: once D's cell
  differs, the learner's policy replaces the actions that made the failure.

In the concurrent search (learner/concurrent.py) the "closed-loop" and "open-loop" tries run
at once on D's objects that no running trajectory holds (``spare``), in batches, when the
budget covers every try: the first failing try in try order confirms, with the witness the
tries one after another give (a batch's later tries are counted samples too).

"steps" first costs little where it cannot confirm (a few seeds per step, the prefix
replayed), and open-loop second catches the failures a noisy D reproduces as a whole.
Its failures are real episodes of D; how rarely they recur is what the reproduction re-runs
measure.

Verdicts are final; every step of every try is a counted D sample.
"""
from __future__ import annotations

import copy
import functools
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from mfrl.learner.knowledge import Knowledge, StateIndex
from mfrl.learner.reproduction import BudgetExhausted, witness_of
from mfrl.learner.results import Step, Witness
from mfrl.learner.seeding import derived_seed
from mfrl.learner.slots import run_all
from mfrl.protocol.simulator import AnySimulator, Simulator, State, Transition, sample_many

__all__ = ["BudgetExhausted", "EpisodeCheck", "RULES", "TransitionCheck", "Verdict", "zigzag"]

RULES = ("failure", "transitions")  # TransitionCheck: the next state with D's flags, or the next state alone
MODES = ("steps", "closed-loop", "open-loop")  # EpisodeCheck

Draw = tuple[State, bool, bool, float, Any]  # D's (next state, terminal, failure, reward, info of a failure)
Policy = Callable[[State], "int | None"]  # D's state -> the adversary's action (None: no opinion)


@dataclass
class Verdict:
    """The end of a check: D's witness if confirmed, else the steps D has not reproduced."""

    witness: Witness | None
    open_steps: list[int] = field(default_factory=list)
    cut: bool = False  # the HF budget ended the check before it could decide
    how: str = ""  # "sampled" (D's own search samples), "steps" (each step drawn in D), "closed-loop", "open-loop"

    @property
    def confirmed(self) -> bool:
        return self.witness is not None


def zigzag(x: int) -> int:
    """An int as a non-negative int, one to one (0, -1, 1, -2, ... -> 0, 1, 2, 3, ...)."""
    return 2 * x if x >= 0 else -2 * x - 1


def wanted(steps: Sequence[Step], i: int) -> tuple[State, bool, bool]:
    """What D must give for step i of a failure scenario: its next state, terminal and failure
    flags (only the last step is terminal, and it is the failure)."""
    last = i == len(steps) - 1
    return steps[i].next_state, last, last


class TransitionCheck:
    """The check in a generative D (module doc)."""

    kind = "generative"

    def __init__(self, sim: Simulator, fidelity: str, knowledge: Knowledge, states: StateIndex,
                 max_samples: int, seed: int, deterministic: bool = False,
                 may_sample: Callable[[], bool] = lambda: True,
                 budget_left: Callable[[], float] = lambda: float("inf"), rule: str = "failure",
                 width: int = 1) -> None:
        if rule not in RULES:
            raise ValueError(f"check rule must be one of {RULES}, got {rule!r}")
        self.sim = sim
        self.fidelity = fidelity
        self.knowledge = knowledge
        self.states = states
        self.max_samples = 1 if deterministic else max_samples
        self.may_sample = may_sample
        self.budget_left = budget_left
        self.seed = seed
        self.rule = rule
        self.width = width  # samples D serves at once (the learner's workers; see ``_rounds``)
        self.samples = 0
        self._draws: dict[tuple[State, int], list[Draw]] = {}
        self._waiting: dict[tuple[int, int], dict[tuple, None]] = {}  # (pair, next) -> scenarios needing it

    # -- evidence for one step ---------------------------------------------------------------

    def _matches(self, outcome: tuple[State, bool, bool], want: tuple[State, bool, bool]) -> bool:
        return outcome == want if self.rule == "failure" else outcome[0] == want[0]

    def _sampled(self, step: Step) -> Step | None:
        """Rule 1: the step itself, when D sampled it (with a seed to re-run it)."""
        return step if step.fidelity == self.fidelity and step.seed is not None else None

    def _known(self, step: Step, want: tuple[State, bool, bool]) -> Step | None:
        """Rule 2: D's knowledge observed the outcome (for ``transitions``, with any flags)."""
        s, s_next = self.states.get(step.state), self.states.get(step.next_state)
        if s is None or s_next is None:
            return None
        flags = [want[1:]] if self.rule == "failure" else [want[1:], (True, True), (True, False), (False, False)]
        for terminal, failure in flags:
            w = self.knowledge.witness(s, step.action, s_next, terminal, failure)
            if w is not None:
                seed, reward, info = w
                return Step(step.state, step.action, step.next_state, reward, self.fidelity, failure, seed, info)
        return None

    def _drawn(self, step: Step, want: tuple[State, bool, bool]) -> Step | None:
        """Rule 3, from the draws taken so far (no new sample)."""
        for n, (s_next, terminal, failure, reward, info) in enumerate(self._draws.get((step.state, step.action), ())):
            if self._matches((s_next, terminal, failure), want):
                return Step(step.state, step.action, s_next, reward, self.fidelity, failure,
                            self._seed(step.state, step.action, n), info)
        return None

    def _evidence(self, steps: Sequence[Step], i: int) -> tuple[Step, bool] | None:
        """D's evidence for step i, and whether it is D's own search sample (rule 1)."""
        want = wanted(steps, i)
        if (own := self._sampled(steps[i])) is not None:
            return own, True
        e = self._known(steps[i], want) or self._drawn(steps[i], want)
        return None if e is None else (e, False)

    def _seed(self, state: State, action: int, n: int) -> int:
        return derived_seed(self.seed, "plausibility", *[zigzag(x) for x in state], action, n)

    def _draw(self, pairs: list[tuple[State, int]]) -> None:
        """The next draw of each pair (a pair listed k times: its next k), all at once (one ``sample_batch``)."""
        seeds, listed = [], Counter()
        for s, a in pairs:
            seeds.append(self._seed(s, a, len(self._draws.setdefault((s, a), [])) + listed[s, a]))
            listed[s, a] += 1
        for pair, t in zip(pairs, sample_many(self.sim, [s for s, _ in pairs], [a for _, a in pairs], seeds)):
            self._draws[pair].append((t.next_state, t.terminal, t.failure, t.reward,
                                      dict(t.info) if t.failure else None))
            self.samples += 1

    def _short(self, step: Step) -> bool:
        return len(self._draws.get((step.state, step.action), ())) < self.max_samples

    def _rounds(self, want: list[tuple[Sequence[Step], int]]) -> None:
        """Draw D, in rounds, for these open steps (scenario, step) until each has its outcome or
        its pair ``max_samples`` draws: a round draws every pair still needed at once. With
        ``width`` > 1 (the concurrent search) a pair gets more draws a round, doubling from one up to
        width / pairs, so a long check takes a few round trips instead of up to ``max_samples``;
        the draws past a pair's first match (a check that ends early) are at most as many as it
        needed. Width 1: one draw a pair a round."""
        k = 1
        while True:
            want = [(steps, i) for steps, i in want if self._drawn(steps[i], wanted(steps, i)) is None]
            pairs = list(dict.fromkeys((steps[i].state, steps[i].action) for steps, i in want if self._short(steps[i])))
            if not pairs:
                return
            per = min(k, max(1, self.width // len(pairs)))
            self._draw([p for p in pairs for _ in range(min(per, self.max_samples - len(self._draws.get(p, ()))))])
            k *= 2

    # -- verdicts ------------------------------------------------------------------------------

    def _verdict(self, found: list[tuple[Step, bool] | None], cut: bool = False) -> Verdict:
        open_steps = [i for i, e in enumerate(found) if e is None]
        if open_steps or not found:
            return Verdict(None, open_steps, cut)
        steps = [e[0] for e in found]  # type: ignore[index]
        # "sampled": every step is one of D's own search samples; else reproduced step by step
        how = "sampled" if all(e[1] for e in found) else "steps"  # type: ignore[index]
        return Verdict(Witness(self.fidelity, self.kind, steps), [], False, how)

    def evidence(self, alternatives: Sequence[Sequence[Step]]) -> Verdict:
        """The verdict from what is known now, no new sample; ``alternatives`` are records of one
        scenario (its (s, a, s') steps, possibly sampled in other fidelities each time it was found)."""
        found = [next((e for alt in alternatives if (e := self._evidence(alt, i)) is not None), None)
                 for i in range(len(alternatives[0]))]
        return self._verdict(found)

    def judge(self, steps: Sequence[Step]) -> Verdict:
        """Check a scenario found now, drawing D where the evidence lacks (module doc)."""
        found = [self._evidence(steps, i) for i in range(len(steps))]
        open_ = [i for i, e in enumerate(found) if e is None]
        pairs = {(steps[i].state, steps[i].action) for i in open_}
        most = sum(max(0, self.max_samples - len(self._draws.get(p, ()))) for p in pairs)

        def drawn(i: int) -> tuple[Step, bool] | None:
            e = self._drawn(steps[i], wanted(steps, i))
            return None if e is None else (e, False)

        if most <= self.budget_left():
            self._rounds([(steps, i) for i in open_])
            return self._verdict([e if e is not None else drawn(i) for i, e in enumerate(found)])
        for i in open_:  # step by step: a budget cut falls where it always did
            found[i] = drawn(i)  # (an earlier step's draws of the same pair may have matched)
            while found[i] is None and self._short(steps[i]):
                if not self.may_sample():
                    return self._verdict(found, cut=True)
                self._draw([(steps[i].state, steps[i].action)])
                found[i] = drawn(i)
        return self._verdict(found)

    def prefetch(self, scenarios: Sequence[Sequence[Step]]) -> None:
        """Draw at once what ``judge`` of each scenario, one after the other, would draw (the
        concurrent search: the scenarios its trajectories found in one step, learner/concurrent.py).

        A pair's draws are seeded by their index, whoever takes them: ``_rounds`` over the open
        steps of all the scenarios takes the draws their judges would take (at ``width`` 1 exactly
        those; wider, the rounds' extra draws differ) and the judges then draw nothing, with the same
        verdicts. Nothing when the budget might cut one of the checks - the judges then draw step by step,
        as they do alone - or when there is one scenario (its judge batches its own draws)."""
        if len(scenarios) < 2:
            return
        job = self.apart(scenarios)
        if job is not None:
            twin, draw = job
            try:
                draw()
            finally:  # (the rounds drawn before an error count, as they would here)
                self.merge(twin)

    def apart(self, scenarios: Sequence[Sequence[Step]]) -> tuple[TransitionCheck, Callable[[], None]] | None:
        """A twin of this check and the call that takes, on the twin, the draws ``prefetch`` of these
        scenarios would take, for ``merge`` to add later: the concurrent search's queued checks,
        drawn while the search goes on below D (learner/concurrent.py). The twin holds copies of the
        draws of the pairs it needs, so this check's evidence stays what it was until ``merge``;
        D must not be sampled meanwhile. None when there is nothing to draw or when the budget might
        cut one of the checks (the judges then draw step by step, as they do alone)."""
        want = self.open_steps(scenarios)
        pairs = {(steps[i].state, steps[i].action) for steps, i in want}
        if not pairs or sum(max(0, self.max_samples - len(self._draws.get(p, ()))) for p in pairs) > self.budget_left():
            return None
        twin = copy.copy(self)
        twin._draws = {p: list(self._draws.get(p, ())) for p in pairs}
        twin.samples = 0
        return twin, functools.partial(twin._rounds, want)

    def merge(self, twin: TransitionCheck) -> None:
        """Add a twin's draws (``apart``: each of its pairs' lists is this check's draws of the pair,
        which nothing else changed meanwhile, and the twin's after them) and count its samples."""
        self._draws.update(twin._draws)
        self.samples += twin.samples

    def open_steps(self, scenarios: Sequence[Sequence[Step]]) -> list[tuple[Sequence[Step], int]]:
        """The (scenario, step) pairs without D's evidence yet: what checking these scenarios would draw for."""
        return [(steps, i) for steps in scenarios for i in range(len(steps)) if self._evidence(steps, i) is None]

    # -- scenarios waiting for D's knowledge ----------------------------------------------------

    def watch(self, key: tuple, steps: Sequence[Step], open_steps: list[int]) -> None:
        """Remember that scenario ``key`` needs these steps' outcomes (see ``confirmable``)."""
        for i in open_steps:
            s, s_next = self.states.get(steps[i].state), self.states.get(steps[i].next_state)
            if s is not None and s_next is not None:
                self._waiting.setdefault((s * self.knowledge.n_actions + steps[i].action, s_next), {})[key] = None

    def confirmable(self) -> list[tuple]:
        """Watched scenarios one of whose open steps D's knowledge has observed since the last call."""
        out: dict[tuple, None] = {}
        for pair, s_next, _, _ in self.knowledge.take_fresh():
            out.update(self._waiting.get((pair, s_next), {}))
        return list(out)


class EpisodeCheck:
    """The check in an episodic D (module doc)."""

    kind = "episodic"

    def __init__(self, sim: AnySimulator, fidelity: str, begin: Callable[[], tuple[State | None, int]],
                 max_tries: int, seed: int, may_sample: Callable[[], bool] = lambda: True,
                 mode: str | Sequence[str] = ("steps", "open-loop"), policy: Policy = lambda state: None,
                 t_max: int = 20, n_actions: int = 1) -> None:
        modes = (mode,) if isinstance(mode, str) else tuple(mode)
        if not modes or any(m not in MODES for m in modes) or len(set(modes)) != len(modes):
            raise ValueError(f"episodic check mode must be one or more of {MODES}, each once, got {mode!r}")
        self.sim = sim
        self.fidelity = fidelity
        self.begin = begin  # () -> (initial state or None, begin seed): how the campaign's episodes begin
        self.max_samples = max_tries
        self.may_sample = may_sample
        self.modes = modes  # tried in this order until one confirms the scenario
        self.policy = policy
        self.t_max = t_max
        self.n_actions = n_actions
        self.seed = seed
        self.samples = 0
        # the concurrent search (learner/concurrent.py): other objects of D free now, and the pool
        # that runs tries on them at once (``_episodes``); none: one try after another
        self.spare: list[AnySimulator] = []
        self.executor: Any = None
        self.budget_left: Callable[[], float] = lambda: float("inf")

    def _sampled(self, steps: Sequence[Step]) -> Witness | None:
        if steps and all(st.fidelity == self.fidelity and st.seed is not None for st in steps):
            begin_state, begin_seed = self.begin()
            return Witness(self.fidelity, self.kind, list(steps), begin_state, begin_seed)
        return None

    def evidence(self, alternatives: Sequence[Sequence[Step]]) -> Verdict:
        """A scenario found again is confirmed without a sample if this time it was one episode of D."""
        for steps in alternatives:
            w = self._sampled(steps)
            if w is not None:
                return Verdict(w, [], False, "sampled")
        return Verdict(None, list(range(len(alternatives[0]))))  # (it says nothing about single steps)

    def judge(self, steps: Sequence[Step]) -> Verdict:
        """Each mode in turn until one confirms the scenario; the first's open steps otherwise."""
        w = self._sampled(steps)
        if w is not None:
            return Verdict(w, [], False, "sampled")
        first: Verdict | None = None
        for mode in self.modes:
            v = self._step_by_step(steps) if mode == "steps" else self._episodes(steps, mode)
            if v.confirmed or v.cut:
                return v
            first = first or v
        assert first is not None
        return first

    def _episodes(self, steps: Sequence[Step], mode: str) -> Verdict:
        """Modes "closed-loop" and "open-loop": up to ``max_samples`` tries of whole episodes.

        With ``spare`` objects of D (the concurrent search's free slots) and a budget that covers
        every step the tries could take, the tries run in batches, one per object, at once: the
        first try that fails in try order confirms, with the witness the sequential tries give;
        the batch's later tries are counted samples too."""
        width = 1 + len(self.spare)
        limit = len(steps) if mode == "open-loop" else max(self.t_max, len(steps))
        if width > 1 and self.executor is not None and self.max_samples * limit <= self.budget_left():
            return self._episodes_at_once(steps, mode, width)
        try:
            for k in range(self.max_samples):
                w = self._try(steps, k, mode)
                if w is not None:
                    return Verdict(w, [], False, mode)
        except BudgetExhausted:
            return Verdict(None, [len(steps) - 1], cut=True)
        return Verdict(None, [len(steps) - 1])

    def _step_by_step(self, steps: Sequence[Step]) -> Verdict:
        """Mode "steps": D must give each step of the scenario, with its flags, from where D's own
        episode stands. Step i is tried with up to ``max_samples`` seeds, derived from (run seed,
        actions, i, n); a seed that gives it is kept, one that does not ends the episode, which is
        begun again and its kept steps replayed (the same seeds, the same episode) before the next
        seed is tried. Every step taken, replays included, is a counted D sample."""
        actions = [st.action for st in steps]
        begin_state, begin_seed = self.begin()
        kept: list[int] = []  # the seeds that gave steps 0 .. len(kept) - 1
        before: list[State] = []
        ts: list[Transition] = []
        end: Any = getattr(self.sim, "end", None)
        at: int | None = None  # steps of ``kept`` the open episode has taken (None: no open episode)
        state: State = ()
        try:
            for i in range(len(steps)):
                want = wanted(steps, i)
                for n in range(self.max_samples):
                    if at != i:  # begin again and replay the kept steps
                        if at is not None and callable(end):
                            end()
                        state = tuple(self.sim.begin(begin_state, begin_seed))  # type: ignore[union-attr]
                        before, ts = [], []
                        for j, z in enumerate(kept):
                            if not self.may_sample():
                                raise BudgetExhausted
                            t = self.sim.step(actions[j], z)  # type: ignore[union-attr]
                            self.samples += 1
                            before.append(state)
                            ts.append(t)
                            state = tuple(t.next_state)
                        at = i
                    z = derived_seed(self.seed, "plausibility", len(actions), *actions, i, n)
                    if not self.may_sample():
                        raise BudgetExhausted
                    t = self.sim.step(actions[i], z)  # type: ignore[union-attr]
                    self.samples += 1
                    if (tuple(t.next_state), bool(t.terminal), bool(t.failure)) == want:
                        kept.append(z)
                        before.append(state)
                        ts.append(t)
                        state = tuple(t.next_state)
                        at = i + 1
                        break
                    at = -1  # off the scenario: the episode must begin again
                else:
                    return Verdict(None, [i])
        except BudgetExhausted:
            return Verdict(None, list(range(len(kept), len(steps))), cut=True)
        finally:
            if at is not None and callable(end):
                end()
        return Verdict(witness_of(ts, before, actions, kept, self.fidelity, self.kind, begin_state, begin_seed),
                       [], False, "steps")

    def _episodes_at_once(self, steps: Sequence[Step], mode: str, width: int) -> Verdict:
        sims = [self.sim, *self.spare]
        for k0 in range(0, self.max_samples, width):
            ks = list(range(k0, min(k0 + width, self.max_samples)))
            tries = run_all(self.executor, [lambda k=k, sim=sim: self._counted_try(steps, k, mode, sim)
                                            for k, sim in zip(ks, sims)])
            self.samples += sum(n for _, n in tries)
            w = next((w for w, _ in tries if w is not None), None)
            if w is not None:
                return Verdict(w, [], False, mode)
        return Verdict(None, [len(steps) - 1])

    def _counted_try(self, steps: Sequence[Step], k: int, mode: str, sim: AnySimulator) -> tuple[Witness | None, int]:
        """``_try`` on ``sim`` (another thread's: its samples are returned, not counted here)."""
        count: list[int] = []
        w = self._try(steps, k, mode, sim, count)
        return w, len(count)

    def _try(self, steps: Sequence[Step], k: int, mode: str, sim: AnySimulator | None = None,
             counter: list[int] | None = None) -> Witness | None:
        """One episode of D for the scenario (on ``sim``, default ``self.sim``); D's witness if it fails.
        With ``counter`` its samples are appended there instead of counted in ``samples``."""
        sim = self.sim if sim is None else sim
        actions = [st.action for st in steps]
        begin_state, begin_seed = self.begin()
        state = tuple(sim.begin(begin_state, begin_seed))  # type: ignore[union-attr]
        limit = len(actions) if mode == "open-loop" else max(self.t_max, len(actions))
        before: list[State] = []
        taken: list[int] = []
        seeds: list[int] = []
        ts: list[Transition] = []
        on_path = True
        end: Any = getattr(sim, "end", None)
        try:
            for i in range(limit):
                z = derived_seed(self.seed, "plausibility", len(actions), *actions, k, i)
                on_path = on_path and i < len(actions) and (mode == "open-loop" or state == steps[i].state)
                if on_path:
                    a = actions[i]
                else:
                    chosen = self.policy(state)
                    a = chosen if chosen is not None else z % self.n_actions
                if counter is None and not self.may_sample():
                    raise BudgetExhausted
                t = sim.step(a, z)  # type: ignore[union-attr]
                if counter is None:
                    self.samples += 1
                else:
                    counter.append(1)
                before.append(state)
                taken.append(a)
                seeds.append(z)
                ts.append(t)
                state = tuple(t.next_state)
                if t.failure:
                    return witness_of(ts, before, taken, seeds, self.fidelity, self.kind, begin_state, begin_seed)
                if t.terminal:
                    return None
        finally:
            if callable(end):
                end()
        return None

    def prefetch(self, scenarios: Sequence[Sequence[Step]]) -> None:
        """(``TransitionCheck.prefetch``) An episode check's tries begin episodes: each judge runs its own."""

    def watch(self, key: tuple, steps: Sequence[Step], open_steps: list[int]) -> None:
        """Verdicts of episode checks are final: nothing to wait for."""

    def confirmable(self) -> list[tuple]:
        return []
