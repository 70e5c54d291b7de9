"""Episodic simulators: the protocol's begin/step/end, the service's episode table, the
learner's replay at a fidelity switch, and plausibility by replay (unit tests: no Zenoh)."""
from __future__ import annotations

import re

import msgpack
import pytest
from episodic_fakes import FAIL, Line

from mfrl.learner.plausibility import EpisodeCheck
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.results import Step
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol import messages as m
from mfrl.protocol.client import RetryingSimulator
from mfrl.protocol.errors import ProtocolError, SimulatorUnavailable, UnknownEpisode
from mfrl.protocol.server import EpisodeTable, SimulatorService
from mfrl.protocol.simulator import EPISODIC, SimulatorInfo, StateSpace, Transition
from mfrl.services.episodic import EpisodicView
from mfrl.services.gridworld import GridWorld


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def call(svc: SimulatorService, op: str, request) -> tuple[bool, object]:
    ok, data = svc.handle(op, m.encode_request(request))
    return ok, m.decode_reply(data)


def service(sim=None, **table) -> tuple[SimulatorService, Clock]:
    clock = Clock()
    sim = sim if sim is not None else EpisodicView(GridWorld(fidelity="high"))
    return SimulatorService(sim, instance="t", episodes=EpisodeTable(clock=clock, **table)), clock


# -- messages -------------------------------------------------------------------------------

def test_episodic_messages_round_trip_and_are_checked() -> None:
    for msg in (m.BeginRequest(seed=3), m.BeginRequest(seed=3, initial_state=(1, 2)),
                m.StepRequest(episode="e1", action=2, seed=9), m.EndRequest(episode="e1")):
        assert m.decode_request(m.encode_request(msg)) == msg
    for msg in (m.BeginReply(episode="e1", state=(0,)), m.EndReply(was_open=True),
                m.StepReply.from_transition(Transition((1,), -1.0, True, True, {"k": 1}))):
        assert m.decode_reply(m.encode_reply(msg)) == msg
    # a begin without initial_state is a begin from the simulator's reset
    assert m.decode_request(msgpack.packb({"type": "begin", "v": 1, "seed": 4})) == m.BeginRequest(seed=4)
    with pytest.raises(ProtocolError, match="episode"):
        m.decode_request(msgpack.packb({"type": "step", "v": 1, "episode": "", "action": 0, "seed": 0}))
    with pytest.raises(ProtocolError, match="episode"):
        m.decode_request(msgpack.packb({"type": "end", "v": 1, "episode": "x" * 129}))
    with pytest.raises(ProtocolError, match="seed"):
        m.decode_request(msgpack.packb({"type": "begin", "v": 1, "seed": -1}))
    # info: kind defaults to generative, is one of two, and travels
    info = SimulatorInfo("s", "f", StateSpace(("x",), (0,), (3,)), 2, 0.0, 1.0, kind=EPISODIC,
                         discretization={"method": "bins", "bins": [4]})
    assert m.decode_reply(m.encode_reply(m.InfoReply.from_info(info))).to_info() == info
    with pytest.raises(ValueError, match="kind"):
        SimulatorInfo("s", "f", StateSpace(("x",), (0,), (3,)), 2, 0.0, 1.0, kind="magic")
    raw = msgpack.unpackb(m.encode_reply(m.InfoReply.from_info(info)))
    with pytest.raises(ProtocolError, match="kind"):
        m.decode_reply(msgpack.packb({**raw, "kind": "magic"}))
    del raw["kind"]
    assert m.decode_reply(msgpack.packb(raw)).kind == "generative"


# -- the service's episodes -----------------------------------------------------------------

