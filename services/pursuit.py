"""A pursuit with scripted opponents: the learner's pursuer and two scripted ones against an evading robot.

The system under test is an evading robot's controller on an ``size`` x ``size`` grid (6): it
must reach its home cell without being caught. Three pursuers chase it: the learner's (the
adversary, whose moves the learner chooses) and two scripted ones the learner does not
control - a *chaser* that closes in on the evader every other step, and a *patroller* that
circles the centre of the grid. State ``(ex, ey, px, py, cx, cy, r)``: the evader, the
learner's pursuer, the chaser, and the patroller's place ``r`` on its loop (the patroller's
cell is a function of ``r``; ``r`` is also the clock that makes the chaser move every other
step).

Actions (the learner's pursuer): 0 north (y + 1), 1 east (x + 1), 2 south, 3 west, 4 stay;
a move off the grid is a stay.

One step, every agent deciding on the positions at its start:

* the evader's controller: of its five moves that stay on the grid and do not enter a
  pursuer's cell, the *safe* ones keep a Manhattan distance of at least 2 from every pursuer;
  it takes the safe move nearest its home, else the move farthest from the nearest pursuer
  (ties: north, east, south, west, stay);
* the chaser, when ``r`` is even, steps towards the evader along the axis of the larger gap
  (ties: x first); when ``r`` is odd it stays;
* the patroller steps to the next cell of its loop (the ring of cells at Chebyshev distance
  ``size // 2 - 1`` from the grid's centre... for size 6: the 4 x 4 ring from (1, 1) to (4, 4),
  12 cells, clockwise);
* the learner's pursuer makes its move.

A failure (the evader caught): after the step a pursuer is on the evader's cell, or a pursuer
and the evader swapped cells. Its mode names who caught it (``"caught by the pursuer"``,
``"caught by the chaser"``, ``"caught by the patroller"``; the first in that order when two
did). The evader at home ends the trajectory (the SUT's success). Rewards: ``failure_reward``
(+50) on a failure, ``home_penalty`` (-25) at home, and every step ``-distance_weight`` (1)
times the Manhattan distance between the learner's pursuer and the evader; all multiplied by
``reward_scale`` (1; the benchmark's ``pursuit-x10`` domain takes 10).

Fidelities: ``low`` is the above, deterministic. ``high`` adds noise, independently each step:
the evader's sensor misses the learner's pursuer with probability ``blind`` (0.1; it plans as if
that pursuer were not there, and may step next to it or into it), and the chaser hesitates (stays)
with probability ``hesitation`` (0.1). A blind step lets the learner's pursuer through, so some
failures exist in high fidelity only; a hesitation spoils some of the chaser's. The learner's
pursuer is never noisy.

``possible_steps(state, action)`` lists every transition a (state, action) can have in this
fidelity, for counting the failure space exactly (services/failure_space.py).
Randomness: two uniforms per step from the sample's seed (splitmix64, as the grid world).
"""
from __future__ import annotations

from dataclasses import dataclass

from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.simulator import SimulatorInfo, State, StateSpace, Transition
from mfrl.services.gridworld import clip, manhattan, on_grid, uniforms

FIDELITIES = ("low", "high")
MOVES = ((0, 1), (1, 0), (0, -1), (-1, 0), (0, 0))  # N, E, S, W, stay
ACTION_NAMES = ("north", "east", "south", "west", "stay")
CATCHERS = ("pursuer", "chaser", "patroller")


@dataclass(frozen=True)
class PursuitParams:
    size: int = 6
    home: tuple[int, int] = (5, 5)
    hesitation: float = 0.1
    blind: float = 0.1
    failure_reward: float = 50.0
    home_penalty: float = -25.0
    distance_weight: float = 1.0
    reward_scale: float = 1.0
    initial_state: tuple[int, ...] = (0, 0, 5, 0, 0, 5, 0)


def patrol_loop(size: int) -> tuple[tuple[int, int], ...]:
    """The patroller's loop: the ring of cells one in from the border, clockwise from its
    bottom-left corner (for size 6: (1, 1), (1, 2), ..., 12 cells)."""
    lo, hi = 1, size - 2
    up = [(lo, y) for y in range(lo, hi)]
    right = [(x, hi) for x in range(lo, hi)]
    down = [(hi, y) for y in range(hi, lo, -1)]
    left = [(x, lo) for x in range(hi, lo, -1)]
    return tuple(up + right + down + left)


