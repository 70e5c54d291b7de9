"""A conformance checker any simulator author can run on their own simulator.

    from mfrl.services.conformance import check_simulator
    report = check_simulator(MySimulator())
    assert report.ok, report

It checks the whole contract the learner relies on (PROTOCOL.md), each check named, so
that ``report.listing()`` (``mfrl-sim check -v``) shows every one with its count:

* the **info**: names, actions, reward bounds, a well-formed ``discretization``;
* a **generative** simulator: ``reset`` gives valid states and is a function of its seed;
  ``sample`` accepts every action from each start, gives valid transitions (the one
  definition of mfrl.protocol.validation: bounds, types, a failure terminal), is a function
  of (state, action, seed) alone (no hidden state carried between calls); the declared
  bounds hold over **many states** - random walks of ``WALK_LENGTH`` steps from every
  start and ``RANDOM_STATES`` states drawn from the declared box - not only near reset; a
  ``deterministic`` claim holds from **many states** (those walks visited); ``sample_batch``
  (every remote service has it) gives what ``sample`` gives; an out-of-range action and an
  invalid state raise ``InvalidRequest``;
* an **episodic** simulator: begin gives a valid state and is a function of its seed; the
  same begin seed and (action, seed) steps give the same episode, even with another
  episode run in between; every transition is valid; a ``deterministic`` claim holds for
  other step seeds; begin in a visited state starts there (or refuses); an out-of-range
  action and an invalid initial state raise ``InvalidRequest``;
* **through the wire** (a remote proxy: ``mfrl-sim check --remote``): malformed requests
  (garbage, an unknown field, another protocol version, a request sent to another
  operation's key) are answered with ``protocol`` errors; for an episodic service the
  episode table - every begin gets an id of its own, ``unknown_episode`` after ``end`` and
  after a terminal step (never ``invalid_request``: crash recovery relies on the code),
  ``end`` says ``was_open`` truly, and beyond its limit a begin is ``too_many_episodes``.

A call that fails in a way the contract does not allow - an exception of the simulator, a
service's handler that gives no reply, a timeout - is a reported problem, and the check
goes on with what does not depend on it.
"""
from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Any, Callable

import msgpack

from mfrl.protocol.errors import InvalidRequest, SimulatorUnavailable
from mfrl.protocol.messages import (BeginReply, BeginRequest, EndReply, EndRequest, ErrorReply, InfoRequest,
                                    StepReply, StepRequest, decode_reply, encode_request)
from mfrl.protocol.simulator import AnySimulator, EpisodicSimulator, Simulator, SimulatorInfo, State, Transition
from mfrl.protocol.validation import begin_problems, state_problems, transition_problems

DETERMINISM_SEEDS = 8  # different seeds tried per (state, action) when info says deterministic
DETERMINISM_STATES = 40  # states a deterministic claim is tried from (spread over what the walks visited)
WALK_LENGTH = 40  # steps of the random walk from every start (generative)
RANDOM_STATES = 200  # states drawn from the declared box and sampled once each (generative)
EPISODE_LENGTH = 30  # planned steps of every checked episode (it ends earlier at a terminal step)
EPISODE_LIMIT_PROBE = 80  # episodes begun at once to see the service's limit (more than the Python default, 64)
MAX_PROBLEMS_PER_CHECK = 5  # problems kept of one check; the count says how many more


@dataclass
class ConformanceReport:
    """What was checked (by name, with counts) and every problem found."""

    simulator: str
    problems: list[str] = field(default_factory=list)
    checks: int = 0
    kinds: dict[str, list[int]] = field(default_factory=dict)  # check name -> [passed, failed]
    skipped: list[str] = field(default_factory=list)  # checks that did not apply here, and why

    @property
    def ok(self) -> bool:
        return not self.problems

    def __str__(self) -> str:
        n = len(self.problems)
        head = f"{self.simulator}: {self.checks} checks, {n} problem{'' if n == 1 else 's'}"
        return "\n".join([head, *("  - " + p for p in self.problems)])

    def listing(self) -> str:
        """Every check by name: how often it held and failed; then what did not apply."""
        lines = [f"{self.simulator}: the checks"]
        for name, (passed, failed) in self.kinds.items():
            lines.append(f"  {'FAIL' if failed else 'ok':4}  {passed:5} passed  {failed:4} failed  {name}")
        lines += [f"  skip  {why}" for why in self.skipped]
        return "\n".join(lines)


