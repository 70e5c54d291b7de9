"""The paper's grid world: puddle statistics, the SUT's choices, each reward term."""
import math

import pytest

from mfrl.protocol.errors import InvalidRequest
from mfrl.services.conformance import check_simulator
from mfrl.services.gridworld import GridWorld

N, E, S, W, STAY = range(5)


def test_puddle_success_frequency_within_binomial_bound():
    g = GridWorld("high")  # adversary at (1, 1), a puddle; SUT far from puddles
    n, p = 20_000, 0.2
    moved = sum(g.sample((0, 3, 1, 1), E, seed).next_state[2:] == (2, 1) for seed in range(n))
    sd = math.sqrt(n * p * (1 - p))
    assert abs(moved - n * p) < 4.5 * sd  # a 4.5-sigma band: fails on a wrong probability


def test_custom_puddle_success_and_sut_in_puddle():
    g = GridWorld("high", puddle_success=0.7)
    n = 5000
    moved = sum(g.sample((1, 1, 3, 0), STAY, seed).next_state[:2] != (1, 1) for seed in range(n))
    assert abs(moved / n - 0.7) < 4.5 * math.sqrt(0.7 * 0.3 / n)


def test_low_fidelity_ignores_puddles_in_transitions():
    g = GridWorld("low")
    assert all(g.sample((0, 3, 1, 1), E, seed).next_state == (1, 3, 2, 1) for seed in range(200))


def test_sut_is_myopic_with_documented_tie_break_and_obstacle():
    g = GridWorld("low")  # goal (3, 3)
    assert g.sut_action((0, 0, 3, 0)) == N  # N and E both get closer: N comes first
    assert g.sut_action((0, 0, 0, 1)) == E  # the adversary's cell is an obstacle
    assert g.sut_action((2, 3, 3, 3)) == STAY  # blocked at the goal's door: nothing gets closer
    assert g.sut_action((3, 2, 0, 0)) == N
    assert g.sut_action((3, 3, 0, 0)) == STAY
    g2 = GridWorld("low", goal=(0, 0))
    assert g2.sut_action((2, 2, 3, 3)) == S  # S and W tie: S comes first


def test_off_grid_move_is_a_stay():
    g = GridWorld("low")
    assert g.sample((1, 2, 0, 0), W, 0).next_state[2:] == (0, 0)
    assert g.sample((1, 2, 0, 0), S, 0).next_state[2:] == (0, 0)


def test_each_reward_term():
    g = GridWorld("low")
    # distance only: SUT (0,0)->(0,1), adversary (3,0)->(3,0): distance 3 + 1 = 4
    t = g.sample((0, 0, 3, 0), STAY, 0)
    assert t.next_state == (0, 1, 3, 0) and t.reward == -4.0 and not t.terminal
    # puddle: adversary steps into (2, 1): distance |0-2| + |1-1| = 2, plus -5
    t = g.sample((0, 0, 3, 1), W, 0)
    assert t.next_state == (0, 1, 2, 1) and t.reward == -2.0 - 5.0 and t.info["adversary_in_puddle"]
    # goal: SUT (3,2)->(3,3) with the adversary far away: distance 3 + 3 = 6, plus -25
    t = g.sample((3, 2, 0, 0), STAY, 0)
    assert t.next_state == (3, 3, 0, 0) and t.reward == -6.0 - 25.0 and t.terminal and not t.failure
    # failure: both end in (0, 1): +50, distance 0, terminal
    t = g.sample((0, 0, 1, 1), W, 0)
    assert t.next_state == (0, 1, 0, 1) and t.reward == 50.0 and t.failure and t.terminal
    # reward bounds announce the extremes
    info = g.info()
    assert info.reward_max == 50.0 and info.reward_min == -6.0 - 5.0 - 25.0


def test_failure_on_the_goal_is_a_failure_not_a_goal():
    g = GridWorld("low")
    t = g.sample((3, 2, 2, 3), E, 0)  # SUT goes N to (3,3); adversary goes E to (3,3)
    assert t.failure and t.reward == 50.0


def test_rejects_bad_requests_and_parameters():
    g = GridWorld("high")
    with pytest.raises(InvalidRequest, match="action"):
        g.sample((0, 0, 1, 1), 5, 0)
    with pytest.raises(InvalidRequest, match="state"):
        g.sample((0, 0, 4, 1), 0, 0)
    with pytest.raises(ValueError, match="fidelity"):
        GridWorld("medium")
    with pytest.raises(ValueError, match="not on the"):
        GridWorld("low", puddles=[(5, 5)])


