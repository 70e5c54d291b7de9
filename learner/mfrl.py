"""MF-RL-falsify (Algorithm 1 of the paper); with one fidelity it is the appendix's KWIK.

Read this next to Algorithm 1. Fidelities are indexed 0 .. D-1 here (the paper's 1 .. D).

    search(s, n)        run n trajectories from s, collect failure scenarios, check each in
                        fidelity D as it is found: a failure is reported only when D itself
                        produced it (learner/plausibility.py), once per D state path
    evaluate_state(s)   one trajectory: switch fidelity down / sample / switch up
    plan(d)             value iteration at fidelity d with knowledge passed down (pairs
                        known at d' >= d use K_d') and up (unknown pairs valued
                        Q_{d-1}(rho(s), a) + beta_{d-1}, or R_max / (1 - gamma) at d = 0)
    marginal_update(f)  on a converged trajectory, lower the reward of the pair with the
                        largest best-versus-second-best gap by R_inc, and replan
    draw(d, s, a)       one sample of fidelity d, counted; refused (BudgetExhausted) when a
                        fidelity-D sample would exceed the HF budget

Decisions where the paper is silent (see README, "Decisions"):

* "known at d" means known at some d' >= d (the paper's plan() copies K_d' into K_d; we
  read through instead of copying). K_d is updated only while (s, a) is unknown at d.
* The in-fidelity test (|Q_d - Q_{d-1}| <= beta over the pairs known at d) decides whether
  the lower fidelity's values stand in for the unknown pairs of d (Q_{d-1} + beta); when it
  fails, those pairs fall back to the uninformed R_max / (1 - gamma).
* rho maps a state of fidelity d to fidelity d-1 and is used where the paper writes it
  (the heuristic and the move-down test); trajectories keep their state across a switch.
* m_k, m_u, change_d and d persist across trajectories (the paper initialises them once).
* A trajectory is converged when each of its pairs is known at the fidelity it was sampled
  in. The shaping term of the marginal update is one table shared by all fidelities.
* The known threshold is per fidelity: ``known_samples[d]`` if given, else 1 for a fidelity
  whose info says deterministic (when ``trust_deterministic``), else m(epsilon, delta).
* HF budget: before every sample of fidelity D (search, checks and reproduction re-runs) the
  learner checks that it stays within ``hf_budget``; a trajectory the budget cuts is dropped
  (it cannot be a failure: its last step was never sampled), a check it cuts leaves the
  scenario unchecked. The search stops once the budget is spent.
* isPlausible reads "possible in D" strictly: D must report the failure (its flags on every
  step); each confirmed failure keeps D's witness, is counted once per D state path, and
  gets ``reproduction_tries`` fresh re-runs in D for its likelihood. A scenario D could not
  confirm when found is re-judged (no sample) when D's knowledge observes what it lacked.
* Beyond the paper (settings; the paper's values reproduce it bit for bit): the action
  choice may be a softmax over Q_d (``exploration``), the marginal update may be bounded
  per pair (``r_inc_max``), and unknown pairs may be modelled as the paper's literal initial
  model (``optimism = "model"``: reward R_max, uniform transitions over S-hat) instead of
  held at fixed optimistic values.
* Moving up from a noisy fidelity (``move_up = "settled"``, the product's; the paper's "run"
  only counts known pairs met in a row): the learner also moves up from a fidelity d that has
  shown noise (a pair with two outcomes) once ``m_known`` pairs in a row became known at d
  without moving d's optimistic value of the search's start, max_a Q_d(s0, a), by more than
  value iteration's own accuracy. The count is per fidelity and survives visits below d
  (``settled``). Why: a noisy fidelity's sampled runs keep meeting unknown pairs - the noise
  puts the run where the plan did not go, and 12 samples per noisy pair - so the run of
  m_known known pairs never comes, and the moves down that the noise causes reset it
  (measured on the undeclared crossing, docs/defaults.md). Learning events are not broken by
  noise: when m_known of them in a row leave V_d(s0) unchanged, what d learns no longer
  changes the value of the best plan from the start - the part of Q_d that the fidelity above
  takes as its heuristic Q_d + beta - so d has nothing left to pass up on that plan. A
  deterministic fidelity keeps the run rule alone: applied there (measured on the pursuit) the
  rule left the low fidelity while its knowledge still mattered, the start's value pinned at
  its optimistic bound.
* Diversity that lasts (``repeat_penalty`` > 0, the product's): a trajectory whose failure is a
  high-fidelity path already confirmed lowers, by R_rep, the shaping of the one pair of it that
  the fewest confirmed failure paths pass through (the latest such), never below minus the
  largest announced |reward| - at worst a failure found again stops paying, it never costs -
  and replans. A pair every confirmed path shares is left alone: lowering it would lower every
  failure alike instead of turning the search to new ones (on the lock every path ends with
  the same digits). The paper's marginal update lowers the pair with the largest marginal of a
  converged trajectory, whether or not it failed; this reacts only to a failure re-found, so the
  rate of new failures is what it answers to. Chosen on selection seeds (docs/defaults.md).
* Incremental planning (``planning = "incremental"``, beyond the paper): plan(d) replans by
  prioritized sweeping from the pairs whose model changed (learner/sweeping.py), with this
  value iteration as the reference and the fall-back wherever a change is not local; the same
  Q within the planner's accuracy.
* Concurrent search (``workers`` = N > 1, beyond the paper): N trajectories in lockstep rounds
  sharing K, Q and d, each step's samples in one batch, the results applied in order; a pair
  earlier trajectories of the step will make known is left to them, and each trajectory slot
  keeps its own m_k, m_u (learner/concurrent.py). ``workers = 1`` is this loop. An episodic
  fidelity has one simulator object per slot (``slot_simulators``, learner/slots.py).
* An episodic fidelity (one that can only be reset and stepped) runs a trajectory as an
  episode; at a switch into one in mid-trajectory the trajectory is replayed there from
  its start (or, with ``episodic_switch = "end"``, ends). See learner/episodes.py.
"""
from __future__ import annotations

import dataclasses
import logging
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from mfrl.learner.concurrent import Rounds
from mfrl.learner.episodes import Episodes, reset_state
from mfrl.learner.exploration import ActionChoice
from mfrl.learner.knowledge import KnowledgeBase, known_threshold, single_outcome_threshold
from mfrl.learner.planner import PlannerSettings, PlanningModel, PlanResult, greedy, marginal, value_iteration
from mfrl.learner.plausibility import BudgetExhausted, EpisodeCheck, TransitionCheck, Verdict
from mfrl.learner.reproduction import reproduce
from mfrl.learner.results import (ConfirmedFailure, FailureScenario, IterationRecord, SearchResult, Step,
                                  failure_state, path_key, scenario_key, simulator_record)