class _Checker:
    """One run: the simulator, its info, and the report it fills."""

    def __init__(self, sim: Any, report: ConformanceReport, seed: int) -> None:
        self.sim, self.report, self.rng = sim, report, random.Random(seed)
        self.info: SimulatorInfo = None  # type: ignore[assignment]
        self._per_check: dict[str, int] = {}

    def check(self, name: str, ok: bool, problem: str = "") -> bool:
        """Count one check of kind ``name``; a failed one adds ``problem`` (a few per kind)."""
        counts = self.report.kinds.setdefault(name, [0, 0])
        self.report.checks += 1
        counts[0 if ok else 1] += 1
        if not ok:
            n = self._per_check[name] = self._per_check.get(name, 0) + 1
            if n <= MAX_PROBLEMS_PER_CHECK:
                self.report.problems.append(problem or name)
            elif n == MAX_PROBLEMS_PER_CHECK + 1:
                self.report.problems.append(f"{name}: more problems of this kind (not listed)")
        return ok

    def call(self, name: str, what: str, fn: Callable[[], Any]) -> tuple[bool, Any]:
        """``fn()``; any exception but the contract's is a problem of check ``name`` (then (False, None))."""
        try:
            return True, fn()
        except Exception as e:  # noqa: BLE001 - whatever the simulator or the wire raised is the problem
            self.check(name, False, f"{what} raised {type(e).__name__}: {e}")
            return False, None

    def transition(self, name: str, t: Any, where: str) -> bool:
        problems = transition_problems(self.info, t)
        return self.check(name, not problems, "; ".join(f"{where}: {p}" for p in problems))

    def refused(self, name: str, call: Callable[[], Any], accepted: str, what: str) -> None:
        """``call()`` must raise InvalidRequest (``accepted``: the problem if it returns)."""
        try:
            call()
            self.check(name, False, f"{accepted} (must raise InvalidRequest)")
        except InvalidRequest:
            self.check(name, True)
        except Exception as e:  # noqa: BLE001 - any other exception is the problem reported
            self.check(name, False, f"{what} raised {type(e).__name__}, expected InvalidRequest")


def check_simulator(sim: AnySimulator, *, n_starts: int = 20, seed: int = 0) -> ConformanceReport:
    """Run the conformance checks; collect every problem rather than stop at the first."""
    report = ConformanceReport(simulator=type(sim).__name__)
    c = _Checker(sim, report, seed)
    try:
        info = sim.info()
    except SimulatorUnavailable:  # nothing answered at all (no such service, or unreachable): not a check
        raise
    except Exception as e:  # noqa: BLE001 - a handshake that fails otherwise is the first problem
        c.check("info answers", False, f"info() raised {type(e).__name__}: {e}")
        return report
    if not c.check("info is a SimulatorInfo", isinstance(info, SimulatorInfo),
                             f"info() returned {type(info).__name__}, expected SimulatorInfo"):
        return report
    c.info = info
    report.simulator = f"{info.name}/{info.fidelity}"
    if not _check_info(c, info):
        report.skipped.append("every call that takes an action: info.n_actions is not a positive int")
        return report
    raw = getattr(sim, "raw", None)
    if callable(raw):  # first: the episode table is probed while it is fresh
        _check_wire(c, raw)
    else:
        report.skipped.append("the wire (malformed requests, versions, the episode table): only with --remote")
    if info.episodic:
        if c.check("episodic: begin and step exist", isinstance(sim, EpisodicSimulator),
                   "an episodic simulator must implement begin(initial_state, seed) and step(action, seed)"):
            _check_episodes(c, sim, n_starts, seed)  # type: ignore[arg-type]
    elif c.check("generative: reset and sample exist", isinstance(sim, Simulator),
                 "does not implement info(), reset(seed), sample(state, action, seed)"):
        _check_generative(c, sim, n_starts, seed)  # type: ignore[arg-type]
    return report


