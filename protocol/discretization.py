"""Who bins a simulator's observations into cells: the rule both sides of the wire read.

States are tuples of ints. A simulator whose observations are real vectors declares in
``info.discretization`` how they become cells (services/discretize.py builds and applies
such a map). Its ``binned_by`` says who applies it:

* ``"service"`` (the default, and what a missing key means): the service bins; its states
  on the wire are cells, and ``state_space`` is the cells' ranges.
* ``"learner"``: the service sends raw observations (``begin_reply.observation``,
  ``step_reply.observation``; ``state``/``next_state`` are ``[]``) and the learner bins them
  with the declared map. Only ``{"method": "bins", ...}`` can be applied by the learner (a
  function would be code to import), only for an episodic service (a generative one is
  asked about states, which must then be cells the service knows), and ``state_space``
  must still be the cells' ranges: ``low`` all 0, ``high`` ``bins[i] - 1``.

PROTOCOL.md section 9.4 is the prose of this module.
"""
from __future__ import annotations

import math
from typing import Any

from mfrl.protocol.errors import ConfigError
from mfrl.protocol.simulator import EPISODIC, SimulatorInfo

BINNED_BY = ("service", "learner")


def binned_by(info: SimulatorInfo) -> str | None:
    """``"service"`` or ``"learner"`` for a simulator that declares a discretisation, else None."""
    d = info.discretization
    if d is None:
        return None
    who = d.get("binned_by", "service")
    if who not in BINNED_BY:
        raise ConfigError(f"{info.name}/{info.fidelity}: discretization.binned_by must be one of {BINNED_BY}, "
                          f"got {who!r}")
    return who


def learner_bins(info: SimulatorInfo) -> bool:
    """The learner bins this simulator's observations; ConfigError if what it declares cannot be applied."""
    if binned_by(info) != "learner":
        return False
    problems = learner_binning_problems(info)
    if problems:
        raise ConfigError(f"{info.name}/{info.fidelity}: discretization.binned_by = 'learner' "
                          f"cannot be applied: {'; '.join(problems)}")
    return True


def learner_binning_problems(info: SimulatorInfo) -> list[str]:
    """What stops a learner from binning for this simulator (empty: nothing)."""
    d: dict[str, Any] = info.discretization or {}
    problems = []
    if info.kind != EPISODIC:
        problems.append(f"the service is {info.kind}, and only an episodic one can leave binning to the learner")
    if d.get("method") != "bins":
        problems.append(f"method is {d.get('method')!r}; the learner applies 'bins' only")
        return problems
    low, high, bins = d.get("low"), d.get("high"), d.get("bins")
    if not all(isinstance(v, list) and v for v in (low, high, bins)) or not len(low) == len(high) == len(bins):
        problems.append("low, high and bins must be non-empty lists of one length")
        return problems
    for i, (lo, hi, n) in enumerate(zip(low, high, bins)):
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (lo, hi)) \
                or not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            problems.append(f"dimension {i}: needs finite bounds with low < high, got [{lo}, {hi}]")
        if type(n) is not int or n < 1:
            problems.append(f"dimension {i}: needs a whole number of bins >= 1, got {n!r}")
    if problems:
        return problems
    cells = (tuple(0 for _ in bins), tuple(n - 1 for n in bins))
    space = info.state_space
    if (tuple(space.low), tuple(space.high)) != cells:
        problems.append(f"state_space must be the cells' ranges, low {list(cells[0])} and high {list(cells[1])}; "
                        f"got low {list(space.low)}, high {list(space.high)}")
    return problems
