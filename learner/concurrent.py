"""Concurrent search (``workers`` = N > 1): N trajectories in flight, one knowledge base, one planner.

Algorithm 1 runs one trajectory at a time, so a fidelity served by N instances answers one
sample at a time. With ``workers`` = N the search runs N trajectories at once, in lockstep, in
N *slots* (Guo and Brunskill, "Concurrent PAC RL", AAAI 2015: concurrent agents sharing
KWIK-style knowledge keep the guarantees with a near-linear speed-up). A slot whose trajectory
ends takes the search's next one at the next step, so that slots do not idle while the longest
trajectory of N finishes. The search runs in *rounds* of ``PER_SLOT`` x N trajectories begun,
the points at which its state is a consistent checkpoint and a stop is taken: a round ends once
its trajectories have begun and a slot is free. With generative fidelities the trajectories
still running then go on in the next round, and so do the queued checks below (``Carry``, kept
in the search's progress, so a checkpoint holds them): the search is the same whatever the
rounds' size, and no slot idles at a round's end (``benchmarks/bench_scale.py --part profile``
counts the search's batches to D by size: drained rounds left part-full ones). With episodic
fidelities a round ends when all its trajectories have (an open episode cannot be checkpointed).
Each step:

* **slots**: trajectory j of every round runs in slot j, which keeps its own m_k and m_u
  (unknown / known pairs met in a row) across rounds: N interleaved trajectories would
  break each other's runs (one on known pairs resets the other's unknown run), so the
  shared counters of Algorithm 1 would almost never reach m_known or m_unknown - the search
  stuck at the fidelity it is in. One exception: an unknown pair of d met by any trajectory
  resets every slot's m_k (its m_u counts on). Algorithm 1's m_k says that d has taught nothing
  new for m_known samples; a slot's own run of known pairs while another slot is still learning
  d would move the search up from a fidelity that has not settled (on the crossing at N = 2
  that took it to the high fidelity before the first failure more often than the sequential
  search). A switch of fidelity, by any slot, resets every slot's m_k and m_u.
* **choose**: for each trajectory still running, in order, its action at the current
  fidelity d exactly as ``evaluate_state`` chooses it (argmax / softmax of Q_d), then the
  move-down test on its slot's m_u; a move down switches d for every trajectory and the
  step is chosen again at d-1. *Claimed pairs*: an unknown pair whose count at d plus the samples earlier
  trajectories of this step already claimed reaches its known threshold is claimed - the
  earlier samples will make it known, one more would be wasted - and the trajectory takes
  its best other action by Q_d instead (the best unclaimed one; the choice stands if every
  action is claimed). Without the rule, N greedy trajectories from one start all take the
  same pair and a deterministic fidelity wastes N-1 of every N samples.
* **draw**: the step's samples, all of fidelity d, in one ``sample_batch`` (an
  ``InstancePool`` splits it over its idle instances and sends the parts at once: N samples
  cost about one sample's latency), seeds drawn in trajectory order, each sample's budget
  checked in order; a trajectory the budget cuts is dropped, as in the sequential search,
  and the search stops after the step.
* **apply**: the results in trajectory order with the sequential update logic - learn (K_d,
  a replan when a pair becomes known), its slot's m_k / m_u, the move-up test. Once a
  trajectory has moved the fidelity, the later samples of the step (of the old fidelity) are
  still learned from but no longer counted in m_k / m_u, which count the fidelity in use.
* **finish**: a trajectory that ended (terminal, or ``t_max`` steps) is finished as in the
  sequential search - convergence, marginal update - at once; its failure is recorded (checked
  in D) in order, the checks of the new failure scenarios drawing D together first
  (``TransitionCheck.prefetch``; a check's rounds are N wide, ``TransitionCheck._rounds``). It
  is the next iteration (iterations are numbered in the order trajectories end, the start of
  trajectory i - its reset seed with ``reset_seed = "trajectory"`` - in the order they begin).
  *Queued checks* (a generative D): while the search is below D, the checks wait in a queue
  until the pairs they would draw fill a batch of N - a step's one or two new scenarios alone
  would leave most instances idle (``benchmarks/bench_scale.py --part profile`` counts the
  checks' round trips). The queue then becomes the *background batch*: its draws are taken on
  a thread of their own (``TransitionCheck.apart``, into a twin of the check) while the search
  goes on below D, and its verdicts and records come at its *join*: before the search samples
  D, when the search ends, or - once it has drawn for ``JOIN_AFTER`` steps of the search - when
  the queue behind it fills or a round ends (the queue then becomes the next batch). The
  trajectories that end meanwhile queue behind it. D is not sampled while checks wait or draw,
  and the twin's draws reach the check only at the join, so evidence and verdicts are those of
  checks at once, and when the join falls does not depend on the threads' timing; the HF
  samples counted at a confirmation include the other draws of its batch. What waits is the confirmation's effect
  on the search (a confirmed repeat's penalty, its re-runs) and the iteration's record, which
  keeps the sample counts and fidelity of the trajectory's end. A checkpoint holds the queue
  and the batch's entries, not its draws: a resumed search draws them again, with the same
  seeds. With the search in D, or an episodic D, checks run at once.

Episodic fidelities (learner/episodes.py, learner/slots.py): an episodic fidelity holds one
open episode per simulator object, so it has N objects here, and slot j's trajectory is an
episode of object j (each slot has its own ``Episodes``: history, open episodes, reset seed).

* **sync** (at the top of each choice at an episodic d): every running trajectory is brought
  to d as the sequential search brings one at a switch - a new trajectory's episode begins,
  one with steps is replayed in d from its start (``Episodes.retake``), or with
  ``episodic_switch = "end"`` ends there. The slots' replays run at once (a thread per slot:
  each remote call blocks on its Zenoh query) when d's budget covers every step they could
  take, else one after another with the budget checked before each step; either way they are
  learned from in trajectory order. The trajectory that moves the fidelity up is replayed at
  once in ``apply``, as in the sequential search.
* **draw** at an episodic d: each slot's step of its own episode, all at once; a generative d
  keeps the one ``sample_batch`` (and the step joins each slot's history, which a later
  switch into an episodic fidelity replays).
* **finish**: a trajectory's episodes end before it is finished; an episodic D's checks and
  re-runs of its failure then run on its slot's object of D, with its reset seed, and the
  whole-episode tries of a check also on the objects of D no running trajectory holds, at
  once (``EpisodeCheck.spare``, learner/plausibility.py).

The learner's state is a consistent checkpoint only between rounds (``on_boundary``). A search
stopped between rounds (a signal, the wall clock) judges its queued checks for its result after
the last checkpoint, which keeps them queued, so a search resumed from it goes on as one never
stopped. A run is reproducible given its seed and N whatever the threads' timing; N = 1 is the
sequential search, which ``workers = 1`` runs on its own code path.
"""
from __future__ import annotations