def test_random_starts_obey_the_rejection_rule():
    g = GridWorld("high")
    starts = {g.reset(seed) for seed in range(300)}
    assert len(starts) > 50
    for s in starts:
        assert not g.is_terminal(s) and g.admissible_start(s)
    assert not g.admissible_start((1, 1, 1, 1))  # already a failure
    assert not g.admissible_start((3, 3, 0, 0))  # SUT already at its goal
    assert not g.admissible_start((3, 2, 0, 0))  # SUT one step from its goal, adversary far


@pytest.mark.parametrize("fidelity", ["low", "high"])
def test_grid_world_passes_the_conformance_checker(fidelity):
    report = check_simulator(GridWorld(fidelity))
    assert report.ok, str(report)
    assert report.checks > 100


def test_conformance_checker_catches_a_stateful_simulator():
    class Stateful(GridWorld):
        def __init__(self):
            super().__init__("low")
            self.k = 0

        def sample(self, state, action, seed):
            self.k += 1
            t = super().sample(state, action, seed)
            return t if self.k % 2 else super().sample(t.next_state, action, seed) if not t.terminal else t

    report = check_simulator(Stateful())
    assert not report.ok and any("different transitions" in p for p in report.problems)


# Known answers of the generator, from a 12-line C program (Vigna's splitmix64: add
# 0x9E3779B97F4A7C15, then the two xor-shift-multiply rounds and a final xor-shift; the
# grid world chains it, x_{k+1} = splitmix64(x_k)):
#   seed 0: 16294208416658607535 12035550249420947055 2558736989570252433
#   seed 7: 7191089600892374487 13309476754707697221 11241344834629033336
#   seed 2^64 - 1: 16490336266968443936 6755974106381971767 18159682518515982810
#   uniforms of seed 7: (7191089600892374487 >> 11) / 2^53 = 3511274219185729 / 2^53, then
#   6498767946634617 / 2^53, i.e. 0.38982974839127149 and 0.72150818060497024.
SPLITMIX = {0: [16294208416658607535, 12035550249420947055, 2558736989570252433],
            7: [7191089600892374487, 13309476754707697221, 11241344834629033336],
            2**64 - 1: [16490336266968443936, 6755974106381971767, 18159682518515982810]}


def test_splitmix64_gives_the_published_outputs():
    from mfrl.services.gridworld import splitmix64, uniforms
    for seed, outputs in SPLITMIX.items():
        x, got = seed, []
        for _ in range(3):
            x = splitmix64(x)
            got.append(x)
        assert got == outputs, seed
    assert uniforms(7, 2) == [3511274219185729 / 2**53, 6498767946634617 / 2**53]
    assert uniforms(7 + 2**64, 1) == uniforms(7, 1)  # seeds are taken modulo 2^64


def test_puddles_use_the_first_uniform_for_the_sut_and_the_second_for_the_adversary():
    # seed 7 draws u_sut = 0.390, u_adv = 0.722. Both agents in puddles: SUT (1, 1) heads
    # N to (1, 2), the adversary (2, 2) moves N to (2, 3); a puddle lets a move through
    # when u < puddle_success.
    for success, nxt, reward in ((0.2, (1, 1, 2, 2), -2.0 - 5.0),   # both stay
                                 (0.5, (1, 2, 2, 2), -1.0 - 5.0),   # only the SUT moves
                                 (0.8, (1, 2, 2, 3), -2.0)):        # both move
        t = GridWorld("high", puddle_success=success).sample((1, 1, 2, 2), N, 7)
        assert (t.next_state, t.reward, t.terminal) == (nxt, reward, False), success


def test_random_start_of_seed_0_is_the_third_draw():
    # draws of seed 0 mod 256 = 175, 111, 145: (3, 3, 2, 2) and (3, 3, 2, 1) have the SUT
    # at its goal (rejected), (1, 0, 1, 2) is admissible
    assert GridWorld("high").reset(0) == (1, 0, 1, 2)