# -- info --------------------------------------------------------------------------------------

def _check_info(c: _Checker, info: SimulatorInfo) -> bool:
    """The info's own fields; False if its actions cannot be tried (n_actions is no positive int)."""
    c.check("info: name", bool(info.name) and "/" not in info.name and "*" not in info.name,
            f"info.name {info.name!r} must be non-empty, without '/' or '*'")
    c.check("info: fidelity", bool(info.fidelity) and "/" not in info.fidelity and "*" not in info.fidelity,
            f"info.fidelity {info.fidelity!r} must be non-empty, without '/' or '*'")
    actions = c.check("info: n_actions", type(info.n_actions) is int and info.n_actions >= 1,
                      f"info.n_actions {info.n_actions!r} must be a positive int")
    c.check("info: reward bounds", info.reward_min <= info.reward_max, "info.reward_min exceeds info.reward_max")
    c.check("info: action_names", not info.action_names or len(info.action_names) == info.n_actions,
            "info.action_names must name every action or be empty")
    problem = discretization_problem(info)
    c.check("info: discretization", problem is None, f"info.discretization {info.discretization!r}: {problem}")
    return actions


def discretization_problem(info: SimulatorInfo) -> str | None:
    """What is wrong with ``info.discretization`` (PROTOCOL.md 9.4), or None."""
    d = info.discretization
    if d is None:
        return None
    if not isinstance(d, dict):
        return "must be a map or nil"
    method = d.get("method")
    if method == "function":
        fn = d.get("function")
        ok = isinstance(fn, str) and fn.count(":") == 1 and all(fn.split(":"))
        return None if ok else "a 'function' discretization names its function as 'module:function'"
    if method != "bins":
        return f"method must be 'bins' or 'function', got {method!r}"
    low, high, bins = d.get("low"), d.get("high"), d.get("bins")
    if not all(isinstance(v, list) and v for v in (low, high, bins)) or not len(low) == len(high) == len(bins):
        return "low, high and bins must be lists of the same, non-zero length"
    if len(bins) > info.state_space.dim:
        return f"{len(bins)} binned dimensions for a state of {info.state_space.dim} components"
    for i, (lo, hi, n) in enumerate(zip(low, high, bins)):
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (lo, hi)) or not lo < hi:
            return f"dimension {i}: needs numbers low < high, got [{lo!r}, {hi!r}]"
        if type(n) is not int or n < 1:
            return f"dimension {i}: needs a whole number of bins >= 1, got {n!r}"
    if "names" in d and (not isinstance(d["names"], list) or len(d["names"]) != len(bins)):
        return "names, if given, must name every binned dimension"
    if d.get("out_of_range", "clip") != "clip":
        return f"out_of_range must be 'clip', got {d.get('out_of_range')!r}"
    if len(bins) == info.state_space.dim:  # every component a cell index 0 .. bins-1
        space = info.state_space
        for i, n in enumerate(bins):
            if (space.low[i], space.high[i]) != (0, n - 1):
                return (f"dimension {i} has {n} bins, but the state space declares component {space.names[i]} "
                        f"within [{space.low[i]}, {space.high[i]}], not [0, {n - 1}]")
    return None


# -- generative -------------------------------------------------------------------------------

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


