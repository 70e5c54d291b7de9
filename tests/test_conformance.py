"""The conformance checker flags every broken variant of a service, and lists what it checked.

Two halves. In this process: simulators (and a Python service's wire, through its
``handle``) broken one way each - fast, so the mutation run can use them. Across the wire:
the outside episodic and generative service (tests/foreign_sim/foreign_sim.py) started as a
real process with one ``--fault`` each, checked as ``mfrl-sim check --remote`` checks it.
"""
from __future__ import annotations

import subprocess

import msgpack
import pytest
from procs import REPO, mfrl_sim_command

from mfrl.protocol.client import RemoteSimulator
from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.messages import EndReply, EndRequest, ErrorReply, InfoRequest, decode_request, encode_reply, encode_request
from mfrl.protocol.server import EpisodeTable, SimulatorService
from mfrl.protocol.simulator import SimulatorInfo, StateSpace, Transition
from mfrl.services.conformance import check_simulator, discretization_problem
from mfrl.services.episodic import EpisodicView
from mfrl.services.gridworld import GridWorld


def problems_of(report) -> str:
    return "\n".join(report.problems)


# -- generative, in this process -----------------------------------------------------------------

class Corridor:
    """The foreign service's corridor as a Python simulator; ``slip_beyond``: fidelity high slips
    only in cells beyond it; ``fixed_start``: reset is always cell 2; ``high``: the declared bound."""

    def __init__(self, *, slip_beyond: int = 0, fixed_start: bool = False, high: int = 8,
                 deterministic: bool = False, discretization=None) -> None:
        self.slip_beyond, self.fixed_start = slip_beyond, fixed_start
        self._info = SimulatorInfo("corridor", "high", StateSpace(("cell",), (0,), (high,)), 3, -10.0, 10.0,
                                   deterministic=deterministic, discretization=discretization)

    def info(self):
        return self._info

    def reset(self, seed):
        return (2,) if self.fixed_start else (2 + seed % 3,)

    def sample(self, state, action, seed):
        if len(state) != 1 or not 0 <= state[0] <= 8 or action not in (0, 1, 2):
            raise InvalidRequest(f"corridor: {state}, {action}")
        cell = state[0]
        if cell in (0, 8):
            return Transition((cell,), 10.0 if cell == 0 else -10.0, True, cell == 0)
        slipped = cell > self.slip_beyond and (seed * 2654435761) % 10 < 3
        nxt = max(0, min(8, cell + (0 if slipped else 1) - action))
        return Transition((nxt,), 10.0 if nxt == 0 else -10.0 if nxt == 8 else -1.0, nxt in (0, 8), nxt == 0)


def test_the_reference_corridor_passes_and_the_listing_names_every_check():
    report = check_simulator(Corridor())
    assert report.ok, report
    listing = report.listing()
    for name in ("sample gives a valid transition", "transitions are valid far from reset",
                 "any declared state: refused or a valid transition", "reset is a function of its seed",
                 "an out-of-range action is refused", "info: discretization"):
        assert name in listing, name
    assert sum(p + f for p, f in report.kinds.values()) == report.checks
    assert "skip  the wire" in listing  # a local simulator has no wire


def test_a_false_deterministic_claim_from_a_fixed_start_is_flagged():
    """Deterministic at its start and one step after (cells 2, 3): only a check from farther away sees it."""
    report = check_simulator(Corridor(slip_beyond=3, fixed_start=True, deterministic=True))
    assert not report.ok and "info says deterministic" in problems_of(report)
    assert check_simulator(Corridor(slip_beyond=9, fixed_start=True, deterministic=True)).ok  # true: never slips


def test_cells_outside_the_declared_bounds_far_from_reset_are_flagged():
    report = check_simulator(Corridor(high=5))  # starts 2..4, one step after at most 5: only a walk reaches 6
    assert not report.ok and "is outside [0, 5]" in problems_of(report)
    assert report.kinds["transitions are valid far from reset"][1] > 0


@pytest.mark.parametrize("declaration,why", [
    ({"method": "bins", "low": [0.0], "high": [0.0], "bins": [0]}, "low < high"),
    ({"method": "bins", "low": [0.0], "high": [1.0], "bins": [0]}, "bins >= 1"),
    ({"method": "bins", "low": [0.0], "high": [1.0]}, "same, non-zero length"),
    ({"method": "bins", "low": [0.0], "high": [1.0], "bins": [4]}, "not [0, 3]"),
    ({"method": "bins", "low": [0.0, 0.0], "high": [1.0, 1.0], "bins": [9, 2]}, "2 binned dimensions"),
    ({"method": "bins", "low": [0.0], "high": [1.0], "bins": [9], "out_of_range": "wrap"}, "must be 'clip'"),
    ({"method": "bins", "low": [0.0], "high": [1.0], "bins": [9], "names": []}, "name every binned"),
    ({"method": "magic"}, "'bins' or 'function'"),
    ({"method": "function", "function": "nocolon"}, "module:function"),
    ("bins", "must be a map"),
])
def test_a_malformed_discretization_is_flagged(declaration, why):
    sim = Corridor(discretization=declaration)
    assert why in (discretization_problem(sim.info()) or "")
    report = check_simulator(sim, n_starts=2)
    assert any("info.discretization" in p and why in p for p in report.problems), report


def test_well_formed_discretizations_pass():
    for ok in ({"method": "bins", "low": [0.0], "high": [1.0], "bins": [9], "out_of_range": "clip", "names": ["x"]},
               {"method": "function", "function": "pkg.mod:cells"}, None):
        assert discretization_problem(Corridor(discretization=ok).info()) is None, ok


def test_an_exception_of_the_simulator_is_a_reported_problem_not_a_crash():
    class Raises(Corridor):
        def sample(self, state, action, seed):
            if state[0] == 3:
                raise ZeroDivisionError("boom")
            return super().sample(state, action, seed)

    report = check_simulator(Raises())
    assert not report.ok and "raised ZeroDivisionError: boom" in problems_of(report)


# -- episodic and the wire, in this process --------------------------------------------------------

class Wired:
    """A simulator checked through a Python service's request handling (``raw``), as a remote proxy
    is; ``faults`` break the wire the way the foreign service's --fault options do."""

    def __init__(self, sim, *faults: str, table: EpisodeTable | None = None) -> None:
        self.sim, self.faults = sim, set(faults)
        self.service = SimulatorService(sim, name="corridor", fidelity="high", instance="w", episodes=table)
        self.closed: set[str] = set()  # episodes a terminal step closed ("terminal-stays-open")

    def __getattr__(self, name):
        return getattr(self.sim, name)

    def raw(self, op, payload):
        raw = msgpack.unpackb(payload) if payload[:1] != b"\xc1" else None
        if isinstance(raw, dict):
            if "accept-unknown-fields" in self.faults:
                raw.pop("no_such_field", None)
            if "any-version" in self.faults:
                raw["v"] = 1
            payload = msgpack.packb(raw)
        ok, data = self.service.handle(op, payload)
        reply = msgpack.unpackb(data)
        if "terminal-stays-open" in self.faults and op == "step":
            episode = decode_request(payload).episode
            if ok and reply["terminal"]:
                self.closed.add(episode)
            elif not ok and episode in self.closed:  # as if the terminal step had left it open
                return True, msgpack.packb({"type": "step_reply", "v": 1, "next_state": [1], "reward": -1.0,
                                            "terminal": False, "failure": False})
        if "wrong-unknown-code" in self.faults and not ok and reply["code"] == "unknown_episode":
            reply["code"] = "invalid_request"
        if "end-always-open" in self.faults and ok and reply["type"] == "end_reply":
            reply["was_open"] = True
        return ok, msgpack.packb(reply)


