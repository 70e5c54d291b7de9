"""isPlausible: a failure relying on a transition the high fidelity cannot make is rejected."""
from mfrl.learner.knowledge import Knowledge, StateIndex
from mfrl.learner.mfrl import MFRLFalsify
from mfrl.learner.plausibility import PlausibilityChecker
from mfrl.learner.results import Step
from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.simulator import SimulatorInfo, StateSpace, Transition
from mfrl.services.gridworld import uniforms


class Teleport:
    """(t,): action 0 walks t -> t + 1, failure on reaching 3. Action 1 at t = 0 jumps
    straight to the failure state 9 in low fidelity only; in high it is a plain step.
    With ``coin`` set, high fidelity's action 0 at t = 1 succeeds with probability 0.3
    (else stays)."""

    def __init__(self, fidelity, coin=False):
        self.fidelity, self.coin = fidelity, coin
        self.calls = 0

    def info(self):
        return SimulatorInfo("teleport", self.fidelity, StateSpace(("t",), (0,), (9,)), 2, 0.0, 10.0)

    def reset(self, seed):
        return (0,)

    def sample(self, state, action, seed):
        self.calls += 1
        t = state[0]
        if action == 1 and t == 0 and self.fidelity == "low":
            nxt = 9
        elif self.coin and self.fidelity == "high" and t == 1 and action == 0:
            nxt = 2 if uniforms(seed, 1)[0] < 0.3 else 1
        else:
            nxt = min(t + 1, 9)
        failure = nxt in (3, 9)
        return Transition((nxt,), 10.0 if failure else 0.0, terminal=failure, failure=failure)


def checker(high, max_samples=20):
    states = StateIndex()
    for t in range(10):
        states.add((t,))
    knowledge = Knowledge(2, m=12)
    return PlausibilityChecker(high, "high", knowledge, states, max_samples, seed=7), knowledge


def test_transition_impossible_in_high_fidelity_is_rejected():
    high = Teleport("high")
    check, _ = checker(high)
    teleport = [Step((0,), 1, (9,), 10.0, "low", failure=True)]
    assert check.check(teleport) == [0]
    assert check.samples == 20  # it tried every allowed sample before rejecting
    genuine = [Step((0,), 0, (1,), 0.0, "low"), Step((1,), 0, (2,), 0.0, "low"),
               Step((2,), 0, (3,), 10.0, "low", failure=True)]
    assert check.check(genuine) == []
    assert check.samples == 23  # one sample per deterministic transition


def test_steps_sampled_or_observed_in_high_fidelity_cost_no_samples():
    high = Teleport("high")
    check, knowledge = checker(high)
    assert check.check([Step((0,), 1, (1,), 0.0, "high")]) == []
    knowledge.update(4, 0, 5, 0.0, False)  # high fidelity has seen (4) -0-> (5)
    assert check.check([Step((4,), 0, (5,), 0.0, "low")]) == []
    assert check.samples == 0 and high.calls == 0


def test_rare_stochastic_transition_is_found_and_verdicts_are_cached():
    high = Teleport("high", coin=True)
    check, _ = checker(high)
    step = Step((1,), 0, (2,), 0.0, "low")
    assert check.check([step]) == []
    used = check.samples
    assert 1 <= used <= 20
    assert check.check([step]) == [] and check.samples == used  # cached draws: no new samples
    # a verdict does not depend on when it is asked: a fresh checker gives the same answer
    check2, _ = checker(Teleport("high", coin=True))
    assert check2.check([step]) == [] and check2.samples == used


def test_mf_search_keeps_genuine_failures_and_rejects_low_fidelity_artefacts():
    low, high = Teleport("low"), Teleport("high")
    learner = MFRLFalsify([low, high], ["low", "high"], LearnerSettings(epsilon=1.0, delta=0.5), seed=1)
    result = learner.search((0,), 40)
    verdicts = {tuple((s.state[0], s.action, s.next_state[0]) for s in f.steps): f.plausible
                for f in result.failures}
    assert verdicts[((0, 1, 9),)] is False
    genuine = [k for k, ok in verdicts.items() if k[-1][2] == 3]
    assert genuine and all(verdicts[k] for k in genuine)
    assert result.first_failure_high_fidelity_samples is not None
    assert result.plausibility_samples == learner.plausibility.samples > 0
