"""The paper's grid world (Section IV): an adversary tries to intercept a myopic SUT.

State ``(sut_x, sut_y, adv_x, adv_y)``. The learner's action moves the adversary one cell
north, east, south, west, or stays; a move off the grid is a stay. The system under test
(SUT) moves at the same time, myopically (see ``sut_action``).

Fidelities differ only in transitions: in ``high`` fidelity an agent standing in a puddle
reaches the cell it aims for with probability ``puddle_success`` and otherwise stays; in
``low`` fidelity puddles do not affect transitions (they still cost the adversary reward).

Decisions where the paper is silent (all are parameters where that makes sense):

* distance is Manhattan distance, for the SUT's choice and the adversary's penalty;
* the SUT picks, among the moves N, E, S, W, stay that stay on the grid and do not enter
  the adversary's current cell, the one whose target is nearest its goal, ties broken in
  that order (so it never walks into the adversary, and swapping cells cannot happen);
* failure: both agents end the step in the same cell;
* reward per step: ``-distance_weight * dist(sut', adv')``, ``puddle_penalty`` if the
  adversary ends in a puddle, ``goal_penalty`` if the SUT reaches its goal without a
  failure, ``failure_reward`` on a failure;
* terminal: failure, the SUT at its goal, or - the paper's third condition, "reaching some
  state where failure cannot occur" - a *dead end*: a state from which no adversary action
  sequence of at most ``horizon`` steps can end in a failure under this fidelity's possible
  outcomes (low: its one outcome per action; high: each agent in a puddle may move or be
  held, so up to four outcomes). A state carries no clock, so the horizon is the fidelity's
  own (default 20 = the paper's t_max), not the trajectory's remaining steps. The set is
  computed exactly, once per simulator, by backward induction over all states, and
  cached. ``dead_end_terminal = False`` turns it off (the learner still enforces ``t_max``);
  a dead end is terminal, never a failure, and its step's info says ``dead_end``;
* default layout: 4x4, goal (3, 3), puddles on the centre 2x2 block, which every path
  of the adversary across the grid and most SUT paths must reckon with;
* randomness: two uniforms per step drawn from the sample's seed with splitmix64 (fast,
  and the same in any language);
* every step's ``info`` carries ``robustness``: the Manhattan distance between the SUT and the
  adversary after the step (0 at a failure; PROTOCOL.md section 1), which the cross-entropy
  baseline ranks trajectories by;
* ``info`` says ``deterministic`` for the low fidelity (and for a high fidelity without
  puddles or with ``puddle_success`` 0 or 1, where no draw matters).
"""
from __future__ import annotations

from dataclasses import dataclass

from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.simulator import SimulatorInfo, State, StateSpace, Transition

MOVES: tuple[tuple[int, int], ...] = ((0, 1), (1, 0), (0, -1), (-1, 0), (0, 0))
ACTION_NAMES = ("north", "east", "south", "west", "stay")
FIDELITIES = ("low", "high")

_MASK64 = (1 << 64) - 1


def splitmix64(x: int) -> int:
    """One step of splitmix64: a well-mixed 64-bit output for a 64-bit input."""
    x = (x + 0x9E3779B97F4A7C15) & _MASK64
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK64
    return x ^ (x >> 31)


def uniforms(seed: int, n: int) -> list[float]:
    """``n`` uniforms in [0, 1) derived from ``seed`` (53-bit resolution)."""
    out, x = [], seed & _MASK64
    for _ in range(n):
        x = splitmix64(x)
        out.append((x >> 11) / float(1 << 53))
    return out


def manhattan(ax: int, ay: int, bx: int, by: int) -> int:
    return abs(ax - bx) + abs(ay - by)


def on_grid(x: int, y: int, size: int) -> bool:
    return 0 <= x < size and 0 <= y < size


def clip(x: int, y: int, size: int) -> tuple[int, int]:
    """A move off the ``size`` x ``size`` grid is a stay: clipping a one-cell move does exactly that."""
    n = size - 1
    return min(max(x, 0), n), min(max(y, 0), n)