def test_adjacent_is_not_a_failure_and_the_goal_ends_the_episode():
    # without the dead-end terminal: (0, 1, 0, 0) below is a dead end (tests/test_dead_end.py)
    g = GridWorld("low", dead_end_terminal=False)
    for adjacent in ((0, 0, 1, 0), (0, 0, 0, 1), (2, 3, 3, 3), (3, 2, 3, 3)):
        assert not g.is_failure(adjacent) and not g.is_terminal(adjacent), adjacent
    assert g.is_failure((1, 2, 1, 2)) and g.is_terminal((1, 2, 1, 2))
    assert g.is_terminal((3, 3, 2, 3)) and not g.is_failure((3, 3, 2, 3))
    # SUT (3, 2) steps N onto its goal, the adversary next to it stays: terminal, not a failure;
    # distance |3-2| + |3-2| = 2, adversary in the puddle (2, 2): -2 - 5 - 25
    t = g.sample((3, 2, 2, 2), STAY, 0)
    assert (t.next_state, t.reward, t.terminal, t.failure) == ((3, 3, 2, 2), -32.0, True, False)
    # the adversary next to the SUT blocks its way: SUT (0, 0) cannot go E into (1, 0), goes N;
    # the adversary moves W into (0, 0), which the SUT just left: they do not meet
    t = g.sample((0, 0, 1, 0), W, 0)
    assert (t.next_state, t.reward, t.failure, t.terminal) == ((0, 1, 0, 0), -1.0, False, False)
    # the adversary steps where the SUT goes: a failure
    t = g.sample((0, 0, 1, 1), W, 0)
    assert t.next_state == (0, 1, 0, 1) and t.failure and t.terminal


def test_distance_weight_scales_the_distance_term_and_the_bounds():
    g = GridWorld("low", distance_weight=2.5)
    t = g.sample((0, 0, 3, 0), STAY, 0)  # distance 4 after the SUT's move N
    assert t.reward == -10.0
    assert g.info().reward_min == -2.5 * 6 - 5.0 - 25.0 and g.info().reward_max == 50.0


def test_parameters_defaults_and_checks():
    from mfrl.services.gridworld import GridWorldParams

    assert GridWorld().params == GridWorldParams()  # the documented defaults are the constructor's
    assert GridWorldParams() == GridWorldParams(
        size=4, goal=(3, 3), puddles=((1, 1), (1, 2), (2, 1), (2, 2)), puddle_success=0.2, distance_weight=1.0,
        puddle_penalty=-5.0, goal_penalty=-25.0, failure_reward=50.0, initial_state=None, horizon=20)
    assert GridWorld().fidelity == "high"
    with pytest.raises(ValueError, match="size must be at least 2, got 1"):
        GridWorld("low", size=1, goal=(0, 0), puddles=[])
    assert GridWorld("low", size=2, goal=(1, 1), puddles=[]).info().state_space.high == (1, 1, 1, 1)
    for bad in (-0.1, 1.1):
        with pytest.raises(ValueError, match="puddle_success must be in"):
            GridWorld("high", puddle_success=bad)
    for edge in (0.0, 1.0):
        assert GridWorld("high", puddle_success=edge).params.puddle_success == edge
    with pytest.raises(ValueError, match=r"initial_state \(0, 0, 4, 0\) is not a state of this grid"):
        GridWorld("low", initial_state=(0, 0, 4, 0))
    for off in ((4, 0), (0, 4)):
        with pytest.raises(ValueError, match="not on the"):
            GridWorld("low", goal=off)
    g = GridWorld("low", initial_state=(0, 0, 3, 3))
    assert g.reset(5) == (0, 0, 3, 3) and g.reset(6) == (0, 0, 3, 3)
    # positive penalties do not lower the announced minimum: only the distance term does
    assert GridWorld("low", puddle_penalty=2.0, goal_penalty=3.0).info().reward_min == -6.0
    assert GridWorld("low", failure_reward=-1.0).info().reward_max == 0.0


def test_sut_goes_west_when_only_west_gets_closer():
    g = GridWorld("low", goal=(0, 0), puddles=[])
    assert g.sut_action((2, 0, 3, 3)) == W
    assert g.sut_action((0, 2, 3, 3)) == S
    assert g.sut_action((0, 2, 0, 1)) == STAY  # S is blocked, E and N lead away: it waits


