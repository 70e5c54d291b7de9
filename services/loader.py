"""Build a simulator object from a name: a built-in, or ``package.module:Class``.

A ``module:Class`` spec is imported by specs.py (the current folder importable, as
``python -m`` does).
"""
from __future__ import annotations

from typing import Any, Callable

from mfrl.protocol.errors import ConfigError
from mfrl.protocol.simulator import EPISODIC, AnySimulator, EpisodicSimulator, Simulator
from mfrl.services.specs import import_spec


def _gridworld(**options: Any) -> Simulator:
    from mfrl.services.gridworld import GridWorld

    return GridWorld(**options)


def _gym(**options: Any) -> Simulator:
    from mfrl.services.gym_adapter import GymSimulator

    return GymSimulator(**options)


def _highway(**options: Any) -> Simulator:
    from mfrl.services.highway import HighwayScenario

    return HighwayScenario(**options)  # type: ignore[return-value]


BUILTINS: dict[str, Callable[..., Simulator]] = {"gridworld": _gridworld, "gym": _gym, "highway": _highway}


def load_simulator(spec: str, options: dict[str, Any] | None = None) -> AnySimulator:
    """``spec`` is a built-in name (``gridworld``, ``gym``, ``highway``) or ``package.module:Class``."""
    options = dict(options or {})
    if spec in BUILTINS:
        factory = BUILTINS[spec]
    elif ":" in spec:
        try:
            factory = import_spec(spec, "simulator plug-in")
        except ConfigError as e:
            raise ConfigError(str(e), key="simulator") from e
    else:
        raise ConfigError(f"unknown simulator {spec!r}: use one of {sorted(BUILTINS)} or 'package.module:Class'",
                          key="simulator")
    try:
        sim = factory(**options)
    except ConfigError as e:  # the simulator's own check of its options
        raise ConfigError(f"simulator {spec!r} rejected its options: {e}", key=e.key or "options") from e
    except Exception as e:  # noqa: BLE001 - a constructor that fails on its options is a config problem
        raise ConfigError(f"simulator {spec!r} rejected its options {options}: {type(e).__name__}: {e}",
                          key="options") from e
    if isinstance(sim, EpisodicSimulator) and _kind(sim) == EPISODIC:
        return sim
    if not isinstance(sim, Simulator):
        raise ConfigError(f"simulator {spec!r} does not implement info(), reset(seed), sample(state, action, seed) "
                          "(or, with info().kind == 'episodic', info(), begin(initial_state, seed), step(action, seed))",
                          key="simulator")
    return sim


def _kind(sim: Any) -> str | None:
    try:
        return sim.info().kind
    except Exception:  # noqa: BLE001 - a broken info() is reported by whoever uses it
        return None
