"""Python objects named by ``package.module:attribute`` specs (plug-ins, ``rho``, wrappers, discretizers).

A spec is imported with the current folder importable, as ``python -m`` does (it goes first
on ``sys.path``), so a plug-in next to the config or the shell needs no ``PYTHONPATH``. This
module imports nothing of mfrl.services, so every module there can use it without a cycle.
"""
from __future__ import annotations

import importlib
import os
import sys
from typing import Any, Callable

from mfrl.protocol.errors import ConfigError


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
    except Exception as e:  # noqa: BLE001 - an import runs the module: anything can fail
        raise ConfigError(f"{what} {spec!r}: cannot import module {module_name!r}: {type(e).__name__}: {e} "
                          f"(looked in the current folder {cwd} and the installed packages)") from e
    try:
        return getattr(module, attr)
    except AttributeError as e:
        raise ConfigError(f"{what} {spec!r}: module {module_name!r} has no attribute {attr!r}") from e


def load_callable(spec: str, what: str) -> Callable[..., Any]:
    """The callable ``module:attribute`` names; ConfigError (naming ``what``) if it is not one."""
    fn = import_spec(spec, what)
    if not callable(fn):
        raise ConfigError(f"{what} {spec!r} is not callable")
    return fn