def test_admissible_starts_need_a_failure_within_the_horizon():
    """2x2 grid, goal (1, 1), no puddles; SUT (0, 0), adversary (1, 0). The SUT goes N to
    (0, 1) (E is blocked). No adversary move reaches (0, 1) at once; if it steps N onto the
    goal (1, 1), the SUT, blocked, stays at (0, 1), and the adversary's W meets it: two steps.
    Any other first move lets the SUT reach its goal or leaves it out of reach."""
    state = (0, 0, 1, 0)
    for horizon, admissible in ((1, False), (2, True), (3, True)):
        g = GridWorld("low", size=2, goal=(1, 1), puddles=[], horizon=horizon)
        assert g.admissible_start(state) is admissible, horizon
    assert GridWorld("low").admissible_start((1, 1, 1, 1)) is False  # terminal: a bool all the same
    with pytest.raises(ValueError, match="horizon must be at least 1, got 0"):
        GridWorld("low", size=2, goal=(1, 1), puddles=[], horizon=0)


def test_the_deterministic_claim_of_each_fidelity():
    # low: one outcome per action; high: a draw matters only with puddles and 0 < success < 1
    assert GridWorld("low").info().deterministic is True
    assert GridWorld("high").info().deterministic is False
    assert GridWorld("high", puddle_success=0.5).info().deterministic is False
    for edge in (0.0, 1.0):  # every agent in a puddle always held / never held
        assert GridWorld("high", puddle_success=edge).info().deterministic is True, edge
    assert GridWorld("high", puddles=[]).info().deterministic is True


def test_a_uniform_equal_to_puddle_success_holds_the_agent():
    """A puddle lets a move through when u < puddle_success, so u == puddle_success holds.
    Seed 7 draws u_sut = 3511274219185729 / 2^53 and u_adv = 6498767946634617 / 2^53 (the
    known answers above). SUT (1, 1) heads N to (1, 2); the adversary (2, 2) moves N to (2, 3)."""
    u_sut, u_adv = 3511274219185729 / 2**53, 6498767946634617 / 2**53
    t = GridWorld("high", puddle_success=u_sut).sample((1, 1, 2, 2), N, 7)
    assert t.next_state == (1, 1, 2, 2)  # u_sut == success: held; u_adv > success: held
    t = GridWorld("high", puddle_success=u_adv).sample((1, 1, 2, 2), N, 7)
    assert t.next_state == (1, 2, 2, 2)  # u_sut < success: moves; u_adv == success: held
    t = GridWorld("high", puddle_success=math.nextafter(u_adv, 1.0)).sample((1, 1, 2, 2), N, 7)
    assert t.next_state == (1, 2, 2, 3)  # just above both: both move


def test_reset_gives_up_after_its_draws_with_a_clear_error():
    """Seed 0's first admissible start is its third draw (see above): with 3 draws allowed it
    is found, with 2 reset gives up and says so."""
    g = GridWorld("high")
    assert GridWorld.RESET_DRAWS == 100_000
    g.RESET_DRAWS = 3
    assert g.reset(0) == (1, 0, 1, 2)
    g.RESET_DRAWS = 2
    with pytest.raises(InvalidRequest, match="no admissible initial state found on this grid"):
        g.reset(0)


def test_a_start_whose_sut_reaches_its_goal_at_once_is_not_admissible():
    """2x2 grid, goal (1, 1), no puddles; SUT (0, 1), adversary (0, 0). The SUT's E reaches
    the goal (its N is off the grid); the adversary can reach (0, 1), (1, 0) or stay, never
    (1, 1): every outcome ends at the goal without a failure, whatever the horizon."""
    for horizon in (1, 2, 20):
        g = GridWorld("low", size=2, goal=(1, 1), puddles=[], horizon=horizon)
        assert g.admissible_start((0, 1, 0, 0)) is False, horizon
    assert GridWorld("low").admissible_start((3, 2, 0, 0)) is False  # one step from the goal, adversary far



