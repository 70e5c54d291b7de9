"""The Gymnasium adapter made right: wrappers respected, hidden state detected, continuous
observations through a declared discretisation, failure states of several components."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from mfrl.protocol.errors import ConfigError, InvalidRequest, SimulatorError  # noqa: E402
from mfrl.protocol.simulator import StateSpace  # noqa: E402
from mfrl.services.conformance import check_simulator  # noqa: E402
from mfrl.services.discretize import Bins, FunctionDiscretizer, parse_discretization  # noqa: E402
from mfrl.services.gym_adapter import FailurePredicate, GymSimulator  # noqa: E402


def minus_one(env):
    """FrozenLake with every reward lowered by 1 (the wrapper a user would write)."""
    return gym.wrappers.TransformReward(env, lambda r: r - 1.0)


def test_the_wrapped_environment_is_stepped() -> None:
    raw = GymSimulator("FrozenLake-v1", {"is_slippery": False})
    wrapped = GymSimulator("FrozenLake-v1", {"is_slippery": False}, wrapper=minus_one,
                           failure=FailurePredicate(states=(5, 7, 11, 12)), reward_range=(-1.0, 0.0))
    through_gym = minus_one(gym.make("FrozenLake-v1", is_slippery=False))
    through_gym.reset(seed=0)
    expected = through_gym.step(1)[1]  # down, from the start: not the goal
    for sim in (raw, wrapped):
        assert sim.begin(None, 0) == (0,)
    assert wrapped.step(1, 5).reward == expected == -1.0
    assert raw.step(1, 5).reward == 0.0
    # a hole: the wrapper's reward, and the user's failure rule (presets do not apply to a wrapper)
    wrapped.begin(None, 0)
    for a in (1, 2):  # down to 4, right into the hole at 5
        t = wrapped.step(a, 0)
    assert t.next_state == (5,) and t.failure and t.reward == -1.0
    with pytest.raises(ConfigError, match="no failure predicate"):
        GymSimulator("FrozenLake-v1", wrapper=minus_one, reward_range=(-1.0, 0.0))
    with pytest.raises(ConfigError, match="reward range is unknown"):
        GymSimulator("FrozenLake-v1", wrapper=minus_one, failure=FailurePredicate(states=(5,)))


def test_the_time_limit_wrapper_ends_an_episode() -> None:
    sim = GymSimulator("FrozenLake-v1", {"is_slippery": False}, wrapper=lambda env: gym.wrappers.TimeLimit(env, 3),
                       failure=FailurePredicate(states=(5, 7, 11, 12)), reward_range=(0.0, 1.0))
    sim.begin(None, 0)
    ts = [sim.step(3, k) for k in range(3)]  # "up" against the wall: stays in cell 0
    assert [t.terminal for t in ts] == [False, False, True] and ts[-1].info["truncated"] is True
    with pytest.raises(InvalidRequest, match="no open episode"):
        sim.step(3, 9)


class Hidden(gym.Env):
    """Cells 0..3 in a row; every fourth step (a counter the observation does not show)
    the move goes the other way. With ``hidden=False`` there is no counter."""

    observation_space = gym.spaces.Discrete(4)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, hidden: bool = True) -> None:
        self.hidden, self.s, self.count = hidden, 0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s, self.count = 0, 0
        return self.s, {}

    def step(self, action):
        self.count += 1
        move = 1 if action == 1 else -1
        if self.hidden and self.count % 4 == 0:
            move = -move
        self.s = int(np.clip(self.s + move, 0, 3))
        return self.s, float(self.s == 3), False, False, {}


gym.register("MfrlHidden-v0", entry_point=Hidden)


def test_hidden_state_is_reported() -> None:
    options = dict(failure=FailurePredicate(states=(3,)), reward_range=(0.0, 1.0))
    hidden = GymSimulator("MfrlHidden-v0", {"hidden": True}, **options)
    checks, problems = hidden.hidden_state_problems(episodes=10)
    assert problems and "hidden state" in problems[0] and checks > len(problems)
    plain = GymSimulator("MfrlHidden-v0", {"hidden": False}, **options)
    checks, problems = plain.hidden_state_problems(episodes=10)
    assert checks >= 10 and problems == []
    # set-state mode serves the wrong transitions without a word: the episodic default does not
    assert GymSimulator("MfrlHidden-v0", {"hidden": True}, mode="auto", **options).mode == "episodic"
    assert check_simulator(hidden).ok  # episodes are reproducible: the hidden counter is not a problem there


def check_taxi(*extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mfrl.services.cli", "check", "--gym", "Taxi-v4", "--reward-min", "-10",
                           "--reward-max", "20", "--starts", "20", *extra], capture_output=True, text=True, timeout=300)


@pytest.mark.slow
@pytest.mark.parametrize("rule", [["--failure-info-key", "never"], ["--failure-reward-below", "-5"]])
def test_mfrl_sim_check_reports_hidden_state_of_taxi_with_a_fickle_passenger_served_set_state(rule) -> None:
    """Whatever the failure rule: Taxi's natural one (an illegal pick-up or drop-off, -10) ends
    most random episodes within a few steps, before the passenger's fickleness shows; the
    hidden-state check runs the environment's own episodes, without the rule."""
    fickle = ["--gym-kwargs", '{"fickle_passenger": true}']
    out = check_taxi(*fickle, "--gym-mode", "set-state", *rule)
    assert out.returncode == 1 and "hidden state" in out.stdout, out
    out = check_taxi("--gym-mode", "set-state", *rule)  # no fickle passenger: the observation is the state
    assert out.returncode == 0 and "0 problems" in out.stdout, out