from mfrl.learner.seeding import SeedStream
from mfrl.learner.settings import LearnerSettings
from mfrl.learner.slots import slot_objects
from mfrl.learner.sweeping import SweepingPlanner
from mfrl.protocol import errors
from mfrl.protocol.errors import ConfigError, MfrlError
from mfrl.protocol.simulator import AnySimulator, State, Transition

logger = logging.getLogger("mfrl.learner")

Rho = Callable[[int, State], State]  # rho(d, s): state s of fidelity d as seen by fidelity d-1


def identity_rho(d: int, state: State) -> State:
    return state


def reward_unit(infos: list) -> float:
    """The largest reward magnitude the simulators announce (1 if they announce only 0): the unit of
    every reward-valued setting under ``reward_units = "relative"``."""
    u = max(max(abs(i.reward_min), abs(i.reward_max)) for i in infos)
    return float(u) if u > 0 else 1.0


@dataclass
class SearchProgress:
    """Where search(s, n) stands after its last whole iteration: what a checkpoint resumes."""

    s0: State
    n: int | None  # None: no iteration limit (an HF budget ends the search)
    iteration: int = 0  # whole iterations done
    scenarios: dict[tuple, FailureScenario] = field(default_factory=dict)  # by scenario key, in order found
    failures: dict[tuple, ConfirmedFailure] = field(default_factory=dict)  # by D state path, in order confirmed
    by_id: list[ConfirmedFailure] = field(default_factory=list)  # the same, by id - 1
    places: set[State] = field(default_factory=set)  # the confirmed failures' failure states
    modes: set[str] = field(default_factory=set)  # their named modes
    log: list[IterationRecord] = field(default_factory=list)
    failed_iterations: int = 0
    first_hf: int | None = None  # high-fidelity samples up to the first confirmed failure
    first_iter: int | None = None
    first_wall: float | None = None
    elapsed_s: float = 0.0  # wall time so far, earlier sessions included
    carry: Any = None  # workers > 1: what a round left to the next (learner/concurrent.py, ``Carry``)


@dataclass
class Trajectory:
    steps: list[Step]
    converged: bool

    @property
    def failed(self) -> bool:
        return bool(self.steps) and self.steps[-1].failure