def test_render_scenario_stops_at_the_failure_and_marks_it(tmp_path):
    """Default low grid. SUT (0, 0) heads N to (0, 1); the adversary (1, 1) steps W into it: a
    failure at (0, 1) after one step, so the two steps after it are not taken. Text, y = 3 on top:
    the goal G (3, 3), puddles ~ on the centre block, the adversary's start A on the puddle
    (1, 1), the SUT's start S (0, 0), the meeting X (0, 1)."""
    png = str(tmp_path / "g.png")
    drawn = GridWorld("low").render_scenario((0, 0, 1, 1), [(W, 0), (N, 0), (E, 0)], 0, png)
    assert {k: drawn[k] for k in ("path", "states", "text")} == {
        "path": png, "states": [(0, 0, 1, 1), (0, 1, 0, 1)], "text": ". . . G\n. ~ ~ .\nX A ~ .\nS . . ."}
    # the picture: steps numbered, puddles and the failure's step in the legend, the legend beside the grid
    assert drawn["drawn"] == {"legend": ["SUT", "adversary", "puddle", "SUT's goal",
                                         "failure (step 1)"],
                              "steps": {"SUT": ["0", "1"], "adversary": ["0", "1"]}, "legend_outside_grid": True}


def test_a_cell_visited_again_lists_each_step_and_a_longer_failure_looks_longer(tmp_path):
    """Low grid, no dead-end terminal: the SUT (0, 0) goes N three times; the adversary (3, 0)
    stays twice at (3, 0), so its cell lists steps 0, 1 and 2; the last state is step 3."""
    g = GridWorld("low", dead_end_terminal=False)
    drawn = g.render_scenario((0, 0, 3, 0), [(STAY, 1), (STAY, 2), (W, 3)], 0, str(tmp_path / "g.png"))["drawn"]
    assert drawn["steps"] == {"SUT": ["0", "1", "2", "3"], "adversary": ["0,1,2", "3"]}
    assert "failure (step 3)" not in drawn["legend"] and drawn["legend_outside_grid"]


def test_text_paths_marks_both_paths(tmp_path):
    """Low grid, no dead-end terminal, SUT (0, 0), adversary (3, 0): STAY, STAY, W. The SUT goes
    N, N, N (N and E tie each time, N first) to (0, 3); the adversary stays twice at (3, 0) and
    steps W to (2, 0). Its start A covers its own path mark at (3, 0); no failure: no X."""
    g = GridWorld("low", dead_end_terminal=False)
    drawn = g.render_scenario((0, 0, 3, 0), [(STAY, 1), (STAY, 2), (W, 3)], 0, str(tmp_path / "g.png"))
    assert drawn["states"] == [(0, 0, 3, 0), (0, 1, 3, 0), (0, 2, 3, 0), (0, 3, 2, 0)]
    assert drawn["text"] == "s . . G\ns ~ ~ .\ns ~ ~ .\nS . a A"
    # one state, already a failure at (1, 2): its X covers S and A
    assert g.text_paths([(1, 2, 1, 2)]) == ". . . G\n. X ~ .\n. ~ ~ .\n. . . ."
    # a 2x2 grid without puddles, goal (0, 1): SUT (1, 0) E of the adversary (0, 0), no path
    assert GridWorld("low", size=2, goal=(0, 1), puddles=[]).text_paths([(1, 0, 0, 0)]) == "G .\nA S"


