"""A conformance checker any simulator author can run on their own simulator.

    from mfrl.services.conformance import check_simulator
    report = check_simulator(MySimulator())
    assert report.ok, report

It checks what the learner relies on: a well-formed ``info``; ``reset`` returns valid
states and is a function of its seed; ``sample`` called after ``reset`` accepts every
action in range, returns valid transitions, is a function of (state, action, seed) alone
(no hidden state carried between calls, so calls may come in any order); rejects an
out-of-range action and an invalid state with ``InvalidRequest``; a failure is terminal;
rewards lie within the announced bounds; ``sample_batch`` (if there is one: every remote
service has it) gives, item by item, what ``sample`` gives; and a simulator whose ``info`` says
``deterministic`` gives the same transition for different seeds (``DETERMINISM_SEEDS`` seeds
per pair, on every start and its successors) - a false claim would make the learner trust
a single sample.

An episodic simulator (``info().kind == "episodic"``) is checked through episodes: begin
gives a valid state and is a function of its seed; the same begin seed and the same
(action, seed) steps give the same episode, even with another episode run in between;
every transition is valid; an out-of-range action and an invalid initial state raise
``InvalidRequest``. What a valid transition is comes from mfrl.protocol.validation, the
same definition the learner applies to every reply.
"""
from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Any, Callable

from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.simulator import AnySimulator, EpisodicSimulator, Simulator, SimulatorInfo, State, Transition
from mfrl.protocol.validation import transition_problems

DETERMINISM_SEEDS = 8  # different seeds tried per (state, action) when info says deterministic


@dataclass
class ConformanceReport:
    simulator: str
    problems: list[str] = field(default_factory=list)
    checks: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    def __str__(self) -> str:
        head = f"{self.simulator}: {self.checks} checks, {len(self.problems)} problems"
        return "\n".join([head, *("  - " + p for p in self.problems)])


def _transition_problems(info: SimulatorInfo, t: object, where: str) -> list[str]:
    return [f"{where}: {p}" for p in transition_problems(info, t)]


def _outcome(t: Transition) -> tuple:
    """What a deterministic simulator must repeat for any seed (info aside)."""
    return (t.next_state, t.reward, t.terminal, t.failure)


def determinism_problem(sim: Simulator, s: State, a: int, seed: int) -> str | None:
    """A description of two seeds giving (s, a) different transitions, or None."""
    first = _outcome(sim.sample(s, a, seed))
    for k in range(1, DETERMINISM_SEEDS):
        z = seed + 7919 * k
        other = _outcome(sim.sample(s, a, z))
        if other != first:
            return (f"info says deterministic, but sample({s}, {a}, seed) differs between seeds {seed} and {z}: "
                    f"{first} vs {other}")
    return None


def check_simulator(sim: AnySimulator, *, n_starts: int = 20, seed: int = 0) -> ConformanceReport:
    """Run the conformance checks; collect every problem rather than stop at the first."""
    report = ConformanceReport(simulator=type(sim).__name__)
    p = report.problems

    def check(cond: bool, msg: str) -> bool:
        report.checks += 1
        if not cond:
            p.append(msg)
        return cond

    info = sim.info()
    if not check(isinstance(info, SimulatorInfo), f"info() returned {type(info).__name__}, expected SimulatorInfo"):
        return report
    report.simulator = f"{info.name}/{info.fidelity}"
    check(bool(info.name) and "/" not in info.name and "*" not in info.name, f"info.name {info.name!r} must be non-empty, without '/' or '*'")
    check(bool(info.fidelity) and "/" not in info.fidelity and "*" not in info.fidelity, f"info.fidelity {info.fidelity!r} must be non-empty, without '/' or '*'")
    check(type(info.n_actions) is int and info.n_actions >= 1, f"info.n_actions {info.n_actions!r} must be a positive int")
    check(info.reward_min <= info.reward_max, "info.reward_min exceeds info.reward_max")
    check(not info.action_names or len(info.action_names) == info.n_actions, "info.action_names must name every action or be empty")
    if info.episodic:
        if check(isinstance(sim, EpisodicSimulator), "an episodic simulator must implement begin(initial_state, "
                                                     "seed) and step(action, seed)"):
            _check_episodes(sim, info, check, p, n_starts, seed)  # type: ignore[arg-type]
        return report
    if not check(isinstance(sim, Simulator), "does not implement info(), reset(seed), sample(state, action, seed)"):
        return report

    determinism_failed = False
    for k in range(n_starts):
        z = seed + k
        s = sim.reset(z)
        if not check(info.state_space.contains(s), f"reset({z}) returned {s!r}, not a valid state"):
            continue
        check(sim.reset(z) == s, f"reset({z}) is not a function of its seed")
        for a in range(info.n_actions):
            t1 = sim.sample(s, a, 1000 * k + a)
            problems = _transition_problems(info, t1, f"sample({s}, {a}, {1000 * k + a})")
            report.checks += 1
            p.extend(problems)
            if problems:
                continue
            # repeat after one other call and right away: a generative model keeps no
            # hidden state between calls, so call order and count cannot matter
            sim.sample(s, (a + 1) % info.n_actions, 7 + k)
            t2 = sim.sample(s, a, 1000 * k + a)
            t3 = sim.sample(s, a, 1000 * k + a)
            check(t1 == t2 == t3, f"sample({s}, {a}, seed) gave different transitions for the same seed")
            if not t1.terminal:
                t3 = sim.sample(t1.next_state, a, 3 + k)
                p.extend(_transition_problems(info, t3, f"sample({t1.next_state}, {a}, 3)"))
            if info.deterministic and not determinism_failed:
                for state in (s, *(() if t1.terminal else (t1.next_state,))):
                    problem = determinism_problem(sim, state, a, 1000 * k + a)
                    if not check(problem is None, problem or ""):
                        determinism_failed = True  # one counterexample says it; do not repeat it
                        break

    _check_batch(sim, info, seed, n_starts, check, p)

    s0 = sim.reset(seed)
    for bad_action in (-1, info.n_actions):
        _refused(check, lambda: sim.sample(s0, bad_action, 0), f"sample accepted the out-of-range action {bad_action}",
                 f"out-of-range action {bad_action}")
    bad_state = tuple(h + 1 for h in info.state_space.high)
    _refused(check, lambda: sim.sample(bad_state, 0, 0), f"sample accepted the invalid state {bad_state}",
             f"invalid state {bad_state}")
    return report