import dataclasses
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from mfrl.learner.episodes import Episodes
from mfrl.learner.plausibility import BudgetExhausted, EpisodeCheck, TransitionCheck
from mfrl.learner.results import IterationRecord, Step, scenario_key
from mfrl.learner.slots import run_all
from mfrl.protocol.simulator import State, Transition, sample_many

PER_SLOT = 4  # trajectories begun per slot and round (module doc)
# Steps of the search a background batch draws for before a full queue or a round's end may join it
# (before D is sampled it is joined whatever its age): its draws are a few round trips to D, the
# search's steps below D are quick, and joining sooner mostly waited for the draws (chosen on
# seeds 2000-2003 of the crossing at N = 8 from 50, 150 and 400 steps).
JOIN_AFTER = 400


@dataclass
class Slot:
    """One trajectory of a round; ``run`` is its slot's [m_k, m_u] (the learner's ``runs``)."""

    j: int  # its slot
    run: list[int]
    s: State
    si: int
    steps: list[Step] = field(default_factory=list)
    terminal: bool = False
    met_unknown: bool = False
    a: int = 0  # this step's action
    episodes: Episodes | None = None  # its slot's episodes (episodic fidelities, learner/slots.py)
    stopped: bool = False  # ended at a switch into an episodic fidelity (episodic_switch = "end")

    def ended(self, t_max: int) -> bool:
        return self.terminal or self.stopped or len(self.steps) >= t_max