def _check_generative(c: _Checker, sim: Simulator, n_starts: int, seed: int) -> None:
    info = c.info
    starts: list[State] = []
    visited: list[State] = []
    broken = False  # a call failed outside the contract: what depends on sampling is skipped
    for k in range(n_starts):
        z = seed + k
        ok, s = c.call("reset gives a valid state", f"reset({z})", lambda: sim.reset(z))
        if not ok:
            return
        if not c.check("reset gives a valid state", not state_problems(info, s, "state"),
                       f"reset({z}) returned {s!r}, not a valid state"):
            continue
        ok, again = c.call("reset is a function of its seed", f"reset({z}) again", lambda: sim.reset(z))
        if not ok:
            return
        c.check("reset is a function of its seed", again == s, f"reset({z}) is not a function of its seed")
        starts.append(s)
        if not _every_action(c, sim, s, k):
            broken = True
            break
    for k, s in enumerate([] if broken else starts):  # the bounds far from reset, and states to try a claim from
        walked = _walk(c, sim, s, k)
        if walked is None:
            broken = True
            break
        visited += walked
    if not broken and _random_states(c, sim):
        if info.deterministic:
            _claim(c, sim, starts + visited)
        _check_batch(c, sim, starts, seed)
    if not starts:
        return
    s0 = starts[0]
    for bad_action in (-1, info.n_actions):
        c.refused("an out-of-range action is refused", lambda: sim.sample(s0, bad_action, 0),
                  f"sample accepted the out-of-range action {bad_action}", f"out-of-range action {bad_action}")
    bad_state = tuple(h + 1 for h in info.state_space.high)
    c.refused("an invalid state is refused", lambda: sim.sample(bad_state, 0, 0),
              f"sample accepted the invalid state {bad_state}", f"invalid state {bad_state}")


def _every_action(c: _Checker, sim: Simulator, s: State, k: int) -> bool:
    """Every action from start ``s``: valid, the same for the same seed whatever came between."""
    info = c.info
    for a in range(info.n_actions):
        z = 1000 * k + a
        ok, t1 = c.call("sample gives a valid transition", f"sample({s}, {a}, {z})", lambda: sim.sample(s, a, z))
        if not ok:
            return False
        if not c.transition("sample gives a valid transition", t1, f"sample({s}, {a}, {z})"):
            continue
        # repeat after one other call and right away: a generative model keeps no hidden state
        # between calls, so call order and count cannot matter
        other = (a + 1) % info.n_actions
        ok, repeats = c.call("the same seed gives the same transition",
                             f"sample({s}, {other}, {7 + k}) or sample({s}, {a}, {z}) again",
                             lambda: (sim.sample(s, other, 7 + k), sim.sample(s, a, z), sim.sample(s, a, z)))
        if not ok:
            return False
        _, t2, t3 = repeats
        c.check("the same seed gives the same transition", t1 == t2 == t3,
                f"sample({s}, {a}, {z}) gave different transitions for the same seed {z} (once before and "
                f"twice after another call): {t1} / {t2} / {t3}; is all randomness drawn from the seed?")
        if not t1.terminal:
            where = f"sample({t1.next_state}, {a}, {3 + k})"
            ok, t4 = c.call("sample gives a valid transition", where, lambda: sim.sample(t1.next_state, a, 3 + k))
            if not ok:
                return False
            c.transition("sample gives a valid transition", t4, where)
    return True


def _walk(c: _Checker, sim: Simulator, s: State, k: int) -> list[State] | None:
    """A random walk of WALK_LENGTH steps from ``s`` (from ``s`` again after a terminal step);
    every transition checked. The states it went through (None: a call failed)."""
    out, state = [], s
    for i in range(WALK_LENGTH):
        a, z = c.rng.randrange(c.info.n_actions), c.rng.randrange(2**62)
        where = f"sample({state}, {a}, {z}) (step {i} of a random walk from {s})"
        ok, t = c.call("transitions are valid far from reset", where, lambda: sim.sample(state, a, z))
        if not ok:
            return None
        if not c.transition("transitions are valid far from reset", t, where):
            return out
        out.append(state)
        state = s if t.terminal else t.next_state
    return out


def _random_states(c: _Checker, sim: Simulator) -> bool:
    """States drawn from the declared box: each is refused (InvalidRequest) or gives a valid transition."""
    space = c.info.state_space
    for _ in range(RANDOM_STATES):
        s = tuple(c.rng.randint(lo, hi) for lo, hi in zip(space.low, space.high))
        a, z = c.rng.randrange(c.info.n_actions), c.rng.randrange(2**62)
        try:
            t = sim.sample(s, a, z)
        except InvalidRequest:
            c.check("any declared state: refused or a valid transition", True)
            continue
        except Exception as e:  # noqa: BLE001
            c.check("any declared state: refused or a valid transition", False,
                    f"sample({s}, {a}, {z}) of a declared state raised {type(e).__name__}: {e}")
            return False
        c.transition("any declared state: refused or a valid transition", t, f"sample({s}, {a}, {z})")
    return True


