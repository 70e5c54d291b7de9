"""A combination lock: a failure that needs a long precise sequence, and a low fidelity wrong at one place.

The system under test is a lock's controller that should stay shut; the adversary turns its
dial. State ``(k,)``: how many digits of the combination have been entered correctly in a row
(0 .. ``length`` - 1; ``length``: open, after the failure). Actions: the dial's ``n_digits`` (4) values. At ``k``, the combination's
digit ``combination[k]`` moves to ``k + 1``; any other digit resets the lock to 0. Entering
the ``length``-th (10th) digit opens the lock: the failure (terminal, mode ``"opened"``).
Rewards: ``failure_reward`` (+50) on opening, ``wrong_penalty`` (-5) for a wrong digit (the lock
counts it), 0 otherwise.

Random dialling opens it with probability ``n_digits ** -length`` per attempt (one in a million):
only a search that learns the combination finds the failure.

Fidelities:

* ``high``: the lock as built.
* ``low``: the lock as its specification says - the same except at position ``wrong_at`` (6),
  where the specification's digit is another one (``(combination[wrong_at] + 1) % n_digits``).
  So the low fidelity's combination does not open the real lock, and the real one is refused by
  the low fidelity at that one position: what the low fidelity teaches gets the search nine
  tenths of the way, and the last tenth must be found in high fidelity.

Both fidelities are deterministic (and say so). ``possible_steps(state, action)`` lists the one
transition, for counting the failure space exactly (services/failure_space.py).
"""
from __future__ import annotations

from mfrl.protocol.errors import InvalidRequest
from mfrl.protocol.simulator import SimulatorInfo, State, StateSpace, Transition

FIDELITIES = ("low", "high")
COMBINATION = (2, 0, 3, 1, 1, 3, 0, 2, 3, 1)


class Lock:
    """One fidelity of the combination lock (implements ``Simulator``)."""

    def __init__(self, fidelity: str = "high", combination: tuple | list = COMBINATION, n_digits: int = 4,
                 wrong_at: int | None = 6, failure_reward: float = 50.0, wrong_penalty: float = -5.0) -> None:
        if fidelity not in FIDELITIES:
            raise ValueError(f"lock fidelity must be one of {FIDELITIES}, got {fidelity!r}")
        if n_digits < 2:
            raise ValueError(f"a lock needs n_digits >= 2, got {n_digits}")
        combo = tuple(int(c) for c in combination)
        if len(combo) < 1 or any(not 0 <= c < n_digits for c in combo):
            raise ValueError(f"combination must be a non-empty list of digits in [0, {n_digits - 1}], got {list(combo)}")
        if wrong_at is not None and not 0 <= wrong_at < len(combo):
            raise ValueError(f"wrong_at must be a position in [0, {len(combo) - 1}] (or null), got {wrong_at}")
        self.fidelity = fidelity
        self.n_digits = int(n_digits)
        self.failure_reward, self.wrong_penalty = float(failure_reward), float(wrong_penalty)
        if fidelity == "low" and wrong_at is not None:
            combo = combo[:wrong_at] + ((combo[wrong_at] + 1) % self.n_digits,) + combo[wrong_at + 1:]
        self.combination = combo
        self._space = StateSpace(("entered",), (0,), (len(combo),))  # len(combo): open (the failure state)

    def info(self) -> SimulatorInfo:
        return SimulatorInfo(
            name="lock", fidelity=self.fidelity, state_space=self._space, n_actions=self.n_digits,
            reward_min=min(self.wrong_penalty, 0.0), reward_max=max(self.failure_reward, 0.0),
            action_names=tuple(f"digit {i}" for i in range(self.n_digits)),
            description=f"combination lock of {len(self.combination)} digits"
                        + (" (its specification: one digit differs)" if self.fidelity == "low" else ""),
            deterministic=True)

    def reset(self, seed: int) -> State:
        return (0,)

    def sample(self, state: State, action: int, seed: int) -> Transition:
        self._check(state, action)
        (k,) = state
        n = len(self.combination)
        if action != self.combination[k]:  # robustness: the digits still to enter
            return Transition((0,), self.wrong_penalty, terminal=False, failure=False,
                              info={"reset": True, "robustness": float(n)})
        if k + 1 == n:
            return Transition((n,), self.failure_reward, terminal=True, failure=True,
                              info={"mode": "opened", "robustness": 0.0})
        return Transition((k + 1,), 0.0, terminal=False, failure=False, info={"robustness": float(n - k - 1)})

    def possible_steps(self, state: State, action: int) -> list[Transition]:
        return [self.sample(state, action, 0)]

    def _check(self, state: State, action: object) -> None:
        if not self._space.contains(state) or state[0] == len(self.combination):
            raise InvalidRequest(f"lock: state {state!r} is not a shut lock's (entered,) with entered in "
                                 f"[0, {len(self.combination) - 1}]")
        if type(action) is not int or not 0 <= action < self.n_digits:
            raise InvalidRequest(f"lock: action {action!r} is not an int in [0, {self.n_digits - 1}]")
