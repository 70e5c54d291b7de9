"""Trajectories as episodes: how the learner runs on fidelities that can only be reset and stepped.

Algorithm 1 samples each fidelity as a generative model: at a switch from d to d' in
mid-trajectory it simply samples d' from the state it was in. An episodic fidelity
(``info().kind == "episodic"``) cannot be put in a state, so here a trajectory *is* an
episode of the fidelity it is in:

* it begins with ``begin(start_state, reset_seed)`` (``start_state``: the campaign's initial
  state, or None for the simulator's own reset); ``reset_seed`` is the run's, so every episode
  begins alike, or (``reset_seed = "trajectory"`` in the settings) trajectory i's own,
  ``derived_seed(run seed, "reset", i)``: a new scene per trajectory for a simulator that
  draws its scene from the reset seed;
* at a switch to an episodic fidelity in mid-trajectory, the trajectory's actions and
  seeds so far are replayed there from the start, and the trajectory goes on from wherever
  that lands; the replayed steps are samples of that fidelity (counted, and learned from)
  and become the trajectory's steps (``Episodes.replay``). With ``episodic_switch = "end"``
  the trajectory ends at the switch instead;
* a generative fidelity keeps Algorithm 1's behaviour (it samples from the current state),
  so a campaign can mix both kinds;
* a failure found partly in other fidelities is confirmed in an episodic highest fidelity
  by episodes of it (learner/plausibility.py, ``EpisodeCheck``).
"""
from __future__ import annotations

from typing import Callable

from mfrl.learner.results import Step
from mfrl.learner.seeding import derived_seed
from mfrl.protocol.simulator import AnySimulator, State, Transition, end_episode, is_episodic

Learn = Callable[[int, State, int, int, Transition], tuple[Step, bool]]  # (d, s, a, seed, t) -> (step, known)


def reset_state(sim: AnySimulator, z: int) -> State:
    """Where ``sim``'s reset puts a trajectory for seed z: ``reset(z)``, or for an episodic simulator
    the first state of ``begin(None, z)`` (the episode is ended at once)."""
    if is_episodic(sim):
        state = tuple(sim.begin(None, z))  # type: ignore[union-attr]
        end_episode(sim)
        return state
    return tuple(sim.reset(z))  # type: ignore[union-attr]


class Episodes:
    """The current trajectory's actions and seeds, and which episodic fidelity has taken them."""

    def __init__(self, sims: list[AnySimulator], seed: int) -> None:
        self.sims = sims
        self.episodic = [is_episodic(sim) for sim in sims]
        self.seed = seed
        self.reset_seed = derived_seed(seed, "reset")  # the run's; see ``trajectory_reset``
        self.start_state: State | None = None  # where episodes begin (None: the simulator's own reset)
        self.history: list[tuple[int, int]] = []  # (action, seed) of the trajectory so far
        self._taken: list[int | None] = [None] * len(sims)  # steps of history fidelity d's open episode has taken

    @property
    def any(self) -> bool:
        return any(self.episodic)

    def trajectory_reset(self, i: int) -> int:
        """Trajectory i (from 1) begins its episodes with its own reset seed (a scene of its own)."""
        self.reset_seed = derived_seed(self.seed, "reset", i)
        return self.reset_seed

    def start(self, d: int, s0: State) -> State:
        """A new trajectory in fidelity d: its first state (s0 for a generative d)."""
        self.finish()
        return self.begin(d) if self.episodic[d] else s0

    def begin(self, d: int) -> State:
        self._taken[d] = 0
        return tuple(self.sims[d].begin(self.start_state, self.reset_seed))  # type: ignore[union-attr]

    def needs_replay(self, d: int) -> bool:
        """Whether fidelity d is episodic and its episode has not taken the trajectory's steps."""
        return self.episodic[d] and self._taken[d] != len(self.history)

    def step(self, d: int, s: State, a: int, seed: int) -> Transition:
        """One step of the trajectory in fidelity d: a sample from s, or a step of d's episode."""
        if self.episodic[d]:
            if self._taken[d] != len(self.history):
                raise RuntimeError(f"fidelity {d}'s episode is not where the trajectory is (replay it first)")
            t = self.sims[d].step(a, seed)  # type: ignore[union-attr]
            self._taken[d] = len(self.history) + 1
        else:
            t = self.sims[d].sample(s, a, seed)  # type: ignore[union-attr]
        self.history.append((a, seed))
        return t

    def replay(self, d: int, learn: Learn, check: Callable[[int], None] = lambda d: None
               ) -> tuple[list[Step], State, bool, bool]:
        """Begin fidelity d's episode and take the trajectory's actions and seeds again
        (``check(d)`` before each step may refuse it: the learner's HF budget).

        Returns the replayed steps, the state it lands in, whether a replayed step was
        terminal (the trajectory then ends there) and whether one met an unknown pair.
        """
        s = self.begin(d)
        steps: list[Step] = []
        terminal = met_unknown = False
        for i, (a, z) in enumerate(self.history):
            check(d)
            t = self.sims[d].step(a, z)  # type: ignore[union-attr]
            self._taken[d] = i + 1
            step, known = learn(d, s, a, z, t)
            steps.append(step)
            met_unknown |= not known
            s = t.next_state
            if t.terminal:
                terminal = True
                del self.history[i + 1:]
                break
        return steps, s, terminal, met_unknown

    def retake(self, d: int) -> tuple[State, list[Transition]]:
        """``replay``'s samples alone, nothing learned (the concurrent search takes several slots'
        at once and learns from them in order, learner/concurrent.py): begin fidelity d's
        episode and take the trajectory's actions and seeds again, up to a terminal step (the
        history then ends there); the first state and the transitions."""
        s = self.begin(d)
        out: list[Transition] = []
        for i, (a, z) in enumerate(self.history):
            t = self.sims[d].step(a, z)  # type: ignore[union-attr]
            self._taken[d] = i + 1
            out.append(t)
            if t.terminal:
                del self.history[i + 1:]
                break
        return s, out

    def holds(self, d: int) -> bool:
        """Whether fidelity d's object may hold an open episode of this trajectory (not ended since)."""
        return self._taken[d] is not None

    def finish(self) -> None:
        """The trajectory is over: end the open episodes (a service then frees them)."""
        for d, taken in enumerate(self._taken):
            if taken is not None:
                end_episode(self.sims[d])
        self._taken = [None] * len(self.sims)
        self.history = []