def _refused(check: Callable[[bool, str], bool], call: Callable[[], Any], accepted: str, what: str) -> None:
    """Check that ``call()`` raises InvalidRequest (any other outcome is the problem reported)."""
    try:
        call()
        check(False, f"{accepted} (must raise InvalidRequest)")
    except InvalidRequest:
        check(True, "")
    except Exception as e:  # noqa: BLE001 - any other exception is the problem reported
        check(False, f"{what} raised {type(e).__name__}, expected InvalidRequest")


def _run_episode(sim: EpisodicSimulator, z: int, plan: list[tuple[int, int]]) -> tuple[Any, list[Transition]]:
    """Begin with seed ``z`` and take the planned (action, seed) steps until a terminal one."""
    s0, out = sim.begin(None, z), []
    for a, seed in plan:
        t = sim.step(a, seed)
        out.append(t)
        if not isinstance(t, Transition) or t.terminal:
            break
    return s0, out


def _check_episodes(sim: EpisodicSimulator, info: SimulatorInfo, check: Callable[[bool, str], bool],
                    p: list[str], n_starts: int, seed: int, length: int = 30) -> None:
    rng = random.Random(seed)
    for k in range(n_starts):
        z = seed + k
        plan = [(rng.randrange(info.n_actions), rng.randrange(2**62)) for _ in range(length)]
        s0, first = _run_episode(sim, z, plan)
        if not check(info.state_space.contains(s0), f"begin(None, {z}) returned {s0!r}, not a valid state"):
            continue
        problems = [q for i, t in enumerate(first) for q in _transition_problems(info, t, f"episode {z} step {i}")]
        p.extend(problems)
        if problems:
            continue
        _run_episode(sim, z + 7919, plan[::-1])  # another episode in between: none of its state may carry over
        again_s0, again = _run_episode(sim, z, plan)
        check(again_s0 == s0, f"begin(None, {z}) is not a function of its seed: {s0} then {again_s0}")
        check(again == first, f"episode of begin seed {z}: the same (action, seed) steps gave different transitions")
        try:  # an episode may start in a state it reached, or refuse to: nothing else
            check(sim.begin(s0, z) == s0, f"begin({s0}, {z}) started elsewhere than the initial state it was given")
        except InvalidRequest:
            check(True, "")
    for bad_action in (-1, info.n_actions):
        sim.begin(None, seed)
        _refused(check, lambda: sim.step(bad_action, 0), f"step accepted the out-of-range action {bad_action}",
                 f"out-of-range action {bad_action}")
    bad_state = tuple(h + 1 for h in info.state_space.high)
    _refused(check, lambda: sim.begin(bad_state, seed), f"begin accepted the invalid initial state {bad_state}",
             f"invalid initial state {bad_state}")
    end = getattr(sim, "end", None)
    if callable(end):
        end()
def _check_batch(sim: Simulator, info: SimulatorInfo, seed: int, n_starts: int,
                 check: Callable[[bool, str], bool], p: list[str]) -> None:
    """``sample_batch``, if the simulator has it, gives what ``sample`` gives, item by item, in order."""
    batch = getattr(sim, "sample_batch", None)
    if batch is None:
        return
    states = [sim.reset(seed + k) for k in range(min(n_starts, 8))]
    states = [s for s in states if info.state_space.contains(s)]
    items = [(s, a, 5000 + 97 * i + a) for i, s in enumerate(states) for a in range(info.n_actions)]
    if not items:
        return
    try:
        got = batch([s for s, _, _ in items], [a for _, a, _ in items], [z for _, _, z in items])
    except Exception as e:  # noqa: BLE001 - any exception is the problem reported
        check(False, f"sample_batch of {len(items)} items raised {type(e).__name__}: {e}")
        return
    if not check(isinstance(got, list) and len(got) == len(items),
                 f"sample_batch of {len(items)} items returned {type(got).__name__} of length "
                 f"{len(got) if hasattr(got, '__len__') else '?'}"):
        return
    for i, ((s, a, z), t) in enumerate(zip(items, got)):
        problems = _transition_problems(info, t, f"sample_batch item {i} ({s}, {a}, {z})")
        report_ok = check(not problems, "; ".join(problems))
        if report_ok:
            check(t == sim.sample(s, a, z), f"sample_batch item {i} differs from sample({s}, {a}, {z}) with the same seed")
    try:
        empty = batch([], [], [])
        check(empty == [], f"sample_batch of no items returned {empty!r}, expected []")
    except Exception as e:  # noqa: BLE001
        check(False, f"sample_batch of no items raised {type(e).__name__}: {e}")