def _claim(c: _Checker, sim: Simulator, states: list[State]) -> None:
    """info says deterministic: different seeds give one transition, from states spread over ``states``."""
    distinct = list(dict.fromkeys(states))
    step = max(1, len(distinct) // DETERMINISM_STATES)
    for i, s in enumerate(distinct[::step][:DETERMINISM_STATES]):
        ok, problem = c.call("a deterministic claim holds from many states", f"the samples of the claim from {s}",
                             lambda: determinism_problem(sim, s, i % c.info.n_actions, 1000 + i))
        if not ok or not c.check("a deterministic claim holds from many states", problem is None, problem or ""):
            return  # one counterexample says it; do not repeat it


def _check_batch(c: _Checker, sim: Simulator, starts: list[State], seed: int) -> None:
    """``sample_batch``, if the simulator has it, gives what ``sample`` gives, item by item, in order."""
    batch = getattr(sim, "sample_batch", None)
    if batch is None:
        c.report.skipped.append("sample_batch: this simulator has none (every service has one)")
        return
    info = c.info
    items = [(s, a, 5000 + 97 * i + a) for i, s in enumerate(starts[:8]) for a in range(info.n_actions)]
    if not items:
        return
    name = "sample_batch gives what sample gives"
    ok, got = c.call(name, f"sample_batch of {len(items)} items",
                     lambda: batch([s for s, _, _ in items], [a for _, a, _ in items], [z for _, _, z in items]))
    if not ok or not c.check(name, isinstance(got, list) and len(got) == len(items),
                             f"sample_batch of {len(items)} items returned {type(got).__name__} of length "
                             f"{len(got) if hasattr(got, '__len__') else '?'}"):
        return
    for i, ((s, a, z), t) in enumerate(zip(items, got)):
        if c.transition(name, t, f"sample_batch item {i} ({s}, {a}, {z})"):
            ok, alone = c.call(name, f"sample({s}, {a}, {z})", lambda: sim.sample(s, a, z))
            if not ok:
                return
            c.check(name, t == alone, f"sample_batch item {i} differs from sample({s}, {a}, {z}) with the same seed")
    ok, empty = c.call(name, "sample_batch of no items", lambda: batch([], [], []))
    if ok:
        c.check(name, empty == [], f"sample_batch of no items returned {empty!r}, expected []")


# -- episodic ---------------------------------------------------------------------------------

def _episode_difference(z: int, plan: list[tuple[int, int]], first: list, again: list) -> str:
    """What differs between two runs of one episode (the first step whose transitions differ)."""
    for k, (t1, t2) in enumerate(zip(first, again)):
        if t1 != t2:
            action, seed = plan[k]
            return (f"episode of begin seed {z}: step {k + 1} (action {action}, seed {seed}) gave {t1} then {t2} "
                    "for the same seeds; is all randomness drawn from the seeds?")
    return (f"episode of begin seed {z}: the same (action, seed) steps gave {len(first)} then {len(again)} "
            "transitions; is all randomness drawn from the seeds?")


def _one_episode(c: _Checker, sim: EpisodicSimulator, z: int, plan: list[tuple[int, int]]) -> None:
    """The episode of begin seed ``z`` and ``plan``: valid, reproducible, its claims true."""
    info = c.info
    s0, first = _run_episode(sim, z, plan)
    if not c.check("begin gives a valid state", not begin_problems(info, None, s0),
                   f"begin(None, {z}) returned {s0!r}, not a valid state"):
        return
    if not all([c.transition("every step gives a valid transition", t, f"episode {z} step {i}")
                for i, t in enumerate(first)]):
        return
    _run_episode(sim, z + 7919, plan[::-1])  # another episode in between: none of its state may carry over
    again_s0, again = _run_episode(sim, z, plan)
    c.check("begin is a function of its seed", again_s0 == s0,
            f"begin(None, {z}) is not a function of its seed: {s0} then {again_s0}")
    c.check("the same seeds give the same episode", again == first, _episode_difference(z, plan, first, again))
    if info.deterministic:
        _, other = _run_episode(sim, z, [(a, s + 104729) for a, s in plan])
        c.check("a deterministic claim holds for other step seeds",
                [_outcome(t) for t in other] == [_outcome(t) for t in first],
                f"info says deterministic, but the episode of begin seed {z} differs when its steps take other seeds")
    try:  # an episode may start in a state it reached, or refuse to: nothing else
        started = sim.begin(s0, z)
        c.check("begin in a given state starts there", started == s0,
                f"begin({s0}, {z}) started elsewhere than the initial state it was given: {started}")
    except InvalidRequest:
        c.check("begin in a given state starts there", True)


def _run_episode(sim: EpisodicSimulator, z: int, plan: list[tuple[int, int]],
                 initial_state: State | None = None) -> tuple[Any, list[Transition]]:
    """Begin with seed ``z`` and take the planned (action, seed) steps until a terminal one."""
    s0, out = sim.begin(initial_state, z), []
    for a, seed in plan:
        t = sim.step(a, seed)
        out.append(t)
        if not isinstance(t, Transition) or t.terminal:
            break
    return s0, out


def _check_episodes(c: _Checker, sim: EpisodicSimulator, n_starts: int, seed: int) -> None:
    info = c.info
    for k in range(n_starts):
        z = seed + k
        plan = [(c.rng.randrange(info.n_actions), c.rng.randrange(2**62)) for _ in range(EPISODE_LENGTH)]
        ok, _ = c.call("an episode runs", f"the episodes of begin seed {z}", lambda: _one_episode(c, sim, z, plan))
        if not ok:
            break  # (the same failure again and again says nothing more; the refusals below still apply)
    for bad_action in (-1, info.n_actions):
        ok, _ = c.call("an out-of-range action is refused", f"begin(None, {seed})", lambda: sim.begin(None, seed))
        if ok:
            c.refused("an out-of-range action is refused", lambda: sim.step(bad_action, 0),
                      f"step accepted the out-of-range action {bad_action}", f"out-of-range action {bad_action}")
    bad_state = tuple(h + 1 for h in info.state_space.high)
    c.refused("an invalid initial state is refused", lambda: sim.begin(bad_state, seed),
              f"begin accepted the invalid initial state {bad_state}", f"invalid initial state {bad_state}")
    end = getattr(sim, "end", None)
    if callable(end):
        c.call("end answers", "end()", end)


# -- the wire ---------------------------------------------------------------------------------

Raw = Callable[[str, bytes], "tuple[bool, bytes] | None"]  # (op, request bytes) -> (ok, reply bytes), None: no reply


def _answer(raw: Raw, op: str, payload: bytes) -> Any:
    """The decoded reply to raw bytes (an error reply as an ErrorReply); a str says why there was none."""
    try:
        got = raw(op, payload)
    except Exception as e:  # noqa: BLE001 - whatever the wire or a handler raised is the answer reported
        return f"{type(e).__name__}: {e}"
    if got is None:
        return "no reply (its handler gave none)"
    try:
        return decode_reply(got[1])
    except Exception as e:  # noqa: BLE001
        return f"an undecodable reply ({e})"


def _code(answer: Any) -> str:
    return answer.code if isinstance(answer, ErrorReply) else (
        answer if isinstance(answer, str) else f"a {type(answer).__name__}")


def _check_wire(c: _Checker, raw: Raw) -> None:
    """Malformed requests, versions; the episode table of an episodic service."""
    good = msgpack.unpackb(encode_request(InfoRequest()))
    malformed = {
        "garbage bytes": b"\xc1\x00garbage",
        "an unknown field": msgpack.packb({**good, "no_such_field": 1}),
        "another protocol version (v=2)": msgpack.packb({**good, "v": 2}),
        "no protocol version": msgpack.packb({k: v for k, v in good.items() if k != "v"}),
        "a request of another type on this key": encode_request(EndRequest(episode="x"))
        if not c.info.episodic else msgpack.packb({"type": "reset", "seed": 1, "v": 1}),
    }
    for what, payload in malformed.items():
        answer = _answer(raw, "info", payload)
        c.check("a malformed request is a protocol error", _code(answer) == "protocol",
                f"info with {what} was answered with {_code(answer)}, expected an error of code protocol")
    if c.info.episodic:
        _check_episode_table(c, raw)


def _begin(raw: Raw, seed: int) -> Any:
    return _answer(raw, "begin", encode_request(BeginRequest(seed=seed)))


def _step(raw: Raw, eid: str, action: int, seed: int) -> Any:
    return _answer(raw, "step", encode_request(StepRequest(episode=eid, action=action, seed=seed)))


def _end(raw: Raw, eid: str) -> Any:
    return _answer(raw, "end", encode_request(EndRequest(episode=eid)))


def _check_episode_table(c: _Checker, raw: Raw) -> None:
    info = c.info
    ids: list[str] = []
    for k in range(3):
        answer = _begin(raw, 100 + k)
        if not c.check("begin answers with an episode", isinstance(answer, BeginReply),
                       f"begin answered {_code(answer)}"):
            return
        ids.append(answer.episode)
    c.check("every begin gets an episode id of its own", len(set(ids)) == len(ids),
            f"three begins got the episode ids {ids}: an id must never be reused (a client holding an old id "
            "would step someone else's episode)")
    first, second, third = ids
    was = _end(raw, first)
    c.check("end of an open episode says was_open: true", isinstance(was, EndReply) and was.was_open,
            f"end of an open episode answered {was!r}")
    was = _end(raw, first)
    c.check("end of an ended episode says was_open: false", isinstance(was, EndReply) and not was.was_open,
            f"end of an episode already ended answered {was!r} (was_open must be false)")
    was = _end(raw, "never-begun-" + "0" * 20)
    c.check("end of an episode never begun says was_open: false", isinstance(was, EndReply) and not was.was_open,
            f"end of an episode never begun answered {was!r}")
    answer = _step(raw, first, 0, 1)
    c.check("a step after end is unknown_episode", _code(answer) == "unknown_episode",
            f"a step of an ended episode was answered with {_code(answer)}, expected unknown_episode (a client "
            "recovers a lost episode on that code alone)")
    # a terminal step closes the episode: step until one (a few tries with random actions)
    for attempt in range(20):
        eid = second if attempt == 0 else getattr(_begin(raw, 200 + attempt), "episode", None)
        if eid is None:
            break
        for i in range(500):
            answer = _step(raw, eid, c.rng.randrange(info.n_actions), c.rng.randrange(2**62))
            if not isinstance(answer, StepReply):
                c.check("a step of an open episode answers", False, f"a step of an open episode answered "
                                                                   f"{_code(answer)}")
                return
            if answer.terminal:
                after = _step(raw, eid, 0, 1)
                c.check("a step after a terminal step is unknown_episode", _code(after) == "unknown_episode",
                        "a terminal step left the episode open: the next step was answered with "
                        f"{_code(after)}, expected unknown_episode")
                break
        else:
            _end(raw, eid)
            continue
        break
    else:
        c.report.skipped.append("a step after a terminal step: no episode ended within 500 random steps")
    _end(raw, third)
    opened, refused, other = [], 0, []
    for k in range(EPISODE_LIMIT_PROBE):
        answer = _begin(raw, 300 + k)
        if isinstance(answer, BeginReply):
            opened.append(answer.episode)
        elif _code(answer) == "too_many_episodes":
            refused += 1
        else:
            other.append(_code(answer))
    c.check("beyond its limit a begin is too_many_episodes", not other,
            f"of {EPISODE_LIMIT_PROBE} episodes begun at once, {len(other)} were answered with "
            f"{sorted(set(other))} (expected a begin_reply or too_many_episodes)")
    c.check("episodes begun at once have ids of their own", len(set(opened)) == len(opened),
            f"{len(opened)} episodes begun at once got {len(set(opened))} distinct ids")
    for eid in opened:
        _end(raw, eid)
    if refused:
        again = _begin(raw, 999)
        c.check("an ended episode frees its place", isinstance(again, BeginReply),
                f"after ending every episode, a begin was answered with {_code(again)}")
        if isinstance(again, BeginReply):
            _end(raw, again.episode)