def test_mfrl_sim_check_of_fickle_taxi_served_episodic_finds_nothing_to_fix() -> None:
    out = check_taxi("--gym-kwargs", '{"fickle_passenger": true}', "--failure-reward-below", "-5")
    assert out.returncode == 0 and "0 problems" in out.stdout, out  # episodic (the default): no set-state to doubt


# -- discretisation ---------------------------------------------------------------------------

def test_bins_edges_and_out_of_range_observations() -> None:
    bins = Bins([-1.0, 0.0], [1.0, 10.0], [4, 5])  # widths 0.5 and 2
    assert bins.state_space == StateSpace(("cell0", "cell1"), (0, 0), (3, 4))
    assert bins.cell([-1.0, 0.0]) == ((0, 0), False)  # the low bound is in the first cell
    assert bins.cell([1.0, 10.0]) == ((3, 4), False)  # the high bound is in the last cell, not clipped
    assert bins.cell([-0.5, 2.0]) == ((1, 1), False)  # a boundary belongs to the cell above it
    assert bins.cell([np.nextafter(-0.5, -1), np.nextafter(2.0, 0)]) == ((0, 0), False)
    assert bins.cell([0.999, 9.999]) == ((3, 4), False)
    assert bins.cell([1.0001, 5.0]) == ((3, 2), True)  # above high: clipped to the last cell, and said
    assert bins.cell([-7.0, -0.1]) == ((0, 0), True)  # below low: clipped to the first cell
    assert bins.cell(np.array([[0.1], [4.0]], dtype=np.float32)) == ((2, 2), False)  # any shape of 2 values
    with pytest.raises(SimulatorError, match="not finite"):
        bins.cell([float("nan"), 1.0])
    with pytest.raises(SimulatorError, match="3 values, expected 2"):
        bins.cell([0.0, 1.0, 2.0])
    for low, high, n, problem in (([0.0], [0.0], [3], "low < high"), ([0.0], [1.0], [0], "bins >= 1"),
                                  ([0.0], [float("inf")], [3], "finite"), ([0.0, 1.0], [1.0], [2], "same")):
        with pytest.raises(ConfigError, match=problem):
            Bins(low, high, n)


def test_discretisation_is_parsed_from_the_command_line_form() -> None:
    bins = parse_discretization("-1.2:0.6:18, -0.07:0.07:14")
    assert bins.describe() == {"method": "bins", "low": [-1.2, -0.07], "high": [0.6, 0.07], "bins": [18, 14],
                               "out_of_range": "clip"}
    with pytest.raises(ConfigError, match="not LOW:HIGH:BINS"):
        parse_discretization("-1.2:0.6:18,-0.07:0.07")
    with pytest.raises(ConfigError, match="cannot import module .no_such_module."):
        parse_discretization("no_such_module:cells")
    with pytest.raises(ConfigError, match="state_space attribute"):
        parse_discretization("math:floor")


def cells_by_sign(obs):
    return tuple(int(x > 0) for x in np.asarray(obs).reshape(-1))


cells_by_sign.state_space = StateSpace(("pos", "vel"), (0, 0), (1, 1))