def test_episode_round_trip_and_errors_with_codes() -> None:
    svc, _ = service()
    local = EpisodicView(GridWorld(fidelity="high"))
    ok, begun = call(svc, "begin", m.BeginRequest(seed=1))
    assert ok and begun.state == local.begin(None, 1)
    for a, z in [(1, 2), (1, 3), (2, 4)]:
        ok, reply = call(svc, "step", m.StepRequest(episode=begun.episode, action=a, seed=z))
        assert ok and reply.to_transition() == local.step(a, z)
    assert call(svc, "step", m.StepRequest(episode=begun.episode, action=9, seed=0))[1].code == "invalid_request"
    assert call(svc, "step", m.StepRequest(episode="nope", action=0, seed=0))[1].code == "unknown_episode"
    assert call(svc, "begin", m.BeginRequest(seed=1, initial_state=(9, 9, 9, 9)))[1].code == "invalid_request"
    assert call(svc, "sample", m.SampleRequest(state=(0, 0, 0, 0), action=0, seed=0))[1].code == "unsupported"
    assert call(svc, "end", m.EndRequest(episode=begun.episode))[1] == m.EndReply(was_open=True)
    assert call(svc, "end", m.EndRequest(episode=begun.episode))[1] == m.EndReply(was_open=False)
    assert call(svc, "step", m.StepRequest(episode=begun.episode, action=0, seed=0))[1].code == "unknown_episode"
    assert len(svc.episodes) == 0
    generative = SimulatorService(GridWorld(fidelity="high"), instance="g")
    assert call(generative, "begin", m.BeginRequest(seed=1))[1].code == "unsupported"
    # a begun initial state is where the episode starts
    ok, begun = call(svc, "begin", m.BeginRequest(seed=1, initial_state=(2, 2, 0, 0)))
    assert ok and begun.state == (2, 2, 0, 0)


def test_a_terminal_step_closes_the_episode() -> None:
    svc, _ = service(Line("high"))
    ok, begun = call(svc, "begin", m.BeginRequest(seed=0, initial_state=(FAIL - 1,)))
    ok, reply = call(svc, "step", m.StepRequest(episode=begun.episode, action=1, seed=1))
    assert ok and reply.terminal and reply.failure and len(svc.episodes) == 0
    assert call(svc, "step", m.StepRequest(episode=begun.episode, action=0, seed=1))[1].code == "unknown_episode"


def test_open_episodes_are_limited_and_forgotten_when_idle() -> None:
    svc, clock = service(max_episodes=3, idle_timeout=10.0)
    ids = [call(svc, "begin", m.BeginRequest(seed=k))[1].episode for k in range(3)]
    assert len(set(ids)) == 3
    ok, reply = call(svc, "begin", m.BeginRequest(seed=3))
    assert not ok and reply.code == "too_many_episodes" and "3 episodes" in reply.message
    clock.now = 5.0
    assert call(svc, "step", m.StepRequest(episode=ids[0], action=0, seed=0))[0]  # keeps ids[0] alive
    clock.now = 12.0  # ids[1], ids[2] idle for 12 s > 10 s
    ok, reply = call(svc, "begin", m.BeginRequest(seed=3))
    assert ok and len(svc.episodes) == 2 and svc.episodes.expired == 2
    assert call(svc, "step", m.StepRequest(episode=ids[1], action=0, seed=0))[1].code == "unknown_episode"
    assert call(svc, "step", m.StepRequest(episode=ids[0], action=0, seed=0))[0]
    # learners that die after begin leak nothing: the table never holds more than its limit
    for k in range(200):
        clock.now += 4.0
        call(svc, "begin", m.BeginRequest(seed=k))
        assert len(svc.episodes) <= 3


def test_interleaved_episodes_are_replayed_by_the_service() -> None:
    """One simulator object, two open episodes: each gives what it would give alone."""
    svc, _ = service(Line("high"))
    a = call(svc, "begin", m.BeginRequest(seed=0))[1].episode
    b = call(svc, "begin", m.BeginRequest(seed=0, initial_state=(2,)))[1].episode
    alone_a, alone_b = Line("high"), Line("high")
    alone_a.begin(None, 0)
    alone_b.begin((2,), 0)
    for z in (3, 1, 6, 2):
        for eid, alone in ((a, alone_a), (b, alone_b)):
            ok, reply = call(svc, "step", m.StepRequest(episode=eid, action=1, seed=z))
            if not ok:  # the episode ended in a failure before
                assert reply.code == "unknown_episode"
                continue
            assert reply.to_transition() == alone.step(1, z)


# -- the learner -----------------------------------------------------------------------------