@dataclass
class Carry:
    """What a round leaves to the next, kept in the search's progress (``SearchProgress.carry``), so a
    checkpoint holds it (module doc, "rounds" and "finish")."""

    begun: int = 0  # trajectories begun in the search
    slots: list[Slot] = field(default_factory=list)  # the trajectories still running, in slot order
    pending: list[tuple] = field(default_factory=list)  # the queue: (slot, trajectory, iteration, counts and fidelity at its end)
    keys: set[tuple] = field(default_factory=set)  # the queue's new failure scenarios
    open: set[tuple] = field(default_factory=set)  # the (state, action) pairs their checks would draw
    batch: list[tuple] = field(default_factory=list)  # the entries whose checks' draws run in the background
    batch_keys: set[tuple] = field(default_factory=set)  # their new failure scenarios
    age: int = 0  # the search's steps since the batch began


@dataclass
class RoundOutcome:
    records: list[IterationRecord]  # one per trajectory finished, in order
    stopped_on: str | None = None  # the budget that cut the round
    error: Exception | None = None  # what stopped it otherwise (the round's records so far stand)


class Rounds:
    """The round logic over one learner (an ``MFRLFalsify``)."""

    def __init__(self, learner: Any, width: int) -> None:
        self.L = learner
        self.width = width
        # queued checks (module doc, "finish"): a generative D, N > 1
        self.defer = width > 1 and not learner.slot_episodes and isinstance(learner.plausibility, TransitionCheck)
        # generative fidelities: the trajectories still running when a round ends go on in the next
        self.carries = width > 1 and not learner.slot_episodes
        self.c = Carry()  # (the search's: ``run``)
        self.job: tuple[Future, TransitionCheck] | None = None  # the background batch's draws and the twin that takes them
        self.executor_checks: ThreadPoolExecutor | None = None
        # episodic fidelities: the slots' episode calls run at once, one thread per slot
        self.executor = (ThreadPoolExecutor(max_workers=width, thread_name_prefix="mfrl-slot")
                         if learner.slot_episodes and width > 1 else None)

    def shutdown(self) -> None:
        for executor in (self.executor, self.executor_checks):
            if executor is not None:
                executor.shutdown(wait=True)
        self.executor = self.executor_checks = None

    @property
    def size(self) -> int:
        """Trajectories per round: ``PER_SLOT`` per slot."""
        return self.width * PER_SLOT

    def run(self, p: Any, s0: State, start: float, n: int | None) -> RoundOutcome:
        """One round from s0 (p: the search's progress, n its iteration limit or None): up to ``size``
        trajectories begun, each in a free slot (module doc, "rounds")."""
        L = self.L
        if p.carry is None:
            p.carry = Carry()
        c = self.c = p.carry
        out = RoundOutcome([])
        t_max = L.settings.t_max
        quota = self.size if n is None else min(self.size, n - c.begun)
        last = n is not None and c.begun + quota >= n  # no trajectory after this round's: it ends with its last
        started = 0
        carried = False

        def begin(j: int) -> Slot:  # the search's next trajectory, in slot j
            nonlocal started
            started += 1
            c.begun += 1
            return self.start(j, s0, c.begun)

        try:
            if c.batch and self.job is None:  # (resumed from a checkpoint: the background batch's draws again)
                self.submit(p)
            slots, c.slots = c.slots, []  # the last round's still running ...
            held = {slot.j for slot in slots}
            for j in range(self.width):  # ... and the free slots' new ones, in slot order
                if j not in held and started < quota:
                    slots.append(begin(j))
            slots.sort(key=lambda slot: slot.j)
            while slots:
                d = self.choose(slots)  # (an episodic d: every trajectory brought there first, ``sync``)
                done = {id(slot) for slot in slots if slot.ended(t_max)}  # ended there (a replay, "end")
                running = [slot for slot in slots if id(slot) not in done]
                if d == L.D - 1:
                    self.record(p, start, out)
                transitions, seeds, cut = self.draw(d, running)
                for slot, t, z in zip(running, transitions, seeds):
                    self.apply(d, slot, t, z)
                drawn = done | {id(slot) for slot in running[: len(transitions)]}
                sampled = [slot for slot in slots if id(slot) in drawn]
                ended = [slot for slot in sampled if slot.ended(t_max)]
                if not self.defer:
                    self.prefetch_checks(p, ended)
                for slot in ended:
                    self.finish(p, slot, start, out)
                    if not self.defer:
                        self.record(p, start, out)
                self.flush(p, start, out)
                if cut is not None:  # the cut trajectories and the unfinished ones are dropped
                    out.stopped_on = cut
                    break
                slots = []
                for slot in sampled:  # a slot whose trajectory ended takes the next one, in slot order
                    if not slot.ended(t_max):
                        slots.append(slot)
                    elif L.spent_budget() is not None:  # (the search's test before a trajectory)
                        continue
                    elif started < quota:
                        slots.append(begin(slot.j))
                    elif self.carries and not last:
                        carried = True  # free until the next round, which the others go on in
                if carried:
                    c.slots = slots
                    self.turn(p, start, out)
                    return out
        except BudgetExhausted as e:
            out.stopped_on = self.spent(e)
        except Exception as e:  # noqa: BLE001 - the search reports it, keeping what was found
            out.error = e
        try:  # the queue's last checks and records (however the round ended: what was found stands)
            self.record(p, start, out)
        except BudgetExhausted as e:
            out.stopped_on = out.stopped_on or self.spent(e)
        except Exception as e:  # noqa: BLE001
            out.error = out.error or e
        return out

    def spent(self, e: BudgetExhausted) -> str:
        """The budget that ``e`` says is spent."""
        return e.budget or self.L.spent_budget() or "hf_budget"

    # -- choose -----------------------------------------------------------------------

    def choose(self, slots: list[Slot]) -> int:
        """Each trajectory's action at the current fidelity (after any move down); that fidelity."""
        L, K = self.L, self.L.K
        t_max = L.settings.t_max
        while True:
            d = L.d
            self.sync(d, slots)
            claims: dict[tuple[int, int], int] = {}
            for slot in slots:
                if slot.ended(t_max):  # (ended at the switch into d)
                    continue
                q = L._q(d)[slot.si]
                a = self.unclaimed(d, slot.si, q, L.choose(q), claims)
                if (d > 0 and L.change_d and slot.run[1] >= L.settings.m_unknown
                        and not K.known_at(d - 1, K.index(L.rho(d, slot.s)), a)):
                    L.Q[d - 1] = L.plan(d - 1)
                    self.switch(d - 1)
                    break  # the whole step is chosen again at d - 1
                slot.a = a
                claims[slot.si, a] = claims.get((slot.si, a), 0) + 1
            else:
                return d

    def unclaimed(self, d: int, si: int, q: Any, a: int, claims: dict[tuple[int, int], int]) -> int:
        """``a``, or if this step's earlier trajectories claimed it, the best unclaimed action by Q_d."""
        if not self.claimed(d, si, a, claims):
            return a
        free = [b for b in range(len(q)) if b != a and not self.claimed(d, si, b, claims)]
        return max(free, key=lambda b: (q[b], -b)) if free else a  # (ties: the lowest index, as greedy)

    def claimed(self, d: int, si: int, a: int, claims: dict[tuple[int, int], int]) -> bool:
        """Will the samples already claimed this step make (si, a), unknown at d, known?"""
        c = claims.get((si, a), 0)
        if c == 0 or self.L.K.known_at(d, si, a):
            return False
        level = self.L.K.levels[d]
        need = level.m_single if level.m_single is not None and not level.mixed[si, a] else level.m
        return int(level.count[si, a]) + c >= need

    # -- draw -------------------------------------------------------------------------

    def draw(self, d: int, slots: list[Slot]) -> tuple[list[Transition], list[int], str | None]:
        """The step's samples of fidelity d in one batch, for the trajectories the budgets allow, in
        order; the budget that cut the rest (None: none)."""
        L = self.L
        seeds: list[int] = []
        cut = None
        for _ in slots:
            try:
                L.check_budget(d)
            except BudgetExhausted as e:
                cut = self.spent(e)
                break
            L.samples[d] += 1  # counted at once: the next one's budget check sees it
            seeds.append(L.search_seeds.next())
        n = len(seeds)
        if n == 0:
            return [], [], cut
        try:
            transitions = self.sample(d, slots[:n], seeds)
        except BaseException:
            L.samples[d] -= n
            raise
        return transitions, seeds, cut

    # -- apply ------------------------------------------------------------------------

    def apply(self, d: int, slot: Slot, t: Transition, z: int) -> None:
        """One trajectory's sample, learned from as ``evaluate_state`` does."""
        L, K = self.L, self.L.K
        L.last_seed = z
        step, sn, terminal, known = L.learn(d, slot.s, slot.si, slot.a, K.known_at(d, slot.si, slot.a), t)
        slot.met_unknown |= not known
        slot.steps.append(step)
        slot.s, slot.si, slot.terminal = step.next_state, sn, terminal
        if L.d != d:  # an earlier trajectory of this step moved the fidelity: m_k, m_u count the new one's
            return
        run = slot.run
        if known:  # m_k: the slot's own known pairs in a row ...
            run[:] = [run[0] + 1, 0]
        else:  # ... while no trajectory meets an unknown pair of d: one resets every slot's m_k
            for r in L.runs:
                r[0] = 0
            run[1] += 1
        s = L.settings
        if d < L.D - 1 and (run[0] >= s.m_known or L.settled[d] >= s.m_known):
            L.settled[d], L.settled_value[d] = 0, None
            L.Q[d + 1] = L.plan(d + 1)
            self.switch(d + 1)
            L.change_d = False
            self.replay_now(d + 1, slot)

    def switch(self, d: int) -> None:
        """Fidelity d for every trajectory: every slot's m_k and m_u start again."""
        self.L._switch(d)
        for run in self.L.runs:
            run[:] = [0, 0]

    # -- finish -----------------------------------------------------------------------

    def prefetch_checks(self, p: Any, ended: list[Slot]) -> None:
        """The draws in D that the checks of the new failure scenarios these trajectories found will
        make, at once (``TransitionCheck.prefetch``: the same draws as the checks one by one)."""
        self.L.plausibility.prefetch(list(self.new_scenarios(p, ended).values()))

    @staticmethod
    def new_scenarios(p: Any, ended: list[Slot]) -> dict[tuple, list[Step]]:
        """The failure scenarios these trajectories found that are not known yet, by key, in order."""
        new: dict[tuple, list[Step]] = {}
        for slot in ended:
            if slot.steps and slot.steps[-1].failure:
                key = scenario_key(slot.steps)
                if key not in p.scenarios:
                    new.setdefault(key, slot.steps)
        return new

    def finish(self, p: Any, slot: Slot, start: float, out: RoundOutcome) -> None:
        """A trajectory that ended: converged / marginal update; its failure check and record queued."""
        L = self.L
        self.release(slot)
        f = L.finish_trajectory(slot.steps, slot.met_unknown)
        i = p.iteration + len(out.records) + self.queued() + 1
        self.c.pending.append((slot, f, i, L.sample_counts(), L.names[L.d]))
        if self.defer:
            self.queue_pairs(p, slot.steps)

    def flush(self, p: Any, start: float, out: RoundOutcome) -> None:
        """After a step, the queue (module doc, "finish"): at D, its checks and records now; below D,
        once its pairs fill a batch of N and no batch younger than ``JOIN_AFTER`` steps draws, its
        checks' draws begin in the background (``close``); with nothing to draw and no batch in the
        background, its records now; else it waits."""
        c = self.c
        c.age += 1
        if not c.pending:
            return
        if self.L.d == self.L.D - 1:
            self.record(p, start, out)
        elif len(c.open) >= self.width and (not c.batch or c.age >= JOIN_AFTER):
            self.close(p, start, out)
        elif not c.open and not c.batch:
            self.record(p, start, out)

    def take(self) -> list[tuple]:
        """The queue's entries, the queue emptied."""
        c = self.c
        pending = c.pending
        c.pending, c.keys, c.open = [], set(), set()
        return pending

    def close(self, p: Any, start: float, out: RoundOutcome) -> None:
        """The queue becomes the background batch: its checks' draws are taken while the search goes on
        below D, its verdicts and records come at its ``join``. The batch before is joined first (one
        at a time)."""
        self.join(p, start, out)
        c = self.c
        c.batch, c.batch_keys, c.age = self.take(), c.keys, 0
        self.submit(p)

    def submit(self, p: Any) -> None:
        """The background batch's draws begun (``TransitionCheck.apart``: into a twin of the check, so
        that nothing the search reads changes before ``join``); none when the budget might cut one of
        its checks (``join`` then judges them as at once)."""
        job = self.L.plausibility.apart(list(self.new_scenarios(p, [slot for slot, *_ in self.c.batch]).values()))
        if job is None:
            return
        twin, draw = job
        if self.executor_checks is None:
            self.executor_checks = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mfrl-checks")
        self.job = (self.executor_checks.submit(draw), twin)

    def join(self, p: Any, start: float, out: RoundOutcome) -> None:
        """The background batch's draws added to the check (waited for), then its verdicts and records,
        in order. Called before D is sampled and before the queue's next checks are judged."""
        c = self.c
        if not c.batch:
            return
        pending, job = c.batch, self.job
        c.batch, c.batch_keys, self.job = [], set(), None
        if job is not None:
            future, twin = job
            try:
                future.result()
            finally:  # (the rounds drawn before an error count, as in a check at once)
                self.L.plausibility.merge(twin)
        self.judge(p, start, out, pending)

    def queued(self) -> int:
        """Trajectories ended whose records wait: in the background batch and in the queue."""
        return len(self.c.pending) + len(self.c.batch)

    def queue_pairs(self, p: Any, steps: list[Step]) -> None:
        """Count the pairs the check of this trajectory's failure scenario would draw, if it is new
        (its evidence cannot change before the queue's checks run: D is not sampled meanwhile)."""
        if not steps or not steps[-1].failure:
            return
        key = scenario_key(steps)
        c = self.c
        if key in p.scenarios or key in c.keys or key in c.batch_keys:
            return
        c.keys.add(key)
        c.open.update((st[i].state, st[i].action) for st, i in self.L.plausibility.open_steps([steps]))

    def record(self, p: Any, start: float, out: RoundOutcome) -> None:
        """The background batch joined, then the queued trajectories' failures checked (their draws at
        once) and their records, in order."""
        self.join(p, start, out)
        if not self.c.pending:
            return
        pending = self.take()
        if self.defer:
            self.prefetch_checks(p, [slot for slot, *_ in pending])
        self.judge(p, start, out, pending)

    def turn(self, p: Any, start: float, out: RoundOutcome) -> None:
        """A round's end with trajectories going on: unless a background batch is younger than
        ``JOIN_AFTER`` steps, the batch joined and the queue's checks, if they draw, the next one, else
        its records now (so that a record waits a bounded while)."""
        if self.c.batch and self.c.age < JOIN_AFTER:
            return
        self.join(p, start, out)
        if self.c.open:
            self.close(p, start, out)
        else:
            self.record(p, start, out)

    def settle(self, p: Any, start: float) -> list[IterationRecord]:
        """A search stopped between rounds (a signal, the wall clock): the queued trajectories' checks
        and records (the trajectories still running are dropped, as a budget cut drops them)."""
        out = RoundOutcome([])
        self.record(p, start, out)
        return out.records

    def judge(self, p: Any, start: float, out: RoundOutcome, pending: list[tuple]) -> None:
        """These queued trajectories' failures checked and their records, in order."""
        L = self.L
        for slot, f, i, samples, fidelity in pending:
            if f.failed:
                p.failed_iterations += 1
                L.record_failure(p, f.steps, i, start)
            rechecked = L.recheck(p, i, start)
            # (the counts of the trajectory's end, not of its check)
            out.records.append(dataclasses.replace(L.iteration_record(p, i, f, rechecked), samples=samples, fidelity=fidelity))

    # -- episodic fidelities (slot objects, learner/slots.py) -------------------------------

    def start(self, j: int, s0: State, i: int) -> Slot:
        """Trajectory i in slot j: where it starts (its reset seed, with episodic fidelities its
        slot's; an episodic fidelity's episode is begun by ``sync``, with the other slots')."""
        L = self.L
        if not L.slot_episodes:
            s = L.trajectory_start(s0, i)
            return Slot(j, L.runs[j], s, L.K.index(s))
        L.use_slot(j)
        episodes = L.episodes
        episodes.finish()
        s = L.trajectory_start(s0, i)
        # (an episodic fidelity: the state is the one its episode begins in; ``sync`` sets it)
        return Slot(j, L.runs[j], s, -1 if episodes.episodic[L.d] else L.K.index(s), episodes=episodes)

    def sync(self, d: int, slots: list[Slot]) -> None:
        """Bring every running trajectory to episodic fidelity d, as the sequential search does at
        a switch (learner/episodes.py): a new trajectory's episode begins, one that has steps is
        replayed in d from its start (or, with ``episodic_switch = "end"``, ends). The slots'
        replays run at once - each on its slot's object - when the budget of d covers every step
        they could take, else one after another with the budget checked before each step as in
        the sequential search; either way they are learned from in trajectory order, the same
        updates in the same order."""
        L = self.L
        if not L.slot_episodes or not L.episodes.episodic[d]:
            return
        t_max = L.settings.t_max
        todo = [slot for slot in slots if not slot.ended(t_max) and slot.episodes.needs_replay(d)]  # type: ignore[union-attr]
        if L.settings.episodic_switch == "end":
            for slot in todo:
                slot.stopped = bool(slot.steps)
            todo = [slot for slot in todo if not slot.stopped]
        if not todo:
            return
        if sum(len(slot.episodes.history) for slot in todo) <= L.budget_left(d):  # type: ignore[union-attr]
            taken = run_all(self.executor, [lambda e=slot.episodes: e.retake(d) for slot in todo])
            for slot, (s, ts) in zip(todo, taken):
                self.adopt(d, slot, s, ts)
        else:
            for slot in todo:
                self.replay_one(d, slot)

    def adopt(self, d: int, slot: Slot, s: State, ts: list[Transition]) -> None:
        """The replay of slot's trajectory in d (its first state s, transitions ts) becomes its steps."""
        steps: list[Step] = []
        terminal = False
        for (a, z), t in zip(slot.episodes.history, ts):  # type: ignore[union-attr]
            step, known = self.L.replayed(d, s, a, z, t)
            steps.append(step)
            slot.met_unknown |= not known
            s, terminal = step.next_state, bool(t.terminal)
        self.land(slot, steps, s, terminal)

    def replay_one(self, d: int, slot: Slot) -> None:
        """Slot's trajectory replayed in d alone, the budget checked before each step (learner/episodes.py)."""
        L = self.L
        steps, s, terminal, unknown = slot.episodes.replay(d, L.replayed, L.check_budget)  # type: ignore[union-attr]
        slot.met_unknown |= unknown
        self.land(slot, steps, s, terminal)

    def land(self, slot: Slot, steps: list[Step], s: State, terminal: bool) -> None:
        slot.steps[:] = steps
        slot.s, slot.si, slot.terminal = tuple(s), self.L.K.index(tuple(s)), terminal

    def replay_now(self, d: int, slot: Slot) -> None:
        """Slot's trajectory moved the fidelity up to d: replayed there at once if d is episodic
        (as the sequential search does, its last step included); the other slots' at the next step."""
        if slot.episodes is None or not slot.episodes.needs_replay(d):
            return
        if self.L.settings.episodic_switch == "end":
            slot.stopped = True  # (it has a step: the one just taken)
            return
        self.replay_one(d, slot)

    def sample(self, d: int, slots: list[Slot], seeds: list[int]) -> list[Transition]:
        """The step's samples of fidelity d: one batch of a generative d; the slots' steps of their
        episodes of an episodic d, at once, each on its slot's object."""
        L = self.L
        if not (L.slot_episodes and L.episodes.episodic[d]):
            transitions = sample_many(L.sims[d], [s.s for s in slots], [s.a for s in slots], seeds)
            for slot, z in zip(slots, seeds):  # (the trajectory's history: what a switch into an episodic d replays)
                if slot.episodes is not None:
                    slot.episodes.history.append((slot.a, z))
            return transitions
        return run_all(self.executor, [lambda slot=slot, z=z: slot.episodes.step(d, slot.s, slot.a, z)  # type: ignore[union-attr]
                                       for slot, z in zip(slots, seeds)])

    def release(self, slot: Slot) -> None:
        """Slot's trajectory ended: its episodes end, and its failure is checked (an episodic D) on
        its slot's object of D, with its reset seed."""
        if slot.episodes is not None:
            slot.episodes.finish()
            L = self.L
            L.use_slot(slot.j)
            check = L.plausibility
            if isinstance(check, EpisodeCheck):  # whole-episode tries at once on the free slots' objects of D
                check.executor = self.executor
                check.spare = [e.sims[-1] for e in L.slot_episodes if e is not slot.episodes and not e.holds(L.D - 1)]