def test_a_continuous_environment_is_served_through_a_declared_discretisation() -> None:
    bins = Bins([-1.2, -0.07], [0.6, 0.07], [9, 7])
    sim = GymSimulator("MountainCar-v0", failure=FailurePredicate(terminal_reward_below=10.0), reward_range=(-1, 0),
                       discretize=bins)
    info = sim.info()
    assert info.kind == "episodic" and info.discretization == bins.describe()
    assert info.state_space == bins.state_space
    as_text = GymSimulator("MountainCar-v0", failure=FailurePredicate(terminal_reward_below=10.0),
                           reward_range=(-1, 0), discretize="-1.2:0.6:9,-0.07:0.07:7")  # as a campaign config says it
    assert as_text.info().discretization == bins.describe()
    assert check_simulator(sim, n_starts=5).ok
    # the cell of the first observation is the cell of the environment's reset observation
    obs, _ = gym.make("MountainCar-v0").reset(seed=4)
    assert sim.begin(None, 4) == bins.cell(obs)[0]
    # narrower bounds than the environment's: observations beyond them are clipped, and said
    narrow = GymSimulator("MountainCar-v0", failure=FailurePredicate(terminal_reward_below=10.0),
                          reward_range=(-1, 0), discretize=Bins([-0.5, -0.001], [-0.4, 0.001], [2, 2]))
    narrow.begin(None, 0)
    clipped = [narrow.step(2, k).info.get("obs_clipped", False) for k in range(60)]
    assert any(clipped)
    by_function = GymSimulator("MountainCar-v0", failure=FailurePredicate(states=((1, 1),)), reward_range=(-1, 0),
                               discretize=FunctionDiscretizer(cells_by_sign, "tests:cells_by_sign"))
    assert by_function.info().discretization == {"method": "function", "function": "tests:cells_by_sign"}
    with pytest.raises(ConfigError, match="give a discretisation"):
        GymSimulator("MountainCar-v0", failure=FailurePredicate(reward_below=-2), reward_range=(-1, 0))
    with pytest.raises(ConfigError, match="set-state"):
        GymSimulator("MountainCar-v0", failure=FailurePredicate(reward_below=-2), reward_range=(-1, 0),
                     discretize=bins, mode="set-state")


def test_failure_states_of_several_components() -> None:
    bins = Bins([-1.2, -0.07], [0.6, 0.07], [2, 2])
    options = dict(reward_range=(-1, 0), discretize=bins)
    sim = GymSimulator("MountainCar-v0", failure=FailurePredicate(states=((1, 1),)), **options)
    assert sim.failure.states == ((1, 1),)
    # pushing right long enough reaches the right half moving right: cell (1, 1), a failure
    sim.begin(None, 0)
    ts = []
    for k in range(200):
        ts.append(sim.step(2, k))
        if ts[-1].terminal:
            break
    assert ts[-1].failure and ts[-1].next_state == (1, 1) and not any(t.failure for t in ts[:-1])
    with pytest.raises(ConfigError, match="2 components"):
        GymSimulator("MountainCar-v0", failure=FailurePredicate(states=(1,)), **options)
    with pytest.raises(ConfigError, match="has 3 components"):
        GymSimulator("MountainCar-v0", failure=FailurePredicate(states=((1, 1, 1),)), **options)
    # one-component states keep their short form: "5,7" is the two states 5 and 7
    lake = GymSimulator("FrozenLake-v1", {"is_slippery": False}, failure=FailurePredicate(states=((5, 7),)))
    assert lake.failure.states == ((5,), (7,))


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["sf", "mf", "random"])
def test_episodic_gymnasium_fidelities_run_every_iteration_from_initial_state(algorithm: str) -> None:
    """The old replay mode stopped SF after 0 iterations and failed MF's first low sample."""
    from mfrl.learner.campaign.build import build_simulators, run_campaign
    from mfrl.learner.campaign.config import load_config, with_overrides
    from procs import REPO

    cfg = with_overrides(load_config(REPO / "examples" / "frozenlake" / "frozenlake-mf.toml"), iterations=60)
    cfg = with_overrides(cfg, algorithm=algorithm)
    sims = build_simulators(cfg)
    assert all(sim.info().kind == "episodic" for sim in sims)
    result = run_campaign(cfg, sims)
    assert (result.iterations, result.error, result.initial_state) == (60, None, (0,))
    assert result.scenarios and all(fs.steps[0].state == (0,) for fs in result.scenarios)
    assert result.versions["gymnasium"] == gym.__version__


def test_mfrl_sim_sees_a_generative_simulator_episodic_on_request() -> None:
    def check(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "mfrl.services.cli", "check", *args, "--starts", "3"],
                              capture_output=True, text=True, timeout=300)

    out = check("gridworld", "--fidelity", "high", "--episodic")
    assert out.returncode == 0 and "gridworld/high" in out.stdout and "0 problems" in out.stdout, out
    out = check("--gym", "FrozenLake-v1", "--episodic")
    assert out.returncode == 2 and "episodic already" in out.stderr, out