class Pursuit:
    """One fidelity of the pursuit, as a generative model (implements ``Simulator``)."""

    def __init__(self, fidelity: str = "high", size: int = 6, home: tuple | list = (5, 5), hesitation: float = 0.1,
                 blind: float = 0.1,
                 failure_reward: float = 50.0, home_penalty: float = -25.0, distance_weight: float = 1.0,
                 reward_scale: float = 1.0, initial_state: tuple | list | None = (0, 0, 5, 0, 0, 5, 0)) -> None:
        if fidelity not in FIDELITIES:
            raise ValueError(f"pursuit fidelity must be one of {FIDELITIES}, got {fidelity!r}")
        if size < 4:
            raise ValueError(f"pursuit needs size >= 4, got {size}")
        for name, prob in (("hesitation", hesitation), ("blind", blind)):
            if not 0.0 <= prob <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {prob}")
        if reward_scale <= 0:
            raise ValueError(f"reward_scale must be positive, got {reward_scale}")
        self.fidelity = fidelity
        self.loop = patrol_loop(int(size))
        start = (0, 0, size - 1, 0, 0, size - 1, 0) if initial_state is None else tuple(int(v) for v in initial_state)
        self.params = PursuitParams(size=int(size), home=(int(home[0]), int(home[1])), hesitation=float(hesitation),
                                    blind=float(blind),
                                    failure_reward=float(failure_reward), home_penalty=float(home_penalty),
                                    distance_weight=float(distance_weight), reward_scale=float(reward_scale),
                                    initial_state=start)
        n = self.params.size - 1
        self._space = StateSpace(("evader_x", "evader_y", "pursuer_x", "pursuer_y", "chaser_x", "chaser_y", "patrol"),
                                 (0,) * 7, (n, n, n, n, n, n, len(self.loop) - 1))
        if not self._on_grid(*self.params.home):
            raise ValueError(f"home {self.params.home} is not on the {size} x {size} grid")
        if not self._space.contains(start) or self._terminal_state(start):
            raise ValueError(f"initial_state {list(start)} is not a live pursuit state")

    # -- the Simulator protocol ------------------------------------------------------

    def info(self) -> SimulatorInfo:
        p = self.params
        worst = -p.distance_weight * 2 * (p.size - 1) + min(p.home_penalty, 0.0)
        best = max(p.failure_reward, 0.0)
        return SimulatorInfo(
            name="pursuit", fidelity=self.fidelity, state_space=self._space, n_actions=len(MOVES),
            reward_min=float(worst * p.reward_scale), reward_max=float(best * p.reward_scale),
            action_names=ACTION_NAMES,
            description=(f"{p.size}x{p.size} pursuit: the learner's pursuer, a chaser and a patroller against an "
                         f"evader going home to {p.home}"
                         + (f", chaser hesitation {p.hesitation}, evader blind to the pursuer {p.blind}"
                            if self._noisy else "")),
            deterministic=not self._noisy)

    def reset(self, seed: int) -> State:
        return self.params.initial_state

    def sample(self, state: State, action: int, seed: int) -> Transition:
        self._check(state, action)
        p = self.params
        u_sees, u_chaser = uniforms(seed, 2)
        return self._step(state, action, sees=not self._noisy or u_sees >= p.blind,
                          chaser_moves=not self._noisy or u_chaser >= p.hesitation)

    def possible_steps(self, state: State, action: int) -> list[Transition]:
        """Every transition (state, action) can have here: in high fidelity the evader may or may not
        see the learner's pursuer, and the chaser may move or hesitate."""
        self._check(state, action)
        p = self.params
        sees = self._outcomes(p.blind, True) if self._noisy else (True,)
        moves = self._outcomes(p.hesitation, True) if self._noisy else (True,)
        out: dict[tuple, Transition] = {}
        for e in sees:
            for c in moves:
                t = self._step(state, action, e, c)
                out.setdefault((t.next_state, t.terminal, t.failure), t)
        return list(out.values())

    @staticmethod
    def _outcomes(p_not: float, usual: bool) -> tuple[bool, ...]:
        """The values a flag can take when it is the opposite of ``usual`` with probability ``p_not``."""
        return (usual,) if p_not == 0.0 else (not usual,) if p_not == 1.0 else (usual, not usual)

    # -- the model ---------------------------------------------------------------------

    def evader_move(self, state: State, sees: bool = True) -> tuple[int, int]:
        """The evader's controller: the safe move nearest home, else the one farthest from danger
        (``sees`` False: it does not see the learner's pursuer this step)."""
        ex, ey, px, py, cx, cy, r = state
        pursuers = ((px, py), (cx, cy), self.loop[r]) if sees else ((cx, cy), self.loop[r])
        hx, hy = self.params.home
        best, best_key = (0, 0), None
        for dx, dy in MOVES:
            tx, ty = ex + dx, ey + dy
            if not self._on_grid(tx, ty) or (tx, ty) in pursuers:
                continue
            danger = min(manhattan(tx, ty, qx, qy) for qx, qy in pursuers)
            key = (0, manhattan(tx, ty, hx, hy)) if danger >= 2 else (1, -danger, manhattan(tx, ty, hx, hy))
            if best_key is None or key < best_key:
                best, best_key = (dx, dy), key
        return best

    def chaser_move(self, state: State) -> tuple[int, int]:
        ex, ey, _px, _py, cx, cy, r = state
        if r % 2:
            return 0, 0
        gx, gy = ex - cx, ey - cy
        if gx == gy == 0:
            return 0, 0
        if abs(gx) >= abs(gy):
            return (1 if gx > 0 else -1), 0
        return 0, (1 if gy > 0 else -1)

    def _step(self, state: State, action: int, sees: bool, chaser_moves: bool) -> Transition:
        p = self.params
        ex, ey, px, py, cx, cy, r = state
        edx, edy = self.evader_move(state, sees)
        cdx, cdy = self.chaser_move(state) if chaser_moves else (0, 0)
        adx, ady = MOVES[action]
        e2 = self._clip(ex + edx, ey + edy)
        p2 = self._clip(px + adx, py + ady)
        c2 = self._clip(cx + cdx, cy + cdy)
        r2 = (r + 1) % len(self.loop)
        nxt = (*e2, *p2, *c2, r2)
        before = ((px, py), (cx, cy), self.loop[r])
        after = (p2, c2, self.loop[r2])
        catcher = next((name for name, q0, q1 in zip(CATCHERS, before, after)
                        if q1 == e2 or (q1 == (ex, ey) and q0 == e2)), None)
        at_home = e2 == p.home and catcher is None
        reward = -p.distance_weight * manhattan(*e2, *p2)
        if catcher is not None:
            reward += p.failure_reward
        elif at_home:
            reward += p.home_penalty
        info: dict = {"evader_home": at_home, "robustness": float(min(manhattan(*e2, *q) for q in after))}
        if catcher is not None:
            info["mode"] = f"caught by the {catcher}"
        return Transition(nxt, float(reward * p.reward_scale), terminal=catcher is not None or at_home,
                          failure=catcher is not None, info=info)

    # -- helpers -----------------------------------------------------------------------

    @property
    def _noisy(self) -> bool:
        return self.fidelity == "high" and (self.params.hesitation > 0.0 or self.params.blind > 0.0)

    def _terminal_state(self, state: State) -> bool:
        ex, ey, px, py, cx, cy, r = state
        return (ex, ey) == self.params.home or (ex, ey) in ((px, py), (cx, cy), self.loop[r])

    def _on_grid(self, x: int, y: int) -> bool:
        return on_grid(x, y, self.params.size)

    def _clip(self, x: int, y: int) -> tuple[int, int]:
        return clip(x, y, self.params.size)

    def _check(self, state: State, action: object) -> None:
        if not self._space.contains(state) or self._terminal_state(state):
            raise InvalidRequest(f"pursuit: state {state!r} is not a live state (evader, pursuer, chaser cells in "
                                 f"[0, {self.params.size - 1}]^2, patrol place in [0, {len(self.loop) - 1}], the "
                                 f"evader neither home nor caught)")
        if type(action) is not int or not 0 <= action < len(MOVES):
            raise InvalidRequest(f"pursuit: action {action!r} is not an int in [0, {len(MOVES) - 1}]")