def two_line_learner(seed: int = 1, **settings) -> tuple[MFRLFalsify, Line, Line]:
    low, high = Line("low"), Line("high")
    s = LearnerSettings(beta=1.0, m_known=3, t_max=10, epsilon=0.9, delta=0.9, **settings)
    return MFRLFalsify([low, high], ["low", "high"], s, seed=seed), low, high


def test_replay_at_a_switch_lands_elsewhere_and_counts_as_high_samples() -> None:
    learner, low, high = two_line_learner(seed=0)  # its first search seed is divisible by 3
    learner.episodes.start_state = (0,)
    s = learner.episodes.start(0, (0,))
    f: list[Step] = []
    for _ in range(3):  # three steps right in the low fidelity: cell 3
        step, _, terminal, _ = learner.sample_and_learn(0, s, learner.K.index(s), 1)
        f.append(step)
        s = step.next_state
    assert s == (3,) and not terminal
    low_steps = list(low.steps)
    seeds = [z for _, z in low_steps]
    assert any(z % 3 == 0 for z in seeds), "pick a seed whose replay in high moves two cells"
    learner._switch(1)
    assert learner.episodes.needs_replay(1)
    s, si, terminal, _ = learner._replay(1, f)
    # high began an episode and took the very same actions and seeds ...
    assert high.calls[0] == ("begin", (0,), learner.episodes.reset_seed)
    assert high.steps == low_steps
    # ... and landed elsewhere: one cell more for every seed divisible by 3
    expected = min(3 + sum(z % 3 == 0 for z in seeds), FAIL)
    assert s == (expected,) and expected != 3
    assert [st.fidelity for st in f] == ["high"] * len(f) and [st.seed for st in f] == seeds[:len(f)]
    assert learner.samples == [3, len(f)]
    assert not learner.episodes.needs_replay(1)
    if not terminal:  # the trajectory goes on from there in high
        step, _, _, _ = learner.sample_and_learn(1, s, si, 0)
        assert step.state == s and high.steps[-1][0] == 0 and learner.samples[1] == len(f) + 1


@pytest.mark.parametrize("mode", ["replay", "end"])
def test_search_replays_at_switches_or_ends_the_trajectory(mode: str) -> None:
    learner, low, high = two_line_learner(episodic_switch=mode)
    result = learner.search((0,), 40)
    # every step of an episodic fidelity is a counted sample of it
    assert result.samples == {"low": len(low.steps), "high": len(high.steps) - result.plausibility_samples}
    shared = {z for _, z in low.steps} & {z for _, z in high.steps}
    if mode == "replay":
        assert shared, "some trajectory switched up mid-way and was replayed in high"
    else:
        assert not shared  # no trajectory was carried into high
    for fs in result.scenarios:  # a trajectory is one episode: its steps chain and share a fidelity
        assert len({st.fidelity for st in fs.steps}) == 1
        assert all(x.next_state == y.state for x, y in zip(fs.steps, fs.steps[1:]))


def test_plausibility_by_replay_counts_every_step() -> None:
    class Never(Line):  # "high" that cannot fail: the replay never reproduces the failure
        def step(self, action: int, seed: int) -> Transition:
            t = super().step(0, seed)
            return Transition(t.next_state, 0.0, False, False, {})

    learner, _, _ = two_line_learner(plausibility_samples=7)
    learner.episodes.start_state = (0,)
    scenario = [Step((x,), 1, (x + 1,), 1.0 if x + 1 == FAIL else 0.0, "low", x + 1 == FAIL, seed=x) for x in range(FAIL)]
    never = Never("high")
    checker = EpisodeCheck(never, "high", learner.episode_begin, 7, seed=1, mode="open-loop")
    assert checker.judge(scenario).open_steps == [FAIL - 1]
    assert checker.samples == 7 * FAIL == len(never.steps)
    assert [c for c in never.calls if c[0] == "begin"] == [("begin", (0,), learner.episodes.reset_seed)] * 7
    assert len({z for _, z in never.steps}) == 7 * FAIL  # fresh seeds, every try
    assert not checker.evidence([scenario]).confirmed and checker.samples == 7 * FAIL  # final

    high = Line("high")
    checker = EpisodeCheck(high, "high", learner.episode_begin, 7, seed=1, mode="open-loop")
    v = checker.judge(scenario)
    assert v.confirmed and v.how == "open-loop"  # six steps right reach the failure in high too
    assert 1 <= checker.samples == len(high.steps) <= FAIL
    # the witness is high fidelity's episode: begun as the campaign's, its own seeds
    assert (v.witness.begin_state, v.witness.begin_seed) == ((0,), learner.episodes.reset_seed)
    assert [(st.action, st.seed) for st in v.witness.steps] == high.steps
    mine = [Step(st.state, st.action, st.next_state, st.reward, "high", st.failure, st.seed) for st in scenario]
    assert checker.judge(mine).how == "sampled"
    assert checker.samples == len(high.steps)  # sampled in high itself: no episode needed