def episodic_corridor(**kw) -> EpisodicView:
    return EpisodicView(Corridor(**kw))


@pytest.mark.parametrize("faults,table,expected", [
    ((), None, None),
    ((), EpisodeTable(new_id=lambda: "the-episode"), "an id must never be reused"),
    (("wrong-unknown-code",), None, "answered with invalid_request, expected unknown_episode"),
    (("terminal-stays-open",), None, "a terminal step left the episode open"),
    (("end-always-open",), None, "was_open must be false"),
    (("accept-unknown-fields",), None, "info with an unknown field was answered with a InfoReply"),
    (("any-version",), None, "info with another protocol version (v=2) was answered with a InfoReply"),
    ((), EpisodeTable(max_episodes=8), None),  # a limit, and too_many_episodes beyond it: fine
])
def test_the_wire_and_the_episode_table_of_an_episodic_service(faults, table, expected):
    report = check_simulator(Wired(episodic_corridor(), *faults, table=table), n_starts=4)
    if expected is None:
        assert report.ok, report
        assert report.kinds["a malformed request is a protocol error"] == [5, 0]
        assert "a step after a terminal step is unknown_episode" in report.kinds
    else:
        assert expected in problems_of(report), report


def test_a_false_deterministic_claim_of_an_episodic_simulator_is_flagged():
    report = check_simulator(episodic_corridor(deterministic=True), n_starts=6)
    assert "info says deterministic, but the episode of begin seed" in problems_of(report)
    assert check_simulator(episodic_corridor(slip_beyond=9, deterministic=True), n_starts=6).ok


def test_an_episodic_simulator_whose_steps_raise_is_reported_and_the_check_goes_on():
    class Breaks(EpisodicView):
        def step(self, action, seed):
            raise RuntimeError("the stack fell over")

    report = check_simulator(Breaks(Corridor()), n_starts=3)
    assert "raised RuntimeError: the stack fell over" in problems_of(report)
    assert "an invalid initial state is refused" in report.kinds  # later checks still ran


def test_the_gridworld_passes_served_and_checked_through_its_wire():
    assert check_simulator(Wired(EpisodicView(GridWorld("high"))), n_starts=3).ok
    generative = Wired(GridWorld("high"))
    report = check_simulator(generative, n_starts=3)
    assert report.ok and report.kinds["a malformed request is a protocol error"] == [5, 0], report


# -- across the wire: the outside service as a process, one fault each --------------------------------

def check_foreign_across_the_wire(start_foreign_sim, zenoh_session, *args: str):
    service = start_foreign_sim(*args)
    session = zenoh_session(service.endpoint)
    fidelity = "low" if "low" in args else "high"
    return check_simulator(RemoteSimulator(session, "corridor", fidelity, wait=10))


EPISODIC_FAULTS = [
    (["--fault", "same-episode-id"], "an id must never be reused"),
    (["--fault", "wrong-unknown-code"], "expected unknown_episode"),
    (["--fault", "terminal-stays-open"], "a terminal step left the episode open"),
    (["--fault", "claim-deterministic"], "info says deterministic"),
    (["--declared-high", "5"], "is outside [0, 5]"),
    (["--fault", "accept-unknown-fields"], "info with an unknown field was answered with a InfoReply"),
    (["--fault", "any-version"], "info with another protocol version (v=2) was answered with a InfoReply"),
    (["--fault", "bad-discretization"], "info.discretization"),
    (["--fault", "end-always-open"], "was_open must be false"),
]


@pytest.mark.slow
@pytest.mark.parametrize("fault,expected", EPISODIC_FAULTS, ids=[" ".join(f) for f, _ in EPISODIC_FAULTS])
def test_each_broken_variant_of_the_outside_episodic_service_is_flagged_across_the_wire(
        start_foreign_sim, zenoh_session, fault, expected):
    report = check_foreign_across_the_wire(start_foreign_sim, zenoh_session, "--episodic", *fault)
    assert not report.ok and expected in problems_of(report), report


def test_the_outside_service_unbroken_passes_every_check_across_the_wire(start_foreign_sim, zenoh_session):
    for kind in ((), ("--episodic",)):
        report = check_foreign_across_the_wire(start_foreign_sim, zenoh_session, *kind)
        assert report.ok, report
        assert report.kinds["a malformed request is a protocol error"] == [5, 0]


def test_a_false_claim_from_a_fixed_start_of_a_generative_service_is_flagged_across_the_wire(
        start_foreign_sim, zenoh_session):
    report = check_foreign_across_the_wire(start_foreign_sim, zenoh_session, "--fault", "claim-deterministic",
                                           "--fault", "fixed-start", "--slip-beyond", "3")
    assert "info says deterministic" in problems_of(report), report