def test_the_png_draws_puddles_goal_both_paths_and_the_failure(tmp_path, monkeypatch):
    """The figure of the failure above (SUT (0, 0) -> (0, 1), adversary (1, 1) -> (0, 1)), read
    back before it is closed: a 5.6x4-inch, 100-dpi PNG (560 x 400 pixels); cells are unit squares
    centred on integer coordinates; the SUT's path is drawn 0.08 below-left of the cell centres,
    the adversary's 0.08 above-right, so that shared cells show both."""
    import struct

    import matplotlib
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_rgba

    figures = []
    real_close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig: (figures.append(fig), real_close(fig)))
    matplotlib.use("pdf")  # the renderer must pick its own backend (no display)
    png = tmp_path / "g.png"
    GridWorld("low").render_scenario((0, 0, 1, 1), [(W, 0)], 0, str(png))
    assert matplotlib.get_backend().lower() == "agg"
    assert struct.unpack(">II", png.read_bytes()[16:24]) == (560, 400)  # the PNG header's width, height
    [fig] = figures
    assert tuple(fig.get_size_inches()) == (5.6, 4.0)  # wider than tall: the legend sits right of the grid
    assert fig.subplotpars.left != matplotlib.rcParams["figure.subplot.left"]  # the layout was tightened
    [ax] = fig.axes
    cells = [(p.get_xy(), p.get_width(), p.get_height(), p.get_facecolor()) for p in ax.patches]
    puddle, goal = to_rgba("#9ecae1", 0.6), to_rgba("#a1d99b")
    assert cells == [((0.5, 0.5), 1, 1, puddle), ((0.5, 1.5), 1, 1, puddle), ((1.5, 0.5), 1, 1, puddle),
                     ((1.5, 1.5), 1, 1, puddle), ((2.5, 2.5), 1, 1, goal)]
    labels = [(t.get_text(), tuple(map(float, t.xy)), t.get_fontsize(), t.get_ha(), t.get_color()) for t in ax.texts]
    assert labels == [("0", (-0.08, -0.08), 7.0, "right", "tab:blue"), ("1", (-0.08, 0.92), 7.0, "right", "tab:blue"),
                      ("0", (1.08, 1.08), 7.0, "left", "tab:red"), ("1", (0.08, 1.08), 7.0, "left", "tab:red")]
    lines = [(list(map(float, ln.get_xdata())), list(map(float, ln.get_ydata())), ln.get_color(), ln.get_marker(),
              ln.get_linestyle(), ln.get_markersize(), ln.get_markeredgewidth(), ln.get_label()) for ln in ax.lines]
    assert lines == [([-0.08, -0.08], [-0.08, 0.92], "tab:blue", "o", "-", 4.0, 1.0, "SUT"),
                     ([1.08, 0.08], [1.08, 1.08], "tab:red", "o", "-", 4.0, 1.0, "adversary"),
                     ([0.0], [1.0], "k", "x", "None", 14.0, 3.0, "failure (step 1)")]
    assert ax.get_xlim() == (-0.5, 3.5) and ax.get_ylim() == (-0.5, 3.5)
    assert list(ax.get_xticks()) == [0, 1, 2, 3] and list(ax.get_yticks()) == [0, 1, 2, 3]
    grid = ax.xaxis.get_gridlines()[0]
    assert grid.get_visible() and grid.get_alpha() == 0.3 and ax.get_aspect() == 1.0
    legend = ax.get_legend()
    assert [t.get_text() for t in legend.get_texts()] == ["SUT", "adversary",
                                                          "puddle", "SUT's goal", "failure (step 1)"]
    assert legend._loc == 2 and legend.get_texts()[0].get_fontsize() == 7.0  # 2: "upper left" ...
    assert legend.get_title().get_text() == "numbers: steps"
    assert legend.get_window_extent().x1 <= fig.bbox.x1  # and inside the picture
    assert tuple(legend.get_bbox_to_anchor().transformed(ax.transAxes.inverted()).p0) == pytest.approx((1.02, 1.0))
    assert legend.get_window_extent().x0 >= ax.get_window_extent().x1  # beside the grid, over no cell
    assert (ax.get_title(), ax.title.get_fontsize()) == (
        "grid world (low fidelity): SUT (blue) vs adversary (red)", 8.0)
    assert plt.get_fignums() == []


def test_the_png_of_a_path_without_failure_has_no_cross(tmp_path, monkeypatch):
    """3x3 grid, goal (2, 0) (x and y differ), no puddles; SUT (0, 0) heads E to (1, 0), the
    adversary (2, 2) stays: no failure. Drawing it warns about nothing."""
    import warnings

    import matplotlib.pyplot as plt

    figures = []
    real_close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig: (figures.append(fig), real_close(fig)))
    g = GridWorld("high", dead_end_terminal=False, size=3, goal=(2, 0), puddles=[])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g.render_scenario((0, 0, 2, 2), [(STAY, 0)], 0, str(tmp_path / "g.png"))
    [ax] = figures[0].axes
    assert [(p.get_xy(), p.get_width(), p.get_height()) for p in ax.patches] == [((1.5, -0.5), 1, 1)]
    assert [t.get_text() for t in ax.texts] == ["0", "1", "0,1"]  # the adversary stays: both its steps in one cell
    assert [ln.get_label() for ln in ax.lines] == ["SUT", "adversary"]
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [
        "SUT", "adversary", "SUT's goal"]  # no puddles here: none in the legend
    assert list(map(float, ax.lines[0].get_xdata())) == [-0.08, 0.92]
    assert ax.get_xlim() == (-0.5, 2.5) and list(ax.get_xticks()) == [0, 1, 2]
    assert ax.get_title() == "grid world (high fidelity): SUT (blue) vs adversary (red)"