@pytest.mark.slow
def test_a_campaign_can_mix_generative_and_episodic_fidelities() -> None:
    class Counting(EpisodicView):
        steps = 0

        def step(self, action: int, seed: int) -> Transition:
            Counting.steps += 1
            return super().step(action, seed)

    settings = LearnerSettings(r_inc=5.0)  # the example's
    high = Counting(GridWorld(fidelity="high"))
    learner = MFRLFalsify([GridWorld(fidelity="low"), high], ["low", "high"], settings, seed=0)
    result = learner.search((0, 0, 3, 0), 1000)
    assert result.samples["high"] > 0 and result.plausibility_samples > 0 and result.failures
    assert Counting.steps == result.samples["high"] + result.plausibility_samples
    again = MFRLFalsify([GridWorld(fidelity="low"), EpisodicView(GridWorld(fidelity="high"))], ["low", "high"],
                        settings, seed=0).search((0, 0, 3, 0), 1000)
    assert again.comparable() == result.comparable()  # same seed, same run


def test_retrying_simulator_replays_the_open_episode_on_the_instance_that_takes_over() -> None:
    class Dying(Line):
        """Dies (as a killed service looks) at its ``dies_at``-th step; ``forgets`` instead
        answers unknown_episode once (a restarted service, or an idle timeout)."""

        def __init__(self, dies_at: int | None = None, forgets: bool = False) -> None:
            super().__init__("high")
            self.dies_at, self.forgets = dies_at, forgets

        def step(self, action: int, seed: int) -> Transition:
            if self.dies_at is not None and len(self.steps) + 1 == self.dies_at:
                self.calls.append(("died",))
                if self.forgets:
                    self.dies_at = None
                    raise UnknownEpisode("episode 'x' is not open on this instance")
                raise SimulatorUnavailable("simulator line/high/a did not answer 'step'")
            return super().step(action, seed)

    plan = [(1, 3), (0, 4), (1, 5), (1, 6), (0, 7)]
    alone = Line("high")
    alone.begin(None, 11)
    expected = [alone.step(a, z) for a, z in plan]
    for forgets in (False, True):
        first = Dying(dies_at=4, forgets=forgets)
        instances = iter([first] if forgets else [first, Line("high")])
        logs: list[str] = []
        sim = RetryingSimulator(lambda: next(instances), retry_for=5.0, pause=0.0, log=logs.append)
        sim.begin(None, 11)
        assert [sim.step(a, z) for a, z in plan] == expected
        taker = sim.sim
        assert (taker is first) == forgets
        # the instance that took over began the episode again and replayed its first 3 steps
        assert taker.calls[-6:] == [("begin", None, 11), *(("step", a, z) for a, z in plan[:3]),
                                    *(("step", a, z) for a, z in plan[3:])]
        assert sim.replayed_steps == 3 and any("replayed the open episode (3 steps)" in x for x in logs)
    never = RetryingSimulator(lambda: Dying(dies_at=1), retry_for=0.0, log=lambda _: None)
    never.begin(None, 0)
    with pytest.raises(SimulatorUnavailable):
        never.step(1, 1)