@dataclass(frozen=True)
class GridWorldParams:
    size: int = 4
    goal: tuple[int, int] = (3, 3)
    puddles: tuple[tuple[int, int], ...] = ((1, 1), (1, 2), (2, 1), (2, 2))
    puddle_success: float = 0.2
    distance_weight: float = 1.0
    puddle_penalty: float = -5.0
    goal_penalty: float = -25.0
    failure_reward: float = 50.0
    initial_state: tuple[int, int, int, int] | None = None
    horizon: int = 20  # a failure must be reachable within it: random starts, dead ends
    dead_end_terminal: bool = True  # a state from which no failure is reachable is terminal
    failure_distance: int = 0  # a failure: the agents within this Manhattan distance (0: the same cell, the paper's)


class GridWorld:
    """One fidelity of the grid world, as a generative model (implements ``Simulator``)."""

    RESET_DRAWS = 100_000  # random draws ``reset`` makes before it gives up

    def __init__(
        self,
        fidelity: str = "high",
        size: int = 4,
        goal: tuple[int, int] | list[int] = (3, 3),
        puddles: tuple | list | None = None,
        puddle_success: float = 0.2,
        distance_weight: float = 1.0,
        puddle_penalty: float = -5.0,
        goal_penalty: float = -25.0,
        failure_reward: float = 50.0,
        initial_state: tuple | list | None = None,
        horizon: int = 20,
        dead_end_terminal: bool = True,
        failure_distance: int = 0,
    ) -> None:
        if fidelity not in FIDELITIES:
            raise ValueError(f"gridworld fidelity must be one of {FIDELITIES}, got {fidelity!r}")
        if size < 2:
            raise ValueError(f"gridworld size must be at least 2, got {size}")
        if not 0.0 <= puddle_success <= 1.0:
            raise ValueError(f"puddle_success must be in [0, 1], got {puddle_success}")
        default = GridWorldParams()
        puddles = default.puddles if puddles is None else puddles
        self.fidelity = fidelity
        self.params = GridWorldParams(
            size=int(size),
            goal=tuple(int(v) for v in goal),  # type: ignore[arg-type]
            puddles=tuple(tuple(int(v) for v in p) for p in puddles),  # type: ignore[misc]
            puddle_success=float(puddle_success),
            distance_weight=float(distance_weight),
            puddle_penalty=float(puddle_penalty),
            goal_penalty=float(goal_penalty),
            failure_reward=float(failure_reward),
            initial_state=None if initial_state is None else tuple(int(v) for v in initial_state),  # type: ignore[arg-type]
            horizon=int(horizon),
            dead_end_terminal=bool(dead_end_terminal),
            failure_distance=int(failure_distance),
        )
        p = self.params
        for cell in (p.goal, *p.puddles):
            if len(cell) != 2 or not self._on_grid(*cell):
                raise ValueError(f"gridworld cell {cell} is not on the {size}x{size} grid")
        self._puddles = frozenset(p.puddles)
        self._space = StateSpace(("sut_x", "sut_y", "adv_x", "adv_y"), (0,) * 4, (p.size - 1,) * 4)
        if p.initial_state is not None and not self._space.contains(p.initial_state):
            raise ValueError(f"initial_state {p.initial_state} is not a state of this grid")
        if p.horizon < 1:
            raise ValueError(f"horizon must be at least 1, got {p.horizon}")
        if p.failure_distance < 0:
            raise ValueError(f"failure_distance must be non-negative, got {p.failure_distance}")
        self._can_fail: frozenset[State] | None = None  # states a failure is reachable from (lazy)

    # -- the Simulator protocol ------------------------------------------------------

    def info(self) -> SimulatorInfo:
        p = self.params
        worst = -p.distance_weight * 2 * (p.size - 1) + min(p.puddle_penalty, 0.0) + min(p.goal_penalty, 0.0)
        best = max(p.failure_reward, 0.0)
        return SimulatorInfo(
            name="gridworld",
            fidelity=self.fidelity,
            state_space=self._space,
            n_actions=len(MOVES),
            reward_min=float(worst),
            reward_max=float(best),
            action_names=ACTION_NAMES,
            description=f"{p.size}x{p.size} adversary/SUT grid world, goal {p.goal}, puddles {list(p.puddles)}"
                        + (f", a failure within distance {p.failure_distance}" if p.failure_distance else ""),
            deterministic=self.fidelity == "low" or not p.puddles or p.puddle_success in (0.0, 1.0),
        )

    def reset(self, seed: int) -> State:
        """The configured initial state, or one drawn uniformly from ``seed`` by rejection (``RESET_DRAWS`` tries)."""
        if self.params.initial_state is not None:
            return self.params.initial_state
        n = self.params.size
        x = seed & _MASK64
        for _ in range(self.RESET_DRAWS):
            x = splitmix64(x)
            idx = x % (n**4)
            state = (idx % n, (idx // n) % n, (idx // n**2) % n, (idx // n**3) % n)
            if self.admissible_start(state):
                return state
        raise InvalidRequest("no admissible initial state found on this grid")

    def sample(self, state: State, action: int, seed: int) -> Transition:
        self._check(state, action)
        sx, sy, ax, ay = state
        p = self.params
        sdx, sdy = MOVES[self.sut_action(state)]
        adx, ady = MOVES[action]
        if self.fidelity == "high":
            u_sut, u_adv = uniforms(seed, 2)
            if (sx, sy) in self._puddles and u_sut >= p.puddle_success:
                sdx, sdy = 0, 0
            if (ax, ay) in self._puddles and u_adv >= p.puddle_success:
                adx, ady = 0, 0
        nsx, nsy = self._clip(sx + sdx, sy + sdy)
        nax, nay = self._clip(ax + adx, ay + ady)
        return self._dead_end_marked(self._outcome((nsx, nsy, nax, nay)))

    # -- the model ---------------------------------------------------------------------

    def sut_action(self, state: State) -> int:
        """The myopic SUT's move: the unobstructed move that brings it closest to its goal."""
        sx, sy, ax, ay = state
        gx, gy = self.params.goal
        best, best_dist = len(MOVES) - 1, manhattan(sx, sy, gx, gy)
        for i, (dx, dy) in enumerate(MOVES[:-1]):
            tx, ty = sx + dx, sy + dy
            if not self._on_grid(tx, ty) or (tx, ty) == (ax, ay):
                continue
            dist = manhattan(tx, ty, gx, gy)
            if dist < best_dist:
                best, best_dist = i, dist
        return best

    def is_failure(self, state: State) -> bool:
        return state[0] == state[2] and state[1] == state[3]

    def is_terminal(self, state: State) -> bool:
        return self.is_failure(state) or (state[0], state[1]) == self.params.goal

    def dead_end(self, state: State) -> bool:
        """No failure reachable from ``state`` within ``horizon`` steps (this fidelity's outcomes)."""
        if self._can_fail is None:
            self._can_fail = self._failure_reachable()
        return state not in self._can_fail

    def possible_steps(self, state: State, action: int) -> list[Transition]:
        """Every transition ``sample`` can give for (state, action) in this fidelity (puddles: move or
        be held; a step into a dead end terminal, as ``sample`` makes it)."""
        return [self._dead_end_marked(t) for t in self._steps(state, action, self.fidelity == "high")]

    def _dead_end_marked(self, t: Transition) -> Transition:
        if self.params.dead_end_terminal and not t.terminal and self.dead_end(t.next_state):
            return Transition(t.next_state, t.reward, terminal=True, failure=False, info={**t.info, "dead_end": True})
        return t

    def _steps(self, state: State, action: int, puddles_hold: bool) -> list[Transition]:
        """The possible transitions, with puddles able to hold an agent or not (then exactly one)."""
        sx, sy, ax, ay = state
        sdx, sdy = MOVES[self.sut_action(state)]
        adx, ady = MOVES[action]
        sut = {(sdx, sdy)}
        adv = {(adx, ady)}
        if puddles_hold:
            if (sx, sy) in self._puddles and self.params.puddle_success < 1.0:
                sut = sut | {(0, 0)} if self.params.puddle_success > 0.0 else {(0, 0)}
            if (ax, ay) in self._puddles and self.params.puddle_success < 1.0:
                adv = adv | {(0, 0)} if self.params.puddle_success > 0.0 else {(0, 0)}
        return [self._outcome((*self._clip(sx + u, sy + v), *self._clip(ax + x, ay + y)))
                for (u, v) in sorted(sut) for (x, y) in sorted(adv)]

    def _failure_reachable(self) -> frozenset[State]:
        """Backward induction: states from which some action sequence of at most ``horizon``
        steps has a possible outcome sequence ending in a failure."""
        n = self.params.size
        states = [(a, b, c, d) for a in range(n) for b in range(n) for c in range(n) for d in range(n)]
        live = [s for s in states if not self.is_terminal(s)]
        succ = {s: [self._steps(s, a, self.fidelity == "high") for a in range(len(MOVES))] for s in live}
        reach: set[State] = set()
        for _ in range(self.params.horizon):
            new = {s for s in live if s not in reach and any(
                t.failure or (not t.terminal and t.next_state in reach) for ts in succ[s] for t in ts)}
            if not new:
                break  # a fixed point: longer horizons add nothing
            reach |= new
        return frozenset(reach)

    def admissible_start(self, state: State) -> bool:
        """Rejection rule for random starts (the experiment's "obviously cannot fail" test).

        A start is admissible if it is not terminal and some adversary action sequence of
        at most ``horizon`` steps ends in a failure under low-fidelity (puddle-free)
        dynamics. Every low-fidelity trajectory also has positive probability in high
        fidelity, so such a failure is reachable in both fidelities.
        """
        if self.is_terminal(state):
            return False
        frontier = {state}
        for _ in range(self.params.horizon):
            nxt = set()
            for s in frontier:
                for a in range(len(MOVES)):
                    [t] = self._steps(s, a, puddles_hold=False)
                    if t.failure:
                        return True
                    if not t.terminal:
                        nxt.add(t.next_state)
            if not nxt:
                return False
            frontier = nxt
        return False

    # -- helpers -----------------------------------------------------------------------

    def _outcome(self, nxt: State) -> Transition:
        p = self.params
        nsx, nsy, nax, nay = nxt
        failure = manhattan(nsx, nsy, nax, nay) <= p.failure_distance
        at_goal = (nsx, nsy) == p.goal
        in_puddle = (nax, nay) in self._puddles
        reward = -p.distance_weight * manhattan(nsx, nsy, nax, nay)
        if in_puddle:
            reward += p.puddle_penalty
        if failure:
            reward += p.failure_reward
        elif at_goal:
            reward += p.goal_penalty
        return Transition(
            next_state=nxt,
            reward=float(reward),
            terminal=failure or at_goal,
            failure=failure,
            info={"sut_at_goal": at_goal, "adversary_in_puddle": in_puddle,
                  "robustness": float(manhattan(nsx, nsy, nax, nay)),
                  **({"mode": f"SUT at ({nsx}, {nsy})"} if failure else {})},
        )

    def _on_grid(self, x: int, y: int) -> bool:
        return on_grid(x, y, self.params.size)

    def _clip(self, x: int, y: int) -> tuple[int, int]:
        return clip(x, y, self.params.size)

    def _check(self, state: State, action: object) -> None:
        if not self._space.contains(state):
            raise InvalidRequest(f"gridworld: state {state!r} is not a tuple of 4 ints in [0, {self.params.size - 1}]")
        if type(action) is not int or not 0 <= action < len(MOVES):
            raise InvalidRequest(f"gridworld: action {action!r} is not an int in [0, {len(MOVES) - 1}]")

    # -- looking at a scenario ------------------------------------------------------------

    def render_scenario(self, initial_state: State, steps: list[tuple[int, int]], begin_seed: int,
                        path: str) -> dict:
        """Re-run ``steps`` ((action, seed) pairs) from ``initial_state``; draw both agents' paths as PNG.

        Returns the PNG path and a text rendering (the grid, row y = size-1 on top: ``S``/``A``
        the start of the SUT / adversary, ``s``/``a`` cells on their paths, ``~`` puddles,
        ``G`` the goal, ``X`` where they met).
        """
        states, state = [tuple(initial_state)], tuple(initial_state)
        for action, seed in steps:
            t = self.sample(state, action, seed)
            state = t.next_state
            states.append(state)
            if t.terminal:
                break
        text = self.text_paths(states)
        drawn = _draw_paths(self.params, states, path,
                            f"grid world ({self.fidelity} fidelity): SUT (blue) vs adversary (red)")
        return {"path": path, "text": text, "states": states, "drawn": drawn}

    def text_paths(self, states: list[State]) -> str:
        n, p = self.params.size, self.params
        grid = [["." for _ in range(n)] for _ in range(n)]
        for x, y in p.puddles:
            grid[y][x] = "~"
        grid[p.goal[1]][p.goal[0]] = "G"
        for s in states[1:]:
            grid[s[1]][s[0]] = "s"
            grid[s[3]][s[2]] = "a"
        grid[states[0][1]][states[0][0]] = "S"
        grid[states[0][3]][states[0][2]] = "A"
        last = states[-1]
        if self.is_failure(last):
            grid[last[1]][last[0]] = "X"
        return "\n".join(" ".join(row) for row in reversed(grid))


def _draw_paths(p: GridWorldParams, states: list[State], path: str, title: str) -> dict:
    """Both agents' paths on the grid, one PNG (matplotlib, no display).

    Every state is numbered with its step (0 the start; a cell visited again lists each step,
    so a 16-step and a 7-step failure look different); the legend - the agents, puddles, the
    goal, the failure - sits outside the grid, so it never covers a cell. Returns what was
    drawn: the legend's labels, the step labels per agent, and whether the legend is clear of
    the grid (checked on the rendered figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    fig, ax = plt.subplots(figsize=(5.6, 4))
    for x, y in p.puddles:
        ax.add_patch(plt.Rectangle((x - 0.5, y - 0.5), 1, 1, color="#9ecae1", alpha=0.6))
    ax.add_patch(plt.Rectangle((p.goal[0] - 0.5, p.goal[1] - 0.5), 1, 1, color="#a1d99b"))
    handles = []
    numbers: dict[str, list[str]] = {}
    for (i, colour, label, offset) in ((0, "tab:blue", "SUT", -0.08), (2, "tab:red", "adversary", 0.08)):
        xs = [s[i] + offset for s in states]
        ys = [s[i + 1] + offset for s in states]
        (line,) = ax.plot(xs, ys, "-o", color=colour, label=label, markersize=4)
        handles.append(line)
        steps_at: dict[tuple[int, int], list[int]] = {}
        for k, s in enumerate(states):
            steps_at.setdefault((s[i], s[i + 1]), []).append(k)
        numbers[label] = []
        for (x, y), ks in steps_at.items():
            text = ",".join(str(k) for k in ks)
            numbers[label].append(text)
            ax.annotate(text, (x + offset, y + offset), xytext=(4 if i else -4, 4 if i else -9),
                        textcoords="offset points", fontsize=7, color=colour, ha="left" if i else "right")
    if p.puddles:
        handles.append(Patch(color="#9ecae1", alpha=0.6, label="puddle"))
    handles.append(Patch(color="#a1d99b", label="SUT's goal"))
    last = states[-1]
    if (last[0], last[1]) == (last[2], last[3]):
        (cross,) = ax.plot(last[0], last[1], "kx", markersize=14, mew=3, label=f"failure (step {len(states) - 1})")
        handles.append(cross)
    ax.set_xlim(-0.5, p.size - 0.5)
    ax.set_ylim(-0.5, p.size - 0.5)
    ax.set_xticks(range(p.size))
    ax.set_yticks(range(p.size))
    ax.grid(True, alpha=0.3)
    ax.set_aspect("equal")
    legend = ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                       title="numbers: steps", title_fontsize=7)
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    fig.canvas.draw()
    outside = legend.get_window_extent().x0 >= ax.get_window_extent().x1
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return {"legend": [h.get_label() for h in handles], "steps": numbers, "legend_outside_grid": bool(outside)}
