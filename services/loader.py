"""Build a simulator object from a name: a built-in, or ``package.module:Class``.

A ``module:attr`` spec is imported with the current folder importable, as ``python -m``
does (it goes first on ``sys.path``), so a plug-in next to the config or the shell needs no
``PYTHONPATH``.
"""
from __future__ import annotations

import importlib
import os
import sys
from typing import Any, Callable

from mfrl.protocol.errors import ConfigError
from mfrl.protocol.simulator import Simulator


def _gridworld(**options: Any) -> Simulator:
    from mfrl.services.gridworld import GridWorld

    return GridWorld(**options)


def _gym(**options: Any) -> Simulator:
    from mfrl.services.gym_adapter import GymSimulator

    return GymSimulator(**options)


BUILTINS: dict[str, Callable[..., Simulator]] = {"gridworld": _gridworld, "gym": _gym}


def import_spec(spec: str, what: str) -> Any:
    """The object ``attr`` of ``module`` that ``"module:attr"`` names; ConfigError says what is missing.

    ``what`` names the spec in messages (``simulator plug-in``, ``rho``). The current folder
    is put first on ``sys.path`` (once), as ``python -m`` does.
    """
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ConfigError(f"{what} {spec!r} must be 'package.module:name'")
    cwd = os.getcwd()
    if cwd not in sys.path:
        sys.path.insert(0, cwd)
    try:
        module = importlib.import_module(module_name)
    except ImportError as e:
        raise ConfigError(f"{what} {spec!r}: cannot import module {module_name!r}: {e} "
                          f"(looked in the current folder {cwd} and the installed packages)") from e
    try:
        return getattr(module, attr)
    except AttributeError as e:
        raise ConfigError(f"{what} {spec!r}: module {module_name!r} has no attribute {attr!r}") from e


def load_simulator(spec: str, options: dict[str, Any] | None = None) -> Simulator:
    """``spec`` is a built-in name (``gridworld``, ``gym``) or ``package.module:Class``."""
    options = dict(options or {})
    if spec in BUILTINS:
        factory = BUILTINS[spec]
    elif ":" in spec:
        factory = import_spec(spec, "simulator plug-in")
    else:
        raise ConfigError(f"unknown simulator {spec!r}: use one of {sorted(BUILTINS)} or 'package.module:Class'")
    try:
        sim = factory(**options)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"simulator {spec!r} rejected its options {options}: {e}") from e
    if not isinstance(sim, Simulator):
        raise ConfigError(f"simulator {spec!r} does not implement info(), reset(seed), sample(state, action, seed)")
    return sim