@pytest.mark.slow
def test_a_handler_that_gives_no_reply_is_a_reported_problem_across_the_wire(start_foreign_sim, zenoh_session, repo):
    service = start_foreign_sim("--silent", "sample")
    p = subprocess.run([*mfrl_sim_command(), "check", "--remote", "corridor/high", "--connect", service.endpoint, "-v",
                        "--timeout", "10"], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert p.returncode == 1, p  # a problem of the service, not "nothing answered" (3)
    assert "gave no reply to 'sample'" in p.stdout and "SimulatorSilent" in p.stdout, p.stdout
    assert "the checks" in p.stdout and "passed" in p.stdout and "a malformed request is a protocol error" in p.stdout


class Unseeded(Corridor):
    """Draws its slip from a generator of its own, not from the seed."""

    def __init__(self) -> None:
        super().__init__()
        import random
        self.own = random.Random(0)

    def sample(self, state, action, seed):
        t = super().sample(state, action, seed)
        if self.own.random() < 0.5 and not t.terminal:
            return Transition(state, t.reward, t.terminal, t.failure, t.info)
        return t


def test_randomness_not_from_the_seed_is_named_with_the_seed_and_the_transitions() -> None:
    report = check_simulator(Unseeded(), seed=0)
    text = problems_of(report)
    assert "gave different transitions for the same seed" in text and "is all randomness drawn from the seed" in text
    line = next(p for p in report.problems if "for the same seed" in p)
    assert "seed)" not in line and " / " in line  # the seed's value and the transitions, not the word 'seed'


def test_one_problem_is_one_problem_in_the_report() -> None:
    report = check_simulator(Corridor(deterministic=True, slip_beyond=0), seed=0)
    head = str(report).splitlines()[0]
    n = len(report.problems)
    assert head.endswith(f"{n} problem" + ("" if n == 1 else "s"))
    report.problems[:] = report.problems[:1]
    assert str(report).splitlines()[0].endswith(", 1 problem")


# -- the info handshake, the listing's counts, the report's bookkeeping ------------------------------

class WithInfo(Corridor):
    """The corridor announcing an info with ``changes``."""

    def __init__(self, **changes) -> None:
        import dataclasses

        super().__init__()
        self._info = dataclasses.replace(self._info, **changes)


@pytest.mark.parametrize("changes,problem,kind", [
    ({"name": ""}, "info.name '' must be non-empty, without '/' or '*'", "info: name"),
    ({"name": "cor/ridor"}, "info.name 'cor/ridor' must be non-empty", "info: name"),
    ({"name": "cor*"}, "info.name 'cor*' must be non-empty", "info: name"),
    ({"fidelity": ""}, "info.fidelity '' must be non-empty, without '/' or '*'", "info: fidelity"),
    ({"fidelity": "hi/gh"}, "info.fidelity 'hi/gh' must be non-empty", "info: fidelity"),
    ({"fidelity": "hi*"}, "info.fidelity 'hi*' must be non-empty", "info: fidelity"),
    ({"reward_min": 10.5}, "info.reward_min exceeds info.reward_max", "info: reward bounds"),
    ({"action_names": ("left", "right")}, "info.action_names must name every action or be empty", "info: action_names"),
])
def test_each_wrong_field_of_info_is_its_own_named_problem(changes, problem, kind):
    report = check_simulator(WithInfo(**changes), n_starts=2)
    assert any(p.startswith(problem) for p in report.problems), report
    assert report.kinds[kind] == [0, 1]
    assert all(counts == [1, 0] for name, counts in report.kinds.items() if name.startswith("info: ") and name != kind)


def test_info_names_that_are_fine_and_bounds_that_may_be_equal():
    assert check_simulator(WithInfo(n_actions=1), n_starts=1).kinds["info: n_actions"] == [1, 0]  # one action is enough
    for changes in ({"reward_min": 10.0}, {"action_names": ("left", "stay", "right")}, {"action_names": ()}):
        report = check_simulator(WithInfo(**changes), n_starts=2)
        assert all(counts == [1, 0] for name, counts in report.kinds.items() if name.startswith("info: ")), changes


@pytest.mark.parametrize("n_actions", [0, -1, 3.0, True])
def test_an_info_whose_actions_cannot_be_tried_is_reported_and_nothing_is_sampled(n_actions):
    class Counted(WithInfo):
        calls = 0

        def reset(self, seed):
            Counted.calls += 1
            return super().reset(seed)

    report = check_simulator(Counted(n_actions=n_actions), n_starts=2)
    assert report.problems == [f"info.n_actions {n_actions!r} must be a positive int"], report
    assert "every call that takes an action: info.n_actions is not a positive int" in report.skipped
    assert Counted.calls == 0


def test_an_info_that_fails_or_is_no_simulator_info_is_the_only_problem():
    from mfrl.protocol.errors import SimulatorUnavailable

    class Fails(Corridor):
        def info(self):
            raise KeyError("no such thing")

    class Plain(Corridor):
        def info(self):
            return {"name": "corridor"}

    class Gone(Corridor):
        def info(self):
            raise SimulatorUnavailable("nobody there")

    report = check_simulator(Fails())
    assert report.problems == ["info() raised KeyError: 'no such thing'"] and report.checks == 1
    assert report.simulator == "Fails"  # (what it is called before it said its name)
    report = check_simulator(Plain())
    assert report.problems == ["info() returned dict, expected SimulatorInfo"] and report.checks == 1
    with pytest.raises(SimulatorUnavailable, match="nobody there"):  # nothing answered: not a check but an error
        check_simulator(Gone())
    assert check_simulator(Corridor(), n_starts=1).simulator == "corridor/high"


def test_the_listing_counts_what_the_documented_coverage_says():
    """With the defaults (20 starts, seed 0) the corridor is checked: reset and its determinism
    from each start; every action from each start and again after another call (20 x 3); a
    random walk of 40 steps from each start (20 x 40); 200 states drawn from the declared box;
    two out-of-range actions and one invalid state. The figures are the module's documented
    constants (WALK_LENGTH, RANDOM_STATES, ...) at work, counted in the listing."""
    report = check_simulator(Corridor())
    kinds = report.kinds
    assert kinds["reset gives a valid state"] == [20, 0] and kinds["reset is a function of its seed"] == [20, 0]
    assert kinds["the same seed gives the same transition"] == [20 * 3, 0]
    assert kinds["transitions are valid far from reset"] == [20 * 40, 0]
    assert kinds["any declared state: refused or a valid transition"] == [200, 0]
    assert kinds["an out-of-range action is refused"] == [2, 0] and kinds["an invalid state is refused"] == [1, 0]
    assert report.checks == sum(p + f for p, f in kinds.values())
    assert check_simulator(Corridor(), n_starts=3).kinds["reset gives a valid state"] == [3, 0]
    # the seed draws the walks: another seed, other walks (the first start is still cell 2)
    other = check_simulator(Corridor(), seed=1)
    assert other.kinds["reset gives a valid state"] == [20, 0] and other.ok


class Line:
    """A deterministic generative simulator on the cells 0..999 (a move of action - 1, clipped;
    never terminal): enough states for a claim to be tried from 40 of them. ``odd_seed`` makes
    one seed (of those the claim check tries) give another transition."""

    def __init__(self, odd_seed: int | None = None) -> None:
        self.odd_seed = odd_seed
        self._info = SimulatorInfo("line", "high", StateSpace(("x",), (0,), (999,)), 3, -1.0, 0.0,
                                   deterministic=True)

    def info(self):
        return self._info

    def reset(self, seed):
        return ((500 + 37 * seed) % 1000,)  # starts far apart: their walks visit hundreds of cells

    def sample(self, state, action, seed):
        if len(state) != 1 or not 0 <= state[0] <= 999 or action not in (0, 1, 2):
            raise InvalidRequest(f"line: {state}, {action}")
        step = 0 if seed == self.odd_seed else action - 1
        return Transition((max(0, min(999, state[0] + step)),), -1.0, False, False)


def test_a_deterministic_claim_is_tried_from_40_states_with_8_seeds_each():
    report = check_simulator(Line())
    assert report.ok, report
    assert report.kinds["a deterministic claim holds from many states"] == [40, 0]
    # the first state's claim is tried with the seeds 1000 + 7919 k, k = 0 .. 7: a simulator that
    # breaks it at the eighth of them is caught, one that breaks it at a ninth is not asked
    broken = check_simulator(Line(odd_seed=1000 + 7 * 7919))
    assert "info says deterministic, but sample(" in problems_of(broken) and "56433" in problems_of(broken), broken
    assert check_simulator(Line(odd_seed=1000 + 8 * 7919)).ok


def test_problems_of_one_kind_are_listed_five_times_then_summed_up():
    class OffTheMap(Corridor):
        def reset(self, seed):
            return (99,)

    report = check_simulator(OffTheMap(), n_starts=8)
    kind = "reset gives a valid state"
    assert report.kinds[kind] == [0, 8]
    assert report.problems == [f"reset({z}) returned (99,), not a valid state" for z in range(5)] + [
        f"{kind}: more problems of this kind (not listed)"], report
    six = check_simulator(OffTheMap(), n_starts=6)  # the sixth problem is the first not listed
    assert six.problems[-1] == f"{kind}: more problems of this kind (not listed)" and len(six.problems) == 6, six
    five = check_simulator(OffTheMap(), n_starts=5)
    assert len(five.problems) == 5 and all("more problems" not in p for p in five.problems), five


def test_a_refusal_with_another_exception_is_a_problem_that_names_it():
    class WrongError(Corridor):
        def sample(self, state, action, seed):
            if action not in (0, 1, 2) or not 0 <= state[0] <= 8:
                raise ValueError("no")
            return super().sample(state, action, seed)

    report = check_simulator(WrongError(), n_starts=2)
    assert "out-of-range action -1 raised ValueError, expected InvalidRequest" in report.problems
    assert "out-of-range action 3 raised ValueError, expected InvalidRequest" in report.problems
    assert "invalid state (9,) raised ValueError, expected InvalidRequest" in report.problems
    assert report.kinds["an out-of-range action is refused"] == [0, 2]


@pytest.mark.parametrize("declaration,why", [
    ({"method": "function", "function": "pkg.mod:"}, "module:function"),
    ({"method": "function", "function": ":cells"}, "module:function"),
    ({"method": "function", "function": 7}, "module:function"),
    ({"method": "bins", "low": [], "high": [], "bins": []}, "same, non-zero length"),
    ({"method": "bins", "low": 0.0, "high": [1.0], "bins": [9]}, "same, non-zero length"),
    ({"method": "bins", "low": [0.0], "high": [1.0, 2.0], "bins": [9]}, "same, non-zero length"),
    ({"method": "bins", "low": ["0"], "high": [1.0], "bins": [9]}, "needs numbers low < high"),
    ({"method": "bins", "low": [0.0], "high": [True], "bins": [9]}, "needs numbers low < high"),
    ({"method": "bins", "low": [1.0], "high": [0.5], "bins": [9]}, "needs numbers low < high"),
    ({"method": "bins", "low": [0.0], "high": [1.0], "bins": [2.0]}, "whole number of bins"),
    ({"method": "bins", "low": [0.0], "high": [1.0], "bins": [-1]}, "whole number of bins"),
    ({"method": "bins", "low": [0.0], "high": [1.0], "bins": [9], "names": "x"}, "name every binned"),
])
def test_more_malformed_discretizations_are_flagged(declaration, why):
    assert why in (discretization_problem(Corridor(discretization=declaration).info()) or ""), declaration


def test_edges_of_a_well_formed_discretization():
    for high, ok in ((0, {"method": "bins", "low": [0.0], "high": [1e-9], "bins": [1]}),  # one bin, a tiny range
                     (8, {"method": "bins", "low": [0], "high": [1], "bins": [9]}),  # ints are numbers too
                     (8, {"method": "bins", "low": [0.0], "high": [1.0], "bins": [9]}),  # clip when not said
                     (8, {"method": "bins", "low": [-1.0], "high": [1.0], "bins": [9], "names": ["x"]})):
        assert discretization_problem(Corridor(high=high, discretization=ok).info()) is None, ok
    assert "not [0, 0]" in discretization_problem(Corridor(high=8, discretization={
        "method": "bins", "low": [0.0], "high": [1.0], "bins": [1]}).info())


def test_a_simulator_whose_every_sample_raises_is_one_problem_then_only_the_refusals():
    """The first failed call stops what depends on sampling (more starts, the walks, the drawn
    states); the refusals are still tried, and each says what was raised instead."""
    class Dead(Corridor):
        def sample(self, state, action, seed):
            raise RuntimeError("boom")

    report = check_simulator(Dead(), n_starts=3)
    assert report.problems == ["sample((2,), 0, 0) raised RuntimeError: boom",
                               "out-of-range action -1 raised RuntimeError, expected InvalidRequest",
                               "out-of-range action 3 raised RuntimeError, expected InvalidRequest",
                               "invalid state (9,) raised RuntimeError, expected InvalidRequest"], report
    assert report.kinds["reset gives a valid state"] == [1, 0]
    assert "transitions are valid far from reset" not in report.kinds


def test_a_deterministic_claim_broken_at_the_second_seed_tried_is_caught():
    assert "1000 and 8919" in problems_of(check_simulator(Line(odd_seed=1000 + 7919)))


# -- episodic, broken one way each, in this process ---------------------------------------------------

class Broken(EpisodicView):
    """The episodic corridor broken by ``fault``."""

    def __init__(self, fault: str, inner=None) -> None:
        super().__init__(inner or Corridor())
        self.fault, self.begun = fault, 0

    def begin(self, initial_state, seed):
        self.begun += 1
        if self.fault == "begin-off-the-map" and initial_state is None:
            self.state = (99,)
            return self.state
        if self.fault == "begin-ignores-seed" and initial_state is None:
            self.state = (2 + self.begun % 3,)
            return self.state
        if self.fault == "accepts-any-initial-state" and initial_state is not None:
            self.state = tuple(initial_state)
            return self.state
        state = super().begin(initial_state, seed)
        if self.fault == "starts-elsewhere" and initial_state is not None:
            self.state = state = (state[0] + 1,)
        if self.fault == "refuses-initial-states" and initial_state is not None:
            raise InvalidRequest("this simulator starts only from its own reset")
        return state

    def step(self, action, seed):
        if self.fault == "begin-off-the-map":  # (steps from anywhere: only the state begin gave is wrong)
            self.state = None
            return Transition((8,), -10.0, True, False)
        if self.fault == "accepts-any-action" and action not in (0, 1, 2):
            return Transition(self.state, -1.0, False, False)
        if self.fault == "carries-over" and self.begun > 1:
            seed += self.begun  # randomness from how many episodes came before
        t = super().step(action, seed)
        if self.fault == "bad-reward":
            return Transition(t.next_state, 99.0, t.terminal, t.failure)
        return t

    def end(self):
        if self.fault == "end-raises":
            raise OSError("the stack is gone")
        super().end()


@pytest.mark.parametrize("fault,expected", [
    ("begin-off-the-map", "begin(None, 0) returned (99,), not a valid state"),
    ("begin-ignores-seed", "begin(None, 0) is not a function of its seed"),
    ("carries-over", "for the same seeds; is all randomness drawn from the seeds?"),
    ("starts-elsewhere", "begin((2,), 0) started elsewhere than the initial state it was given: (3,)"),
    ("accepts-any-action", "step accepted the out-of-range action -1 (must raise InvalidRequest)"),
    ("accepts-any-initial-state", "begin accepted the invalid initial state (9,) (must raise InvalidRequest)"),
    ("end-raises", "end() raised OSError: the stack is gone"),
    ("bad-reward", "episode 0 step 0: reward = 99.0: outside the announced bounds [-10.0, 10.0]"),
])
def test_each_broken_episodic_simulator_is_flagged_in_this_process(fault, expected):
    report = check_simulator(Broken(fault), n_starts=3)
    assert any(expected in p for p in report.problems), report
    if fault == "carries-over":  # the message names the first step that differs, and how
        line = next(p for p in report.problems if expected in p)
        first, again = line.split(" gave ", 1)[1].split(" for the same seeds")[0].split(" then ")
        assert first != again, line


def test_an_episodic_simulator_that_refuses_to_begin_in_a_given_state_conforms():
    report = check_simulator(Broken("refuses-initial-states"), n_starts=3)
    assert report.ok and report.kinds["begin in a given state starts there"] == [3, 0], report


def test_an_episode_that_never_ends_is_checked_for_30_steps_from_each_begin():
    report = check_simulator(EpisodicView(Line()), n_starts=4)
    assert report.ok, report
    assert report.kinds["every step gives a valid transition"] == [4 * 30, 0]
    assert report.kinds["begin gives a valid state"] == [4, 0] and report.kinds["a deterministic claim holds for other step seeds"] == [4, 0]


def test_an_invalid_begin_or_step_stops_that_episode_only():
    report = check_simulator(Broken("begin-off-the-map"), n_starts=3)
    assert report.kinds["begin gives a valid state"] == [0, 3] and "every step gives a valid transition" not in report.kinds
    report = check_simulator(Broken("bad-reward"), n_starts=3)
    assert report.kinds["every step gives a valid transition"][0] == 0  # every step of the three first runs
    assert "begin is a function of its seed" not in report.kinds  # (an episode found invalid is not re-run)


# -- the wire and the episode table, broken one way each, in this process ------------------------------

class WiredMore(Wired):
    """``Wired`` with faults of the episode table that the outside service has no option for."""

    def __init__(self, sim, *faults: str, table: EpisodeTable | None = None) -> None:
        super().__init__(sim, *faults, table=table)
        self.limited = False

    def raw(self, op, payload):
        from mfrl.protocol.messages import ErrorReply, encode_reply

        def error(code: str) -> tuple[bool, bytes]:
            return False, encode_reply(ErrorReply(code=code, message=f"the {code} fault"))

        if op == "begin" and "begin-refused" in self.faults:
            return error("internal")
        if op == "step" and "step-refused" in self.faults:
            return error("internal")
        if op == "begin" and self.limited and "keeps-its-limit" in self.faults:
            return error("too_many_episodes")
        if op == "end" and "end-raises" in self.faults:
            raise InvalidRequest("end is broken")
        ok, data = super().raw(op, payload)
        reply = msgpack.unpackb(data)
        if not ok and reply.get("code") == "too_many_episodes":
            self.limited = True
            if "limit-other-code" in self.faults:
                return error("internal")
        if op == "info" and "no-reply" in self.faults and len(payload) > 0 and payload[:1] == b"\xc1":
            return None
        return ok, data


def counter_ids(repeat_after: int):
    """Episode ids that start again from 0 after ``repeat_after`` (a table that reuses ids)."""
    n = iter(range(10**6))
    return lambda: f"e{next(n) % repeat_after}"


@pytest.mark.parametrize("faults,table,expected", [
    (("begin-refused",), None, "begin answered internal"),
    (("step-refused",), None, "a step of an open episode answered internal"),
    (("limit-other-code",), EpisodeTable(max_episodes=8), "of 80 episodes begun at once, 72 were answered with "
                                                        "['internal'] (expected a begin_reply or too_many_episodes)"),
    (("keeps-its-limit",), EpisodeTable(max_episodes=8), "after ending every episode, a begin was answered with "
                                                       "too_many_episodes"),
    ((), EpisodeTable(new_id=counter_ids(20)), "80 episodes begun at once got 20 distinct ids"),
    (("end-raises",), None, "end of an open episode answered 'InvalidRequest: end is broken'"),
    (("no-reply",), None, "info with garbage bytes was answered with no reply (its handler gave none), expected an "
                          "error of code protocol"),
])
def test_each_broken_episode_table_or_wire_is_flagged_in_this_process(faults, table, expected):
    report = check_simulator(WiredMore(episodic_corridor(), *faults, table=table), n_starts=2)
    assert expected in report.problems or any(p.startswith(expected) for p in report.problems), report


def test_the_limit_probe_begins_80_episodes_at_once():
    """A table of 80 holds the probe's 80 episodes (nothing refused, so nothing to free); one of
    79 refuses the 80th, and once every episode has ended it takes a begin again."""
    roomy = check_simulator(Wired(episodic_corridor(), table=EpisodeTable(max_episodes=80)), n_starts=2)
    assert roomy.ok and "an ended episode frees its place" not in roomy.kinds, roomy
    tight = check_simulator(Wired(episodic_corridor(), table=EpisodeTable(max_episodes=79)), n_starts=2)
    assert tight.ok and tight.kinds["an ended episode frees its place"] == [1, 0], tight
    assert tight.kinds["beyond its limit a begin is too_many_episodes"] == [1, 0]


def test_an_episode_that_never_ends_on_the_wire_skips_the_terminal_step_check():
    report = check_simulator(Wired(EpisodicView(Line())), n_starts=2)
    assert report.ok, report
    assert "a step after a terminal step: no episode ended within 500 random steps" in report.skipped
    assert "a step after a terminal step is unknown_episode" not in report.kinds


def test_the_malformed_requests_sent_on_the_wire_are_five_and_each_a_protocol_error():
    for sim in (episodic_corridor(), Corridor()):
        report = check_simulator(Wired(sim), n_starts=2)
        assert report.ok and report.kinds["a malformed request is a protocol error"] == [5, 0], report
    report = check_simulator(Wired(episodic_corridor(), "any-version", "accept-unknown-fields"), n_starts=2)
    wrong = [p for p in report.problems if p.startswith("info with ")]
    assert len(wrong) == 3, report  # no version at all is accepted too by the any-version fault (it sets one)


class RaisesAt(Corridor):
    """The corridor (no slip) whose ``sample`` raises in ``cell``, or at its ``nth`` call."""

    def __init__(self, cell: int | None = None, nth: int | None = None, **kw) -> None:
        super().__init__(slip_beyond=9, **kw)
        self.cell, self.nth, self.calls = cell, nth, 0

    def sample(self, state, action, seed):
        self.calls += 1
        if state[0] == self.cell or self.calls == self.nth:
            raise ZeroDivisionError(f"boom at call {self.calls}")
        return super().sample(state, action, seed)


@pytest.mark.parametrize("nth", range(1, 12))
def test_an_exception_at_any_call_of_the_first_start_is_a_problem_not_a_crash(nth):
    """Whichever sample of the first start's checks raises (the first, the one between, the
    repeats, the step after), it is one reported problem, and the check goes on to the refusals."""
    report = check_simulator(RaisesAt(nth=nth), n_starts=3)
    assert sum(f"boom at call {nth}" in p for p in report.problems) == 1, report
    assert "an out-of-range action is refused" in report.kinds
    assert "transitions are valid far from reset" not in report.kinds  # no walks after a failed call
    assert report.kinds["reset gives a valid state"] == [1, 0]  # nor more starts


def test_an_exception_one_step_from_a_start_or_during_a_walk_stops_the_walks_and_the_drawn_states():
    report = check_simulator(RaisesAt(cell=3), n_starts=3)  # the step after start 2's first action reaches 3
    assert [p for p in report.problems if "boom" in p] == ["sample((3,), 0, 3) raised ZeroDivisionError: boom at call 5"]
    assert "transitions are valid far from reset" not in report.kinds
    walked = check_simulator(RaisesAt(cell=7), n_starts=3)  # only a walk gets there
    problems = [p for p in walked.problems if "boom" in p]
    assert len(problems) == 1 and "of a random walk from" in problems[0], walked
    assert "any declared state: refused or a valid transition" not in walked.kinds
    assert walked.kinds["an out-of-range action is refused"] == [2, 0]


def test_exceptions_inside_the_claim_and_the_batch_comparison_are_problems_not_crashes():
    class ClaimRaises(Line):
        def sample(self, state, action, seed):
            if seed == 1000 + 7919:  # the second seed of the claim's first state
                raise ZeroDivisionError("claim boom")
            return super().sample(state, action, seed)

    report = check_simulator(ClaimRaises())
    assert any("the samples of the claim from" in p and "claim boom" in p for p in report.problems), report

    class Batched(RaisesAt):
        def sample_batch(self, states, actions, seeds):
            self.batching = True
            out = [Corridor.sample(self, s, a, z) for s, a, z in zip(states, actions, seeds)]
            self.batching = False
            return out

        def sample(self, state, action, seed):
            if 5000 <= seed < 6000 and not getattr(self, "batching", False):  # the batch check's own seeds
                raise ZeroDivisionError("alone boom")
            return super().sample(state, action, seed)

    report = check_simulator(Batched(), n_starts=2)
    assert any(p.startswith("sample((2,), 0, 5000) raised ZeroDivisionError: alone boom") for p in report.problems), report


def test_a_wire_whose_handler_raises_is_answered_with_the_exception():
    class RaisingWire(Wired):
        def raw(self, op, payload):
            if op == "info":
                raise ValueError("handler bug")
            return super().raw(op, payload)

    report = check_simulator(RaisingWire(episodic_corridor()), n_starts=2)
    assert "info with garbage bytes was answered with ValueError: handler bug, expected an error of code protocol" \
        in report.problems, report


class WithBatch(Corridor):
    """The corridor with a ``sample_batch`` broken by ``fault`` (None: a true one)."""

    def __init__(self, fault: str | None = None) -> None:
        super().__init__()
        self.fault = fault

    def sample_batch(self, states, actions, seeds):
        out = [self.sample(s, a, z) for s, a, z in zip(states, actions, seeds)]
        if self.fault == "short":
            return out[:-1]
        if self.fault == "tuple":
            return tuple(out)
        if self.fault == "reordered" and len(out) > 1:
            return out[1:] + out[:1]
        if self.fault == "empty-answered" and not out:
            return [self.sample((2,), 0, 0)]
        if self.fault == "bad-item" and out:
            return [Transition(out[0].next_state, 99.0, out[0].terminal, out[0].failure)] + out[1:]
        return out


@pytest.mark.parametrize("fault,expected", [
    ("short", "sample_batch of 6 items returned list of length 5"),
    ("tuple", "sample_batch of 6 items returned tuple of length 6"),
    ("reordered", "sample_batch item 0 differs from sample((2,), 0, 5000) with the same seed"),
    ("empty-answered", "sample_batch of no items returned [Transition("),
    ("bad-item", "sample_batch item 0 ((2,), 0, 5000): reward = 99.0"),
])
def test_a_broken_sample_batch_is_flagged(fault, expected):
    report = check_simulator(WithBatch(fault), n_starts=2)
    assert any(p.startswith(expected) for p in report.problems), report


def test_a_true_sample_batch_is_checked_item_by_item_against_sample():
    report = check_simulator(WithBatch(), n_starts=2)
    assert report.ok, report
    # its length; each of the 2 x 3 items valid and equal to sample's; a batch of no items
    assert report.kinds["sample_batch gives what sample gives"] == [1 + 6 * 2 + 1, 0]
    assert not any("sample_batch" in why for why in report.skipped)


def test_the_seeds_of_the_checks_are_fixed_so_a_message_can_be_replayed():
    """Start k's actions a are sampled with seed 1000 k + a; the refusals with seed 0."""
    class Recording(Corridor):
        def __init__(self) -> None:
            super().__init__()
            self.calls: list[tuple] = []

        def sample(self, state, action, seed):
            self.calls.append((state, action, seed))
            return super().sample(state, action, seed)

    sim = Recording()
    check_simulator(sim, n_starts=3)
    # the first start, action 0: the sample, another action's sample between (seed 7 + k), the
    # same sample twice again, then one step from where it led (seed 3 + k); then action 1
    t1 = Corridor().sample((2,), 0, 0)
    assert sim.calls[:6] == [((2,), 0, 0), ((2,), 1, 7), ((2,), 0, 0), ((2,), 0, 0), (t1.next_state, 0, 3),
                             ((2,), 1, 1)], sim.calls[:6]
    # start 1 (cell 3): the call between with seed 7 + 1, the step after with seed 3 + 1
    at = sim.calls.index(((3,), 0, 1000))
    assert sim.calls[at + 1] == ((3,), 1, 8) and sim.calls[at + 4][2] == 4, sim.calls[at:at + 5]
    big = [z for _, _, z in sim.calls if z >= 10**6]  # 3 walks of 40 steps, then 200 drawn states: 62-bit seeds
    assert len(big) == 3 * 40 + 200
    for seeds in (big[:120], big[120:]):
        assert max(seeds) < 2**62 and sum(z >= 2**61 for z in seeds) > len(seeds) // 4
    firsts = list(dict.fromkeys(c for c in sim.calls if c[2] in range(0, 3000) and c[2] % 1000 < 3
                                and c[1] == c[2] % 1000))
    assert firsts[:3] == [((2,), 0, 0), ((2,), 1, 1), ((2,), 2, 2)]
    assert ((3,), 0, 1000) in firsts and ((4,), 2, 2002) in firsts
    assert sim.calls[-3:] == [((2,), -1, 0), ((2,), 3, 0), ((9,), 0, 0)]  # the refusals, last



def test_an_invalid_first_transition_skips_only_that_action():
    class BadAction0(Corridor):
        def sample(self, state, action, seed):
            t = super().sample(state, action, seed)
            return Transition(t.next_state, 99.0, t.terminal, t.failure) if action == 0 else t

    report = check_simulator(BadAction0(), n_starts=4)
    assert report.kinds["the same seed gives the same transition"] == [4 * 2, 0]  # actions 1 and 2 of each start


def test_states_far_from_reset_refused_or_raising_and_the_drawn_states_after_a_bad_walk():
    """Drawn states the simulator refuses count as passed, all 200 of them; one that raises
    another exception is a problem that stops the claim and the batch check; a walk that found an
    invalid transition still lets the drawn states be checked."""
    roomy = check_simulator(Corridor(high=10))  # declares cells 9 and 10, refuses them (InvalidRequest)
    assert roomy.ok and roomy.kinds["any declared state: refused or a valid transition"] == [200, 0], roomy

    class RaisesBeyond(WithBatch):
        def __init__(self) -> None:
            super().__init__()
            import dataclasses
            self._info = dataclasses.replace(self._info, state_space=StateSpace(("cell",), (0,), (10,)),
                                             deterministic=True)

        def sample(self, state, action, seed):
            if state[0] > 8:
                raise ValueError("off the end")
            return super().sample(state, action, seed)

    report = check_simulator(RaisesBeyond())
    assert any("of a declared state raised ValueError: off the end" in p for p in report.problems), report
    assert report.kinds["any declared state: refused or a valid transition"][1] == 1
    assert "sample_batch gives what sample gives" not in report.kinds
    assert "a deterministic claim holds from many states" not in report.kinds
    low = check_simulator(Corridor(high=5))  # walks leave the declared box
    assert low.kinds["transitions are valid far from reset"][1] > 0
    assert sum(low.kinds["any declared state: refused or a valid transition"]) == 200


def test_a_claim_over_few_states_tries_each_and_later_states_get_seeds_of_their_own():
    report = check_simulator(Corridor(slip_beyond=9, deterministic=True))
    assert report.ok and report.kinds["a deterministic claim holds from many states"] == [7, 0], report  # cells 1-7 (0 and 8 end a walk)
    broken = check_simulator(Line(odd_seed=1002 + 7 * 7919))  # the third state's eighth seed (its action 2 moves)
    assert "differs between seeds 1002 and 56435" in problems_of(broken), broken


def test_the_batch_check_sends_eight_starts_every_action_and_stops_at_a_failed_batch():
    class Recorded(WithBatch):
        def __init__(self, fault=None) -> None:
            super().__init__(fault)
            self.batches: list[tuple] = []

        def sample_batch(self, states, actions, seeds):
            self.batches.append((list(states), list(actions), list(seeds)))
            if self.fault == "raises":
                raise RuntimeError("batch down")
            return super().sample_batch(states, actions, seeds)

    sim = Recorded()
    report = check_simulator(sim, n_starts=10)
    states, actions, seeds = sim.batches[0]
    assert len(states) == 8 * 3 and actions == [0, 1, 2] * 8
    assert seeds == [5000 + 97 * i + a for i in range(8) for a in range(3)]
    assert states[:3] == [(2,)] * 3 and states[-1] == Corridor().reset(7)
    assert sim.batches[1] == ([], [], []) and report.ok
    down = Recorded("raises")
    report = check_simulator(down, n_starts=2)
    assert report.kinds["sample_batch gives what sample gives"] == [0, 1]
    assert [p for p in report.problems if "batch" in p] == ["sample_batch of 6 items raised RuntimeError: batch down"]
    assert len(down.batches) == 1  # not asked again for no items


def test_a_simulator_without_a_batch_is_said_to_have_none():
    assert "sample_batch: this simulator has none (every service has one)" in check_simulator(Corridor(), n_starts=2).skipped


# -- episodic: what the checks send, in order (so a message can be replayed) -------------------------

class RecordingEpisodes(EpisodicView):
    """An episodic view recording every begin (initial state, seed) and step (action, seed)."""

    def __init__(self, inner=None) -> None:
        super().__init__(inner or Corridor())
        self.calls: list[tuple] = []

    def begin(self, initial_state, seed):
        self.calls.append(("begin", initial_state, seed))
        return super().begin(initial_state, seed)

    def step(self, action, seed):
        self.calls.append(("step", action, seed))
        return super().step(action, seed)


def test_the_episodes_the_checks_run_in_order():
    """Begin seeds seed + k; each episode run, another (begin seed + 7919, the plan reversed) in
    between, the same again, the plan with step seeds + 104729 for a deterministic claim, then a
    begin in the first state; the plan's seeds are 62-bit; then the refusals."""
    sim = RecordingEpisodes(Line())
    check_simulator(sim, n_starts=2, seed=5)
    at = [i for i, c in enumerate(sim.calls) if c[0] == "begin"]  # where each begin is in the calls
    begins = [sim.calls[i] for i in at]
    assert [b[2] for b in begins[:5]] == [5, 5 + 7919, 5, 5, 5] and begins[4][1] == Line().reset(5)
    assert [b[1] for b in begins[:4]] == [None] * 4 and begins[5][2] == 6
    steps = sim.calls[at[0] + 1:at[1]]
    assert len(steps) == 30 and all(c[0] == "step" and 0 <= c[2] < 2**62 for c in steps)
    assert sum(z >= 2**61 for _, _, z in steps) > 5  # 62 bits, not 61
    assert sim.calls[at[1] + 1:at[2]] == steps[::-1]  # the episode in between: the plan reversed
    assert sim.calls[at[2] + 1:at[3]] == steps  # the same again
    assert sim.calls[at[3] + 1:at[4]] == [("step", a, z + 104729) for _, a, z in steps]
    tail = sim.calls[-5:]  # each refusal after a begin of its own, then the invalid initial state
    assert tail == [("begin", None, 5), ("step", -1, 0), ("begin", None, 5), ("step", 3, 0), ("begin", (1000,), 5)]


def test_a_state_carried_into_the_next_episode_is_caught_by_the_episode_in_between():
    class Leaky(EpisodicView):
        """Begins where the previous episode began (a stale start), whatever the seed says."""

        def __init__(self) -> None:
            super().__init__(Line())
            self.last: int | None = None

        def begin(self, initial_state, seed):
            if initial_state is not None:
                return super().begin(initial_state, seed)
            start = super().begin(None, seed if self.last is None else self.last)
            self.last = seed
            return start

    report = check_simulator(Leaky(), n_starts=2)
    assert "begin(None, 0) is not a function of its seed" in problems_of(report), report


def test_an_episode_with_one_bad_step_is_not_run_again_and_a_failing_episode_stops_the_rest():
    class BadSecond(EpisodicView):
        def begin(self, initial_state, seed):
            self.n = 0
            return super().begin(initial_state, seed)

        def step(self, action, seed):
            self.n += 1
            t = super().step(action, seed)
            return Transition(t.next_state, 99.0, t.terminal, t.failure) if self.n == 2 else t

    report = check_simulator(BadSecond(Line()), n_starts=2)
    assert report.kinds["every step gives a valid transition"] == [2 * 29, 2]
    assert "begin is a function of its seed" not in report.kinds

    class Breaks(EpisodicView):
        def step(self, action, seed):
            raise RuntimeError("the stack fell over")

    broken = check_simulator(Breaks(Corridor()), n_starts=3)
    assert broken.kinds["an episode runs"] == [0, 1]  # the first episode's failure stops the others


def test_an_out_of_range_action_is_tried_in_an_episode_of_its_own():
    """A simulator that refuses every step outside an episode but takes any action inside one:
    the refusal check begins an episode first, so the wrong acceptance is seen."""
    class LaxInside(EpisodicView):
        def begin(self, initial_state, seed):
            if initial_state is not None:
                raise InvalidRequest("starts only from its own reset")
            return super().begin(None, seed)

        def step(self, action, seed):
            if self.state is None:
                raise InvalidRequest("no open episode")
            if action not in (0, 1, 2):
                t = Transition(self.state, -1.0, True, False)
                self.state = None  # (a terminal step: no episode stays open)
                return t
            return super().step(action, seed)

        def end(self):
            self.state = None

    report = check_simulator(LaxInside(Corridor()), n_starts=2)
    assert "step accepted the out-of-range action -1 (must raise InvalidRequest)" in report.problems, report
    assert "step accepted the out-of-range action 3 (must raise InvalidRequest)" in report.problems, report


def test_the_malformed_requests_are_the_five_named_and_the_episode_table_probe_uses_fixed_seeds():
    class Recorded(WiredMore):
        def __init__(self, sim) -> None:
            super().__init__(sim)
            self.sent: list[tuple[str, bytes]] = []

        def raw(self, op, payload):
            self.sent.append((op, payload))
            return super().raw(op, payload)

    for sim, other in ((episodic_corridor(), {"type": "reset", "seed": 1, "v": 1}),
                       (Corridor(), msgpack.unpackb(encode_request(EndRequest(episode="x"))))):
        wired = Recorded(sim)
        check_simulator(wired, n_starts=1)
        infos = [msgpack.unpackb(p) if p[:1] != b"\xc1" else p for op, p in wired.sent[:5]]
        assert [op for op, _ in wired.sent[:5]] == ["info"] * 5
        good = msgpack.unpackb(encode_request(InfoRequest()))
        assert infos == [b"\xc1\x00garbage", {**good, "no_such_field": 1}, {**good, "v": 2},
                         {k: v for k, v in good.items() if k != "v"}, other]
    wired = Recorded(episodic_corridor())
    check_simulator(wired, n_starts=1)
    begins = [decode_request(p).seed for op, p in wired.sent if op == "begin"]
    assert begins[:3] == [100, 101, 102] and 300 in begins and 379 in begins


def test_an_undecodable_reply_and_wrong_answers_about_episodes_never_begun_or_ended():
    class Odd(WiredMore):
        def __init__(self, sim, fault) -> None:
            super().__init__(sim)
            self.fault, self.ended = fault, set()

        def raw(self, op, payload):
            if self.fault == "garbage-reply" and op == "info":
                return True, b"\xc1 not msgpack"
            request = decode_request(payload) if op in ("end", "step") and payload[:1] != b"\xc1" else None
            if self.fault == "never-begun-open" and op == "end" and request.episode.startswith("never-begun"):
                return True, encode_reply(EndReply(was_open=True))
            if self.fault == "ended-invalid" and op == "step" and request.episode in self.ended:
                return False, encode_reply(ErrorReply(code="invalid_request", message="gone"))
            if op == "end":
                self.ended.add(request.episode)
            return super().raw(op, payload)

    garbage = check_simulator(Odd(episodic_corridor(), "garbage-reply"), n_starts=1)
    assert any(p.startswith("info with garbage bytes was answered with an undecodable reply (") for p in garbage.problems)
    never = check_simulator(Odd(episodic_corridor(), "never-begun-open"), n_starts=1)
    assert [p for p in never.problems if "never begun" in p] == [
        "end of an episode never begun answered EndReply(was_open=True, v=1, id=UNSET)"], never
    ended = check_simulator(Odd(episodic_corridor(), "ended-invalid"), n_starts=1)
    assert [p for p in ended.problems if "unknown_episode" in p] == [
        "a step of an ended episode was answered with invalid_request, expected unknown_episode (a client "
        "recovers a lost episode on that code alone)"], ended


def test_the_episode_table_probe_leaves_no_episode_open_and_checks_a_terminal_step_once():
    """Every episode the checks begin on the wire is ended (or ended itself): the service's table
    is empty afterwards, also when no episode ever ends by itself; the step after a terminal step
    is checked once."""
    table = EpisodeTable(max_episodes=79)
    report = check_simulator(Wired(episodic_corridor(), table=table), n_starts=2)
    assert report.ok and report.kinds["a step after a terminal step is unknown_episode"] == [1, 0], report
    assert len(table) == 0
    endless = EpisodeTable(max_episodes=80)  # 20 episodes of 500 steps that never end, then the probe's 80
    report = check_simulator(Wired(EpisodicView(Line()), table=endless), n_starts=1)
    assert report.ok and "an ended episode frees its place" not in report.kinds, report  # each was ended
    assert len(endless) == 0


def test_a_begin_that_fails_while_looking_for_a_terminal_step_stops_the_search():
    class FailsLater(WiredMore):
        def __init__(self, sim) -> None:
            super().__init__(sim)
            self.begins = 0

        def raw(self, op, payload):
            if op == "begin":
                self.begins += 1
                if self.begins == 4:  # the first begin of the search for a terminal step (after the three)
                    return False, encode_reply(ErrorReply(code="internal", message="busy"))
            return super().raw(op, payload)

    wired = FailsLater(EpisodicView(Line()))
    report = check_simulator(wired, n_starts=1)
    assert not any("a step after a terminal step" in why for why in report.skipped), report
    assert "a step after a terminal step is unknown_episode" not in report.kinds
    assert report.kinds["beyond its limit a begin is too_many_episodes"] == [1, 0]  # the probe still ran


def test_the_step_after_each_starts_action_is_checked_too():
    class BadOneStepOn(Corridor):
        """Valid everywhere but from cell 3 with seed 3 (the step after start 0's actions)."""

        def sample(self, state, action, seed):
            t = super().sample(state, action, seed)
            return Transition(t.next_state, 99.0, t.terminal, t.failure) if (state, seed) == ((3,), 3) else t

    report = check_simulator(BadOneStepOn(slip_beyond=9), n_starts=1)
    assert "sample((3,), 0, 3): reward = 99.0: outside the announced bounds [-10.0, 10.0]" in report.problems, report