class MFRLFalsify:
    """The learner. ``simulators`` run from the lowest fidelity to the highest (D).

    With ``workers`` = N > 1 an episodic fidelity d needs one simulator object per trajectory
    slot: ``slot_simulators[d]``, N objects (None for a generative d), or - ``slot_simulators``
    None - ``simulators[d]`` a ``SlotSimulators`` of them (learner/slots.py; what
    ``build_simulators`` gives a campaign). The caller closes them."""

    def __init__(self, simulators: list[AnySimulator], fidelity_names: list[str] | None = None,
                 settings: LearnerSettings | None = None, seed: int = 0, rho: Rho = identity_rho,
                 algorithm: str | None = None, known_samples: list[int | None] | None = None,
                 hf_budget: int | None = None, begin_from_state: bool = True, lf_budget: int | None = None,
                 time_budget_s: float | None = None,
                 slot_simulators: list[list[AnySimulator] | None] | None = None) -> None:
        if not simulators:
            raise ValueError("MF-RL-falsify needs at least one simulator")
        self.sims = simulators
        self.settings = settings or LearnerSettings()
        infos = [sim.info() for sim in simulators]
        self.names = fidelity_names or [i.fidelity for i in infos]
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"fidelity names must be distinct, got {self.names}")
        n_actions = {i.n_actions for i in infos}
        if len(n_actions) != 1:
            raise ValueError(f"all fidelities must have the same number of actions, got {sorted(n_actions)}")
        self.D = len(simulators)
        self.A = n_actions.pop()
        self.algorithm = algorithm or ("mf" if self.D > 1 else "sf")
        self.seed = seed
        self.rho = rho
        s = self.settings
        # every value the planner and the action choice see is in units of ``unit``: 1 (rewards as
        # the simulators give them, the paper's) or the largest announced reward magnitude
        # (reward_units = "relative": rewards x10 give the very same search)
        self.unit = reward_unit(infos) if s.reward_units == "relative" else 1.0
        self.beta = [self.in_units("beta", b) for b in s.betas(self.D)]
        self.planner = PlannerSettings(gamma=s.gamma, tolerance=self.in_units("vi_tolerance", s.vi_tolerance),
                                       max_sweeps=s.vi_max_sweeps)
        self.r_max = max(i.reward_max for i in infos) / self.unit
        self.reward_scale = reward_unit(infos) / self.unit  # the largest announced |reward|, in planning units
        self.v_max = self.r_max / (1.0 - s.gamma)  # R_max / (1 - gamma)
        self.m = known_threshold(s.epsilon, s.delta)
        self.known_samples = self.thresholds(infos, known_samples)
        for name, limit in (("hf_budget", hf_budget), ("lf_budget", lf_budget), ("time_budget_s", time_budget_s)):
            if limit is not None and limit < 0:
                raise ValueError(f"{name} must be non-negative, got {limit}")
        self.hf_budget = hf_budget
        self.lf_budget = lf_budget if self.D > 1 else None  # (one fidelity: nothing below it to budget)
        self.time_budget_s = time_budget_s
        self._clock: float | None = None  # perf_counter() at the search's start, earlier sessions included

        # initialize: K, Q_d, change_d = false, d = 1, m_k = m_u = 0
        self.K = KnowledgeBase(self.D, self.A, self.known_samples, self.single_thresholds(infos, known_samples))
        self.in_fidelity = [True] * self.D  # per d > 0: d and d-1 in fidelity (Delta <= beta_{d-1})
        self.gap = [0.0] * self.D  # per d > 0: the last Delta measured
        self.Q = [np.full((self.K.capacity, self.A), self._unknown_fill(d)) for d in range(self.D)]
        self.change_d = False
        self.d = 0
        self.m_k = self.m_u = 0
        # workers > 1 (learner/concurrent.py): m_k and m_u of each of the round's trajectory slots
        self.runs = [[0, 0] for _ in range(s.workers)] if s.workers > 1 else []
        # move_up = "settled": per fidelity, pairs become known in a row without moving V_d(s0), and
        # the V_d(s0) of the last one (None: none yet since the last move up from d)
        self.settled = [0] * self.D
        self.settled_value: list[float | None] = [None] * self.D
        self.path_pairs: dict[int, set[tuple[int, int]]] = {}  # confirmed failure id -> the pairs that produced it

        self.samples = [0] * self.D
        self.search_seeds = SeedStream(seed, "search")
        self.choose = ActionChoice(self.in_units("temperature", s.temperature), seed)  # greedy at temperature 0 (Alg. 1)
        # episodic fidelities: episodes begin in search's s0, or (begin_from_state=False) where
        # the simulator's own reset puts them
        self.episodes = Episodes(simulators, seed)
        # workers > 1 with episodic fidelities: slot j's trajectories are episodes of its own objects
        # (learner/slots.py); ``episodes`` is then the Episodes of the slot being worked on
        self.slot_episodes = self.episodes_per_slot(slot_simulators)
        if self.slot_episodes:
            self.episodes = self.slot_episodes[0]
        self.begin_from_state = begin_from_state
        self.last_seed: int | None = None  # the seed of the last search sample
        self.plausibility: TransitionCheck | EpisodeCheck = (
            EpisodeCheck(simulators[-1], self.names[-1], self.episode_begin, s.plausibility_samples, seed,
                         may_sample=self.hf_sample_allowed, mode=s.episodic_check, policy=self.check_policy,
                         t_max=s.t_max, n_actions=self.A)
            if self.episodes.episodic[-1] else
            TransitionCheck(simulators[-1], self.names[-1], self.K.levels[-1], self.K.states,
                            s.plausibility_samples, seed,
                            deterministic=s.trust_deterministic and getattr(infos[-1], "deterministic", False),
                            may_sample=self.hf_sample_allowed, budget_left=self.hf_budget_left, rule=s.confirmation,
                            width=s.workers))
        if self.slot_episodes and isinstance(self.plausibility, EpisodeCheck):  # (tries at once on free objects)
            self.plausibility.budget_left = lambda: self.budget_left(self.D - 1)
        self.reproduction_samples = 0  # D samples of the reproduction re-runs
        self.replans = 0
        self.plan_seconds: list[float] = []
        self.vi_unconverged = 0  # plans that hit vi_max_sweeps
        # planning = "incremental": per fidelity, the prioritized-sweeping state (learner/sweeping.py),
        # how many times plan(d) ran (a change of Q_{d-1} changes d's heuristic everywhere), and
        # the count of d-1's plans that d's last plan saw
        self.sweepers = ([SweepingPlanner(self.K, d, s.gamma, self.planner.tolerance, self.unit)
                          for d in range(self.D)] if s.planning == "incremental" else [])
        # and, per d > 0, the same for the in-fidelity test's Q (unknown pairs at Q_{d-1}, no + beta),
        # which ``gap_q`` keeps between plans
        self.gap_sweepers = [SweepingPlanner(self.K, d, s.gamma, self.planner.tolerance, self.unit)
                             for d in range(self.D)] if self.sweepers else []
        self.gap_q: list[np.ndarray | None] = [None] * self.D
        self.plans_of = [0] * self.D
        self.lower_plans_seen = [0] * self.D
        self.incremental_plans = 0  # replans done by sweeping alone
        self.progress: SearchProgress | None = None  # the running search's loop state (checkpointed)

    # -- search(s, n) -------------------------------------------------------------------

    def search(self, s0: State, n: int | None, on_iteration: Callable[[IterationRecord], None] | None = None,
               should_stop: Callable[[], bool] | None = None,
               on_boundary: Callable[[bool], None] | None = None, resume: bool = False) -> SearchResult:
        """Run up to n trajectories from s0 (n None: no limit, until the HF budget is spent).

        ``on_boundary(final)`` is called after every whole iteration (with ``workers`` > 1: every
        whole round of trajectories, learner/concurrent.py) (``final=False``) and once
        when the search stops without an error (``final=True``): the moments at which the
        learner's state is a consistent checkpoint. ``resume`` continues ``self.progress``
        (restored from a checkpoint) instead of starting afresh.
        """
        if n is None and self.hf_budget is None and self.time_budget_s is None and self.lf_budget is None:
            raise ValueError("a search without an iteration limit needs a budget (hf_budget, lf_budget or time_budget_s)")
        if resume and self.progress is not None:
            p = self.progress
            if (tuple(p.s0), p.n) != (tuple(s0), n):
                raise ValueError(f"cannot resume a search of {p.n} iterations from {list(p.s0)} as one of "
                                 f"{n} from {list(s0)}")
        else:
            p = self.progress = SearchProgress(s0=tuple(s0), n=n)
        start = self._clock = time.perf_counter() - p.elapsed_s  # earlier sessions count towards the wall time
        stopped_on = "iterations"
        error: str | None = None
        error_code: str | None = None
        for episodes in self.slot_episodes or [self.episodes]:
            episodes.start_state = s0 if self.begin_from_state else None
        rounds = Rounds(self, self.settings.workers) if self.settings.workers > 1 else None
        while n is None or p.iteration < n:
            spent = self.spent_budget()
            if spent is not None:
                stopped_on = spent
                break
            if should_stop is not None and should_stop():
                stopped_on = "signal"
                break
            if rounds is not None:  # workers > 1: a round of trajectories in lockstep (learner/concurrent.py)
                out = rounds.run(p, s0, start, n)
                p.log.extend(out.records)
                p.iteration += len(out.records)
                p.elapsed_s = time.perf_counter() - start
                if out.error is not None:
                    error, error_code = self._stopping_error(out.error, p.iteration + 1)
                    stopped_on = "error"
                try:
                    for record in out.records:
                        if on_iteration is not None:
                            on_iteration(record)
                    if on_boundary is not None and error is None and out.stopped_on is None:
                        on_boundary(False)
                except Exception as e:  # noqa: BLE001
                    error, error_code = self._stopping_error(e, p.iteration)
                    stopped_on = "error"
                if error is not None:
                    break
                if out.stopped_on is not None:
                    stopped_on = out.stopped_on
                    break
                continue
            i = p.iteration + 1
            try:
                # reinitialize(Sigma): a no-op for generative fidelities, a new episode for episodic ones
                f = self.evaluate_state(self.episodes.start(self.d, self.trajectory_start(s0, i)))
                self.episodes.finish()
                if f.failed:
                    p.failed_iterations += 1
                    self.record_failure(p, f.steps, i, start)
                rechecked = self.recheck(p, i, start)
            except BudgetExhausted as e:
                stopped_on = e.budget or self.spent_budget() or "hf_budget"  # the cut trajectory is dropped
                break
            except Exception as e:  # noqa: BLE001 - whatever fails, the result so far is kept
                # A simulator died, refused or answered garbage, or planning failed: stop here.
                error, error_code = self._stopping_error(e, i)
                stopped_on = "error"
                break
            record = self.iteration_record(p, i, f, rechecked)
            p.log.append(record)
            p.iteration = i
            p.elapsed_s = time.perf_counter() - start
            try:  # the caller's hooks (progress, checkpoint): their failure too keeps the result
                if on_iteration is not None:
                    on_iteration(record)
                if on_boundary is not None:
                    on_boundary(False)
            except Exception as e:  # noqa: BLE001
                error, error_code = self._stopping_error(e, i)
                stopped_on = "error"
                break
        for episodes in self.slot_episodes or [self.episodes]:
            try:
                episodes.finish()  # (after a stop: free what a live service still holds)
            except MfrlError:
                pass
        if error is None and on_boundary is not None:
            try:
                on_boundary(True)
            except Exception as e:  # noqa: BLE001
                error, error_code = self._stopping_error(e, p.iteration)
        if rounds is not None:
            # stopped between rounds (a signal, the wall clock, a hook's error): the queued checks judged for
            # the result - after the last checkpoint, which keeps them queued, so that a search resumed
            # from it goes on as one never stopped
            try:
                records = rounds.settle(p, start)
                p.log.extend(records)
                p.iteration += len(records)
                for record in records:
                    if on_iteration is not None:
                        on_iteration(record)
            except Exception as e:  # noqa: BLE001
                if error is None:
                    error, error_code = self._stopping_error(e, p.iteration + 1)
                    stopped_on = "error"
            finally:
                rounds.shutdown()
        # copies: the progress stays what a checkpoint resumes from
        scenarios = [dataclasses.replace(fs, unconfirmed_steps=list(fs.unconfirmed_steps)) for fs in p.scenarios.values()]
        failures = [dataclasses.replace(cf, reproduction=dataclasses.replace(cf.reproduction)) for cf in p.by_id]
        return SearchResult(
            algorithm=self.algorithm, iterations=len(p.log), seed=self.seed, initial_state=s0,
            fidelities=list(self.names), samples=self.sample_counts(),
            plausibility_samples=self.check_samples, reproduction_samples=self.reproduction_samples,
            scenarios=scenarios, failures=failures,
            first_failure_high_fidelity_samples=p.first_hf, first_failure_iteration=p.first_iter,
            first_failure_wall_s=p.first_wall, log=list(p.log), check=self.check_description(),
            simulators=[simulator_record(name, sim) for name, sim in zip(self.names, self.sims)],
            wall_time_s=time.perf_counter() - start, stopped_early=stopped_on in ("signal", "error"), error=error,
            error_code=error_code, stopped_on=stopped_on, hf_budget=self.hf_budget, lf_budget=self.lf_budget,
            time_budget_s=self.time_budget_s)

    def iteration_record(self, p: SearchProgress, i: int, f: Trajectory, rechecked: int) -> IterationRecord:
        """The log entry of iteration i (trajectory f), with the counts as they stand now."""
        return IterationRecord(
            iteration=i, samples=self.sample_counts(), plausibility_samples=self.check_samples,
            failures=p.failed_iterations, distinct_failures=len(p.scenarios), confirmed=len(p.failures),
            fidelity=self.names[self.d], converged=f.converged, failed=f.failed,
            confirmed_failure_states=len(p.places), confirmed_modes=len(p.modes), rechecked=rechecked)

    @property
    def r_inc(self) -> float:
        """R_inc in the units the learner plans in."""
        return self.in_units("r_inc", self.settings.r_inc)

    @property
    def r_inc_max(self) -> float:
        """The bound on one pair's total shaping, in the units the learner plans in."""
        return self.in_units("r_inc_max", self.settings.r_inc_max)

    def in_units(self, key: str, value: float) -> float:
        """A reward-valued setting in the units the learner plans in (``self.unit``): as given, or -
        for a key the config gave in the simulators' reward units (``absolute_keys``) - divided by it."""
        return value / self.unit if key in self.settings.absolute_keys else value

    def trajectory_start(self, s0: State, i: int) -> State:
        """Where trajectory i starts: s0, or with ``reset_seed = "trajectory"`` its own reset seed for
        episodic fidelities and - a campaign without initial state - the highest fidelity's reset
        for that seed for generative ones."""
        if self.settings.reset_seed != "trajectory":
            return s0
        z = self.episodes.trajectory_reset(i)
        if self.begin_from_state or all(self.episodes.episodic):
            return s0
        return reset_state(self.episodes.sims[-1], z)  # (with slot objects: this slot's, free now)

    def _stopping_error(self, e: Exception, i: int) -> tuple[str, str]:
        """(message, code) of the error that stops the search at iteration i; a bug is logged in full."""
        if not isinstance(e, MfrlError):
            logger.error("iteration %d failed with an internal error", i, exc_info=e)
        code = errors.error_code(e)
        return f"{type(e).__name__} [{code}]: {e}", code

    # -- isPlausible(f, D): failures confirmed by D ------------------------------------------

    def record_failure(self, p: SearchProgress, steps: list[Step], i: int, start: float) -> None:
        """A failure scenario found at iteration i: check a new one in D (isPlausible); re-judge one
        found again while unconfirmed - this time its steps may have been sampled in D itself
        (rule 1), which D's knowledge need not have recorded (a known pair is not learned)."""
        key = scenario_key(steps)
        fs = p.scenarios.get(key)
        if fs is not None:
            fs.times_found += 1
            if fs.confirmed:
                p.by_id[fs.failure_id - 1].times_found += 1  # type: ignore[operator]
                self.penalise_repeat(p, fs.failure_id, steps)  # type: ignore[arg-type]
                return
            verdict = self.plausibility.evidence([steps, fs.steps])
            if not verdict.confirmed:
                fs.unconfirmed_steps = [j for j in fs.unconfirmed_steps if j in verdict.open_steps]
                return
        else:
            # kept, every step undecided, if a simulator error cuts its check short
            z = self.episodes.reset_seed if self.episodes.any else None  # how its episodes began
            p.scenarios[key] = FailureScenario(steps, i, confirmed=False, unchecked=True,
                                               unconfirmed_steps=list(range(len(steps))), begin_seed=z)
            verdict = self.plausibility.judge(steps)
            fs = p.scenarios[key] = FailureScenario(steps, i, confirmed=False, unconfirmed_steps=verdict.open_steps,
                                                    unchecked=verdict.cut, begin_seed=z)
            if not verdict.confirmed:
                self.plausibility.watch(key, steps, verdict.open_steps)
                return
        self.confirm(p, fs, verdict, i, start)

    def register_pairs(self, failure_id: int, steps: list[Step]) -> None:
        """The pairs of ``steps`` produced confirmed failure path ``failure_id``: each counted once per path
        in ``K.failure_paths`` (the witness's, and those of every trajectory that found the path again)."""
        mine = self.path_pairs[failure_id]
        for st in steps:
            si = self.K.states.get(st.state)
            if si is not None and (si, st.action) not in mine:
                mine.add((si, st.action))
                self.K.failure_paths[si, st.action] += 1

    def penalise_repeat(self, p: SearchProgress, failure_id: int, steps: list[Step]) -> tuple[int, int] | None:
        """Confirmed failure path ``failure_id`` found again by ``steps`` (``repeat_penalty`` > 0): lower by
        R_rep the shaping of the pair of ``steps`` that the fewest confirmed failure paths share (the latest
        of those), down to minus the largest announced |reward|, and replan; none if every confirmed path
        shares it. The pair, or None."""
        self.register_pairs(failure_id, steps)
        if self.settings.repeat_penalty <= 0:
            return None
        K, target, fewest = self.K, None, None
        for st in steps:
            si = K.states.get(st.state)
            if si is not None and (fewest is None or K.failure_paths[si, st.action] <= fewest):
                fewest, target = int(K.failure_paths[si, st.action]), (si, st.action)
        floor = -self.reward_scale
        if target is None or fewest >= len(p.by_id) or K.shaping[target] <= floor:
            return None
        step = self.in_units("repeat_penalty", self.settings.repeat_penalty)
        K.set_shaping(*target, max(K.shaping[target] - step, floor))
        self.Q[self.d] = self.plan(self.d)
        return target

    def recheck(self, p: SearchProgress, i: int, start: float) -> int:
        """Re-judge (no sample) the scenarios waiting for what D's knowledge observed this iteration
        (the paper's filter at the end of search, applied when it can change a verdict); how many
        it confirmed."""
        n = 0
        for key in self.plausibility.confirmable():
            fs = p.scenarios[key]
            if fs.confirmed:
                continue
            verdict = self.plausibility.evidence([fs.steps])
            if verdict.confirmed:
                self.confirm(p, fs, verdict, i, start)
                n += 1
            else:
                fs.unconfirmed_steps = verdict.open_steps
        return n

    def confirm(self, p: SearchProgress, fs: FailureScenario, verdict: Verdict, i: int, start: float) -> None:
        """D confirmed scenario fs: one failure per D state path; a new one gets its re-runs."""
        assert verdict.witness is not None
        fs.confirmed, fs.unchecked, fs.unconfirmed_steps, fs.confirmed_at = True, False, [], i
        cf = p.failures.get(path_key(verdict.witness.steps))
        if cf is not None:
            cf.times_found += 1
            fs.failure_id = cf.id
            self.penalise_repeat(p, cf.id, fs.steps)
            return
        cf = ConfirmedFailure(id=len(p.by_id) + 1, witness=verdict.witness, confirmed_at_iteration=i,
                              high_fidelity_samples=self.high_fidelity_samples, check=verdict.how)
        fs.failure_id = cf.id
        p.failures[cf.key] = cf
        p.by_id.append(cf)
        self.path_pairs[cf.id] = set()
        self.register_pairs(cf.id, cf.witness.steps)
        p.places.add(failure_state(cf.witness.steps))
        if cf.mode is not None:
            p.modes.add(cf.mode)
        if p.first_hf is None:
            p.first_hf, p.first_iter = self.high_fidelity_samples, i
            p.first_wall = time.perf_counter() - start
        if self.settings.reproduction_tries:
            def counted() -> None:
                self.reproduction_samples += 1

            try:
                reproduce(self.plausibility.sim, cf.witness, self.settings.reproduction_tries, self.seed,
                          may_sample=self.hf_sample_allowed, counted=counted, into=cf.reproduction,
                          budget_left=self.hf_budget_left, together=self.settings.workers > 1)
            except BudgetExhausted:
                pass  # the tries done count; the iteration ends as usual and the search stops on the budget

    def episode_begin(self) -> tuple[State | None, int]:
        """How every episode of this run begins: (initial state or None for the simulator's reset, seed)."""
        return self.episodes.start_state, self.episodes.reset_seed

    def check_policy(self, state: State) -> int | None:
        """The adversary's action in D off a scenario's path (closed-loop check): greedy on Q of the
        fidelity in use, at ``state`` mapped down to it; None for a state the learner never saw."""
        for dd in range(self.D - 1, self.d, -1):
            state = self.rho(dd, state)
        si = self.K.states.get(state)
        return None if si is None else greedy(self._q(self.d)[si])

    def check_description(self) -> dict:
        """Which check confirmed failures, with its settings (the result's ``check``)."""
        s, c = self.settings, self.plausibility
        out = {"fidelity": self.names[-1], "kind": c.kind, "max_samples": c.max_samples,
               "reproduction_tries": s.reproduction_tries}
        if isinstance(c, EpisodeCheck):
            out["modes"] = list(c.modes)
        else:
            out["rule"] = c.rule
        return out

    # -- evaluateState(s) ---------------------------------------------------------------

    def evaluate_state(self, s: State) -> Trajectory:
        K, t_max = self.K, self.settings.t_max
        f: list[Step] = []
        si = K.index(s)
        terminal = met_unknown = False
        while not terminal and len(f) < t_max:
            d = self.d
            a = self.choose(self._q(d)[si])  # argmax_a Q_d(s, a); a softmax at temperature > 0
            if (d > 0 and self.change_d and self.m_u >= self.settings.m_unknown
                    and not K.known_at(d - 1, K.index(self.rho(d, s)), a)):
                self.Q[d - 1] = self.plan(d - 1)
                self._switch(d - 1)
                if self.episodes.needs_replay(d - 1):  # episodic d-1: replay the trajectory there
                    if self.settings.episodic_switch == "end" and f:  # (nothing to carry over: begin there)
                        break
                    s, si, terminal, unknown = self._replay(d - 1, f)
                    met_unknown |= unknown
                continue

            step, sn, terminal, known = self.sample_and_learn(d, s, si, a)
            if known:
                self.m_k, self.m_u = self.m_k + 1, 0
            else:
                self.m_u, self.m_k = self.m_u + 1, 0
                met_unknown = True
            f.append(step)
            s, si = step.next_state, sn

            if d < self.D - 1 and (self.m_k >= self.settings.m_known or self.settled[d] >= self.settings.m_known):
                self.settled[d], self.settled_value[d] = 0, None
                self.Q[d + 1] = self.plan(d + 1)
                self._switch(d + 1)
                self.change_d = False
                if self.episodes.needs_replay(d + 1):  # episodic d+1: replay the trajectory there
                    if self.settings.episodic_switch == "end" and f:  # (nothing to carry over: begin there)
                        break
                    s, si, terminal, unknown = self._replay(d + 1, f)
                    met_unknown |= unknown

        return self.finish_trajectory(f, met_unknown)

    def finish_trajectory(self, f: list[Step], met_unknown: bool) -> Trajectory:
        """The trajectory f is over: isConverged(f), and on a converged one the marginal update."""
        converged = self.is_converged(f, met_unknown)
        if converged and self.settings.r_inc > 0:
            self.marginal_update(f)
        return Trajectory(f, converged)

    def sample_and_learn(self, d: int, s: State, si: int, a: int) -> tuple[Step, int, bool, bool]:
        """Sample fidelity d; update K_d if (s, a) is unknown there; replan once it is known.

        Returns the step, the next state's index, whether the step was terminal, and
        whether (s, a) was known at d when met.
        """
        known = self.K.known_at(d, si, a)
        return self.learn(d, s, si, a, known, self.draw(d, s, a))

    def learn(self, d: int, s: State, si: int, a: int, known: bool, t: Transition) -> tuple[Step, int, bool, bool]:
        """Update K_d from the sample t of (s, a) if the pair was unknown; replan once it is known."""
        K = self.K
        sn = K.index(t.next_state)
        info = dict(t.info) if t.failure else None  # what the simulator said about a failure (mode, ...)
        level = K.levels[d]
        if not known:
            if level.update(si, a, sn, t.reward, t.terminal, t.failure, self.last_seed, info):
                self.change_d = True  # a pair became known at d
                self.Q[d] = self.plan(d)
                self.count_settled(d)
        elif level.watched(si, a):  # known on a single outcome so far (learned determinism): still learned
            level.update(si, a, sn, t.reward, t.terminal, t.failure, self.last_seed, info)
            if not level.known(si, a):  # a second outcome: unknown again, every value built on it replanned
                self.Q[d] = self.plan(d)
        return Step(s, a, t.next_state, t.reward, self.names[d], t.failure, self.last_seed, info), sn, t.terminal, known

    def count_settled(self, d: int) -> None:
        """After a pair became known at a noisy fidelity d (move_up = "settled"; noisy: some pair of d
        gave two outcomes): one more in a row if max_a Q_d(s0, a) moved by no more than twice value
        iteration's accuracy (each plan is within tolerance * gamma / (1 - gamma) of its fixed
        point), else the count starts again. A fidelity that has shown no noise keeps the run rule
        alone: there the run of known pairs comes once its policy has converged."""
        si = None if self.progress is None else self.K.states.get(self.progress.s0)
        if self.settings.move_up != "settled" or d == self.D - 1 or si is None or not self.K.levels[d].noisy:
            return
        v = float(self._q(d)[si].max())
        last = self.settled_value[d]
        accuracy = 2.0 * self.planner.tolerance * self.settings.gamma / (1.0 - self.settings.gamma)
        self.settled[d] = self.settled[d] + 1 if last is not None and abs(v - last) <= accuracy else 0
        self.settled_value[d] = v

    def draw(self, d: int, s: State, a: int) -> Transition:
        """One search sample of fidelity d (a step of its episode if episodic), counted; refused
        when it would exceed the HF budget. Its seed is ``last_seed``."""
        self.check_budget(d)
        self.last_seed = z = self.search_seeds.next()
        t = self.episodes.step(d, s, a, z)
        self.samples[d] += 1
        return t

    def check_budget(self, d: int) -> None:
        """Raise BudgetExhausted if one more sample of fidelity d would exceed its budget (HF: the
        highest fidelity; LF: all lower ones together) or the wall-clock budget is spent."""
        if d == self.D - 1:
            if not self.hf_sample_allowed():
                raise BudgetExhausted("hf_budget" if self.out_of_time() is None else "time_budget")
        elif self.lf_budget is not None and self.low_fidelity_samples >= self.lf_budget:
            raise BudgetExhausted("lf_budget")
        elif self.out_of_time() is not None:
            raise BudgetExhausted("time_budget")

    def spent_budget(self) -> str | None:
        """Which budget is spent before the next iteration (its ``stopped_on`` reason), or None.

        The LF budget stops the search once every lower-fidelity sample it allows is taken (an MF
        search samples them from its first step; one of SF's never does)."""
        if self.hf_budget is not None and self.high_fidelity_samples >= self.hf_budget:
            return "hf_budget"
        if self.lf_budget is not None and self.low_fidelity_samples >= self.lf_budget:
            return "lf_budget"
        return self.out_of_time()

    def out_of_time(self) -> str | None:
        """"time_budget" once the wall clock of the search (earlier sessions included) reaches its budget."""
        if self.time_budget_s is None or self._clock is None:
            return None
        return "time_budget" if time.perf_counter() - self._clock >= self.time_budget_s else None

    def _replay(self, d: int, f: list[Step]) -> tuple[State, int, bool, bool]:
        """Replay the trajectory in episodic fidelity d; f becomes d's episode (learner/episodes.py)."""
        f[:], s, terminal, met_unknown = self.episodes.replay(d, self.replayed, self.check_budget)
        return s, self.K.index(s), terminal, met_unknown

    def replayed(self, d: int, s: State, a: int, z: int, t: Transition) -> tuple[Step, bool]:
        """A replayed step (from s, action a, seed z, transition t) of episodic fidelity d: counted
        and learned from; the step, and whether (s, a) was known at d."""
        self.samples[d] += 1
        self.last_seed, si = z, self.K.index(s)
        step, _, _, known = self.learn(d, s, si, a, self.K.known_at(d, si, a), t)
        return step, known

    def episodes_per_slot(self, given: list[list[AnySimulator] | None] | None) -> list[Episodes]:
        """``workers`` = N > 1 with an episodic fidelity: one ``Episodes`` per slot, slot j's over object
        j of each episodic fidelity (``given[d]``, N objects; None: the ``SlotSimulators`` of
        learner/slots.py in ``simulators``) and the one object of each generative one; else none."""
        n = self.settings.workers
        if n == 1 or not self.episodes.any:
            return []
        objects = slot_objects(self.sims) if given is None else list(given)
        if len(objects) != self.D:
            raise ValueError(f"slot_simulators lists {len(objects)} fidelities for {self.D}")
        episodic = self.episodes.episodic
        missing = [name for name, e, objs in zip(self.names, episodic, objects) if e and objs is None]
        if missing:
            raise ConfigError(f"learner.workers = {n}: episodic fidelities ({', '.join(missing)}) need one simulator "
                              f"object per slot, {n} each (an episode is one object's; see learner/slots.py)",
                              key="learner.workers")
        for name, e, objs in zip(self.names, episodic, objects):
            if e and len(objs) != n:  # type: ignore[arg-type]
                raise ValueError(f"fidelity {name!r}: {len(objs)} slot simulators for workers = {n}")  # type: ignore[arg-type]
        return [Episodes([objs[j] if e else sim for sim, e, objs in zip(self.sims, episodic, objects)],  # type: ignore[index]
                         self.seed) for j in range(n)]

    def use_slot(self, j: int) -> None:
        """Work on slot j's trajectory (slot objects only): its ``Episodes`` (reset seed, begin), and
        an episodic D's checks and re-runs on its object of D (free: its episodes have ended)."""
        self.episodes = self.slot_episodes[j]
        if isinstance(self.plausibility, EpisodeCheck):
            self.plausibility.sim = self.episodes.sims[-1]
            self.plausibility.spare = []  # (``Rounds.release`` names the free ones while it checks)

    def budget_left(self, d: int) -> float:
        """How many more samples of fidelity d the budgets allow now (its HF or LF budget; 0 once
        the wall-clock budget is spent): what a batch of d's samples may take without a cut."""
        if self.out_of_time() is not None:
            return 0.0
        if d == self.D - 1:
            return self.hf_budget_left()
        return float("inf") if self.lf_budget is None else self.lf_budget - self.low_fidelity_samples

    def hf_budget_left(self) -> float:
        """How many more fidelity-D samples the HF budget allows (inf: no budget)."""
        return float("inf") if self.hf_budget is None else self.hf_budget - self.high_fidelity_samples

    def hf_sample_allowed(self) -> bool:
        """May one more fidelity-D sample be taken within the HF budget (and the wall-clock budget)?"""
        return (self.hf_budget is None or self.high_fidelity_samples < self.hf_budget) and self.out_of_time() is None

    def _switch(self, d: int) -> None:
        self.d = d
        self.m_k = self.m_u = 0

    def is_converged(self, f: list[Step], met_unknown: bool) -> bool:
        """isConverged(f): every pair of f known - when met (default), or at the end of f."""
        if not f:
            return False
        if self.settings.convergence == "met":
            return not met_unknown
        level = {name: i for i, name in enumerate(self.names)}
        index = self.K.states.get
        return all(self.K.known_at(level[st.fidelity], index(st.state), st.action) for st in f)

    # -- plan(d) ------------------------------------------------------------------------

    def plan(self, d: int) -> np.ndarray:
        """Value iteration on fidelity d's knowledge model, warm-started from Q_d; with
        ``planning = "incremental"``, prioritized sweeping from the pairs whose model changed
        where the change is local (``plan_incremental``), else the same value iteration."""
        start = time.perf_counter()
        self.plans_of[d] += 1
        q = self.plan_incremental(d) if self.sweepers else None
        if q is None:
            q = self.plan_full(d)
        self.replans += 1
        self.plan_seconds.append(time.perf_counter() - start)
        return q

    def plan_full(self, d: int) -> np.ndarray:
        """Value iteration on fidelity d's whole knowledge model, warm-started from Q_d (the reference)."""
        rows = len(self.K.states)
        lower = self._lower_q(d, rows) if d > 0 else np.full((rows, self.A), self.v_max)
        model = self.planning_model(d, lower)
        if d > 0 and self.settings.fidelity_check:
            self.gap[d] = self.fidelity_gap(model, lower, d if self.sweepers else None)
            self.in_fidelity[d] = self.gap[d] <= self.beta[d - 1]
        result = self._solve(dataclasses.replace(model, heuristic=self.heuristic(d, lower),
                                                 **self.initial_model(d, model)), self.Q[d])
        q = self._padded(result.q, self._unknown_fill(d))
        if self.sweepers:
            self.sweepers[d].rebase(q, rows, result.converged and self.local_changes(d))
            self.lower_plans_seen[d] = self.plans_of[d - 1] if d > 0 else 0
        return q

    def local_changes(self, d: int) -> bool:
        """Can plan(d) follow a change by sweeping (learner/sweeping.py)? Not with optimism = "model"
        (an unknown pair's value is the mean of every V), nor above the lowest fidelity when rho is
        not the identity (Q_{d-1}(rho(s), a) would need mapping every plan)."""
        if self.settings.optimism == "model":
            return False
        return d == 0 or self.rho is identity_rho

    def plan_incremental(self, d: int) -> np.ndarray | None:
        """Q_d updated in place by prioritized sweeping from the pairs whose model changed since the
        last plan(d), or None where full value iteration must run: no converged full plan to start
        from, a change that is not local (``local_changes``), Q_{d-1} replanned since (the heuristic
        Q_{d-1} + beta moved everywhere), the in-fidelity test changing its verdict (the heuristic
        of every unknown pair changes with it), or a sweep past its work limit (its partial work
        then warm-starts value iteration). Within 2 tol gamma / (1 - gamma) of the model's fixed
        point; the in-fidelity test's own Q (``gap_incremental``) is swept the same way."""
        sweeper = self.sweepers[d]
        if not sweeper.valid or (d > 0 and self.lower_plans_seen[d] != self.plans_of[d - 1]):
            return None
        rows = len(self.K.states)
        if d > 0 and self.settings.fidelity_check:
            gap = self.gap_incremental(d, rows, self._q(d - 1))
            if gap is None or (gap <= self.beta[d - 1]) != self.in_fidelity[d]:
                return None
            self.gap[d] = gap
        q = self._q(d)
        if d == 0 or not self.in_fidelity[d]:
            lower, bonus = None, self.v_max
        else:
            lower, bonus = self._q(d - 1), self.beta[d - 1]
        # past 2% of the pairs a sweep costs about what value iteration does
        if not sweeper.sweep(q, rows, lower, bonus, work_limit=max(1_000, rows * self.A // 50)):
            return None
        self.incremental_plans += 1
        return q

    def _solve(self, model: PlanningModel, q0: np.ndarray) -> PlanResult:
        result = value_iteration(model, q0, self.planner)
        if not result.converged:
            self.vi_unconverged += 1
            if self.vi_unconverged == 1:
                warnings.warn(f"value iteration stopped after {result.sweeps} sweeps with residual "
                              f"{result.residual:.3g} > vi_tolerance; raise vi_max_sweeps", RuntimeWarning,
                              stacklevel=3)
        return result

    def planning_model(self, d: int, heuristic: np.ndarray) -> PlanningModel:
        """The MDP that fidelity d plans on (Alg. 1's plan(d) before P.train), over the
        first ``len(heuristic)`` states (states that rho added since are left out)."""
        K, rows, A = self.K, heuristic.shape[0], self.A
        src = K.source(d)[:rows]  # highest d' >= d knowing each pair, -1 if none
        src_flat = src.ravel()
        reward = np.zeros((rows, A))
        pairs, nexts, probs, terms = [], [], [], []
        for dd in range(d, self.D):
            level = K.levels[dd]
            mine = src == dd
            reward[mine] = level.r_hat(rows)[mine] / self.unit
            pair, nxt, term, count = level.outcomes()
            keep = src_flat[pair] == dd
            pairs.append(pair[keep])
            nexts.append(nxt[keep])
            terms.append(term[keep])
            probs.append(count[keep] / level.count.ravel()[pair[keep]])  # (pair < rows * A: src_flat indexed it)
        reward += K.shaping[:rows]
        return PlanningModel(
            n_states=rows, n_actions=A, known=src >= 0, reward=reward, heuristic=heuristic,
            out_pair=np.concatenate(pairs), out_next=np.concatenate(nexts),
            out_prob=np.concatenate(probs), out_terminal=np.concatenate(terms))

    def heuristic(self, d: int, lower: np.ndarray) -> np.ndarray:
        """Value of pairs unknown at d: Q_{d-1}(rho(s), a) + beta_{d-1} (``lower`` + beta) while
        d and d-1 are in fidelity, else (and at the lowest fidelity) R_max / (1 - gamma)."""
        if d == 0 or not self.in_fidelity[d]:
            return np.full(lower.shape, self.v_max)
        return lower + self.beta[d - 1]

    def initial_model(self, d: int, model: PlanningModel) -> dict:
        """optimism = "model": where unknown pairs would take R_max / (1 - gamma), they take the
        paper's initial model instead - reward R_max, uniform transitions over S-hat."""
        if self.settings.optimism != "model" or (d > 0 and self.in_fidelity[d]):
            return {}
        return {"uniform": ~model.known, "uniform_reward": self.r_max}

    def fidelity_gap(self, model: PlanningModel, lower: np.ndarray, d: int | None = None) -> float:
        """Delta = max |Q_d(s, a) - Q_{d-1}(rho(s), a)| over the pairs known at d (0 if none).

        Q_d here is planned on d's known pairs (``model``) with Q_{d-1}(rho(s), a) - ``lower``,
        without + beta - for the others: the optimism must not enter the test that decides on it.
        With ``planning = "incremental"`` (``d`` given), that Q is kept to be swept next time.
        """
        if not model.known.any():
            if d is not None:
                self.gap_sweepers[d].rebase(lower, 0, False)
            return 0.0
        result = self._solve(dataclasses.replace(model, heuristic=lower), lower)
        if d is not None:
            self.gap_q[d] = self._padded(result.q, self._unknown_fill(d - 1))
            self.gap_sweepers[d].rebase(self.gap_q[d], model.n_states, result.converged and self.local_changes(d))
        q = result.q
        return float(np.max(np.abs(q[model.known] - lower[model.known])))

    def gap_incremental(self, d: int, rows: int, lower: np.ndarray) -> float | None:
        """Delta of ``fidelity_gap`` with its Q swept from the pairs whose model changed (Q_{d-1}
        unchanged since the last plan(d)), or None where value iteration must run instead."""
        sweeper, q = self.gap_sweepers[d], self.gap_q[d]
        if not sweeper.valid or q is None:
            return None
        if q.shape[0] < lower.shape[0]:  # states discovered since: their pairs unknown, at Q_{d-1}
            q = self.gap_q[d] = np.concatenate([q, lower[q.shape[0]:]])
        if not sweeper.sweep(q, rows, lower, 0.0, work_limit=max(1_000, rows * self.A // 50)):
            return None
        known = np.logical_or.reduce([self.K.levels[dd].known_mask(rows) for dd in range(d, self.D)])
        if not known.any():
            return 0.0
        return float(np.max(np.abs(q[:rows][known] - lower[:rows][known])))

    def _lower_q(self, d: int, rows: int) -> np.ndarray:
        """Q_{d-1}(rho(s), a) for the first ``rows`` states (mapping first: it may grow Q)."""
        mapped = self._rho_rows(d, rows)
        return self._q(d - 1)[mapped]

    # -- marginalUpdate(f) --------------------------------------------------------------

    def marginal_update(self, f: list[Step]) -> tuple[State, int] | None:
        """Lower R(t) by R_inc for the step t of f with the largest marginal; replan Q_d.

        With ``r_inc_max`` > 0 no pair's total shaping goes below -r_inc_max: a pair at its
        bound is passed over for the next-largest marginal, and with every pair of f at its
        bound nothing changes.
        """
        q = self._q(self.d)
        bound = self.r_inc_max
        m_max, target = 0.0, None
        for st in f:
            si = self.K.states.get(st.state)
            m = marginal(q[si])
            if m > m_max and (bound == 0 or self.K.shaping[si, st.action] > -bound):
                m_max, target = m, (si, st.action)
        if target is None:
            return None
        if bound == 0:
            self.K.set_shaping(*target, self.K.shaping[target] - self.r_inc)
        else:
            self.K.set_shaping(*target, max(self.K.shaping[target] - self.r_inc, -bound))
        self.Q[self.d] = self.plan(self.d)
        return self.K.states.states[target[0]], target[1]

    # -- accounting and helpers --------------------------------------------------------

    def thresholds(self, infos: list, known_samples: list[int | None] | None) -> list[int]:
        """The known threshold of each fidelity: configured, 1 if trusted deterministic, else m."""
        given = list(known_samples) if known_samples is not None else [None] * self.D
        if len(given) != self.D:
            raise ValueError(f"known_samples lists {len(given)} values for {self.D} fidelities")
        out = []
        for k, info in zip(given, infos):
            if k is not None and k < 1:
                raise ValueError(f"known_samples must be at least 1, got {k}")
            deterministic = self.settings.trust_deterministic and getattr(info, "deterministic", False)
            out.append(k if k is not None else 1 if deterministic else self.m)
        return out

    def single_thresholds(self, infos: list, known_samples: list[int | None] | None) -> list[int | None]:
        """Per fidelity, the learned-determinism threshold (``learn_determinism``): ceil(ln(1/delta) /
        epsilon) samples of one outcome; None where a pair's threshold is configured or trusted
        deterministic, or the rule is off."""
        if not self.settings.learn_determinism:
            return [None] * self.D
        given = list(known_samples) if known_samples is not None else [None] * self.D
        one = single_outcome_threshold(self.settings.epsilon, self.settings.delta)
        return [one if k is None and m > one else None for k, m in zip(given, self.known_samples)]

    @property
    def high_fidelity_samples(self) -> int:
        """Every sample of fidelity D so far: search, checks and reproduction re-runs together."""
        return self.samples[-1] + self.check_samples

    @property
    def low_fidelity_samples(self) -> int:
        """Every sample of the fidelities below D so far (all search samples: checks draw in D only)."""
        return sum(self.samples[:-1])

    @property
    def check_samples(self) -> int:
        """D samples spent outside the search: checks and reproduction re-runs."""
        return self.plausibility.samples + self.reproduction_samples

    def sample_counts(self) -> dict[str, int]:
        return dict(zip(self.names, self.samples))

    def _unknown_fill(self, d: int) -> float:
        """What plan(d) gives a state with no known pair: R_max / (1 - gamma), plus beta_{d-1}
        and the fill of d-1 for every fidelity in fidelity with the one below."""
        if d == 0 or not self.in_fidelity[d]:
            return self.v_max
        return self._unknown_fill(d - 1) + self.beta[d - 1]

    def _padded(self, q: np.ndarray, fill: float) -> np.ndarray:
        out = np.full((self.K.capacity, self.A), fill)
        out[: q.shape[0]] = q
        return out

    def _q(self, d: int) -> np.ndarray:
        """Q_d, grown to the current state capacity (new rows: all pairs unknown)."""
        if self.Q[d].shape[0] < self.K.capacity:
            self.Q[d] = self._padded(self.Q[d], self._unknown_fill(d))
        return self.Q[d]

    def _rho_rows(self, d: int, rows: int) -> np.ndarray:
        if self.rho is identity_rho:
            return np.arange(rows)
        states = self.K.states.states
        return np.asarray([self.K.index(self.rho(d, states[i])) for i in range(rows)], dtype=np.int64)