def test_the_episodic_worked_example_of_protocol_md_is_what_the_code_sends() -> None:
    """PROTOCOL.md section 9.3 shows bytes; they must stay the bytes of this implementation."""
    import re
    from pathlib import Path

    text = (Path(m.__file__).parent / "PROTOCOL.md").read_text()
    example = text[text.index("### 9.3 Worked example"):text.index("### 9.4")]
    blocks = [bytes.fromhex(b.replace("\n", " ")) for b in re.findall(r"```\n([0-9a-f \n]+)```", example)]
    begin, begun, step, stepped, end, ended = blocks
    eid = "5d41402abc4b2a76b9719d911017c592"
    svc = SimulatorService(EpisodicView(GridWorld("high")), instance="x", episodes=EpisodeTable(new_id=lambda: eid))
    assert m.encode_request(m.BeginRequest(seed=5, initial_state=(1, 3, 2, 3))) == begin
    assert svc.handle("begin", begin) == (True, begun)
    assert m.encode_request(m.StepRequest(episode=eid, action=1, seed=5)) == step
    assert svc.handle("step", step) == (True, stepped)
    assert m.decode_reply(stepped).to_transition() == GridWorld("high").sample((1, 3, 2, 3), 1, 5)
    assert m.encode_request(m.EndRequest(episode=eid)) == end
    assert svc.handle("end", end) == (True, ended)
    ok, error = svc.handle("step", step)
    assert not ok and m.decode_reply(error).code == "unknown_episode"
    assert m.decode_reply(error).message in example.replace("5d41...c592", eid).replace("\n", " ")


def test_the_hf_budget_holds_for_episode_replays_and_plausibility_replays() -> None:
    s = LearnerSettings(beta=1.0, m_known=3, t_max=10, epsilon=0.9, delta=0.9)
    for budget in (7, 40):
        low, high = Line("low"), Line("high")
        result = MFRLFalsify([low, high], ["low", "high"], s, seed=1, hf_budget=budget).search((0,), 400)
        hf = result.samples["high"] + result.plausibility_samples
        assert hf == len(high.steps) <= budget  # every high step counted, none beyond the budget
        assert result.stopped_on == "hf_budget"


def test_random_search_and_unidirectional_step_episodes() -> None:
    from mfrl.learner.baselines import RandomSearch, UnidirectionalMF

    high = Line("high")
    result = RandomSearch(high, "high", LearnerSettings(t_max=10), seed=2).search((0,), 30)
    assert result.samples == {"high": len(high.steps)} and result.plausibility_samples == 0
    assert sum(c[0] == "begin" for c in high.calls) == 30  # one episode per trajectory
    assert result.failures and all(fs.confirmed for fs in result.scenarios)
    low, high = Line("low"), Line("high")
    s = LearnerSettings(beta=1.0, m_known=3, t_max=10, epsilon=0.9, delta=0.9)
    result = UnidirectionalMF([low, high], ["low", "high"], s, seed=1).search((0,), 60)
    assert result.samples == {"low": len(low.steps), "high": len(high.steps) - result.plausibility_samples}
    assert result.samples["high"] > 0


def test_the_conformance_checker_catches_episodes_that_do_not_follow_their_seeds() -> None:
    from mfrl.services.conformance import check_simulator

    assert check_simulator(Line("high")).ok

    class Drifting(Line):  # its randomness carries over from one episode to the next
        calls_made = 0

        def step(self, action: int, seed: int) -> Transition:
            Drifting.calls_made += 1
            return super().step(action, seed + Drifting.calls_made)

    report = check_simulator(Drifting("high"), n_starts=3)
    assert not report.ok
    # the problem names the step, its action and seed, and both transitions it gave
    problem = next(p for p in report.problems if p.startswith("episode of begin seed"))
    assert re.search(r"step \d+ \(action \d+, seed \d+\) gave Transition\(.*\) then Transition\(.*\) for the same "
                     r"seeds; is all randomness drawn from the seeds\?", problem), problem

    class Lenient(Line):  # accepts any action
        def step(self, action: int, seed: int) -> Transition:
            return super().step(min(max(action, 0), 1), seed)

    report = check_simulator(Lenient("high"), n_starts=2)
    assert any("step accepted the out-of-range action -1" in p for p in report.problems)
