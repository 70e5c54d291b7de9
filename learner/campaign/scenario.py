"""Portable scenario files: one failure as JSON (which simulator, from where, every action and seed).

A scenario file holds what it takes to re-run a failure without the campaign that found it:

* which simulator: ``simulator`` (a built-in name or ``package.module:Class``, with its
  ``options``) for one built in-process, or ``remote`` (``name``, ``fidelity``, optionally
  ``instance``) for a service on Zenoh, written in any language;
* ``fidelity``: the fidelity's name in the campaign;
* where the run begins: ``initial_state`` (a list of ints), or null for wherever the
  simulator's own reset puts it (an episodic simulator: ``begin(null, begin_seed)``; a
  generative one: ``reset(begin_seed)``); ``begin_seed`` is the episodic ``begin`` seed;
* ``steps``: every step's ``action`` and ``seed``, with what the campaign saw (``state``,
  ``next_state``, ``reward``, ``failure``, ``fidelity``) for comparison - a re-run with these
  seeds must give those transitions bit for bit.

The schema is ``SCHEMA`` (JSON Schema, generated from the types below; ``docs/scenario.schema.json``
is a copy a test keeps equal). ``format`` and ``version`` say what the file is; a reader
refuses a version it does not know (version 1 files, which had no ``remote`` and required an
initial state, are read too).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

from mfrl.protocol.errors import ConfigError

FORMAT = "mfrl-scenario"
VERSION = 2
READS = (1, 2)

Seed = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1, description="a seed in 0 .. 2^63-1")]


class ScenarioStep(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True, omit_defaults=True):
    """One step: the adversary's action and the seed the simulator drew it with."""

    action: Annotated[int, msgspec.Meta(ge=0)]
    seed: Seed
    state: list[int] | None = None  # as the campaign saw it (None in a hand-written file)
    next_state: list[int] | None = None
    reward: float | None = None
    failure: bool | None = None
    fidelity: str | None = None  # the fidelity the campaign sampled this step in


class RemoteRef(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True, omit_defaults=True):
    """A simulator service on Zenoh (the Zenoh options come from the command line)."""

    name: str
    fidelity: str
    instance: str | None = None  # None: any live instance
    timeout: float = 10.0
    wait: float = 10.0  # seconds to wait for a live instance


class Scenario(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """One failure, re-runnable without the campaign that found it."""

    fidelity: str
    steps: list[ScenarioStep]
    simulator: str | None = None  # built-in name or package.module:Class (or give ``remote``)
    options: dict[str, Any] = {}  # its options, the fidelity included
    remote: RemoteRef | None = None
    initial_state: list[int] | None = None  # None: where the simulator's own reset puts it
    begin_seed: Seed | None = None  # the reset / begin seed
    failure: bool = True  # the campaign saw this end in a failure
    source: dict[str, Any] = {}  # where it came from (result file, failure id)
    format: Literal["mfrl-scenario"] = FORMAT
    version: Literal[2] = VERSION

    def __post_init__(self) -> None:
        if (self.simulator is None) == (self.remote is None):
            raise ValueError("a scenario needs exactly one of 'simulator' or 'remote'")
        if self.remote is not None and self.options:
            raise ValueError("'options' apply to an in-process simulator only")

    def to_dict(self) -> dict[str, Any]:
        return msgspec.to_builtins(self)

    @property
    def begins_from_reset(self) -> bool:
        return self.initial_state is None


SCHEMA: dict[str, Any] = msgspec.json.schema(Scenario)


def is_scenario(data: Any) -> bool:
    return isinstance(data, dict) and data.get("format") == FORMAT


def _from_v1(data: dict[str, Any]) -> dict[str, Any]:
    """A version 1 file as version 2 (the same fields; an initial state was required)."""
    return {**data, "version": VERSION}


def from_dict(data: Any, origin: str = "scenario") -> Scenario:
    """Read a scenario; ConfigError names what is missing or wrong."""
    if not is_scenario(data):
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ConfigError(f"{origin}: not a scenario file (format {got!r}, expected {FORMAT!r})")
    if data.get("version") not in READS:
        raise ConfigError(f"{origin}: scenario version {data.get('version')!r} is not supported "
                          f"(this reader: {', '.join(map(str, READS))})")
    if data["version"] == 1:
        data = _from_v1(data)
    try:
        return msgspec.convert(data, Scenario, strict=True)
    except (msgspec.ValidationError, ValueError) as e:
        message, _, where = str(e).partition(" - at `$")
        where = where.rstrip("`")
        raise ConfigError(f"{origin}: malformed scenario: {message}" + (f" (at {where.lstrip('.')})" if where else "")
                          ) from None


def write(scenario: Scenario, path: str | Path) -> None:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(scenario.to_dict(), indent=1) + "\n")


def read(path: str | Path) -> Scenario:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"cannot read scenario {path}: {e}") from None
    return from_dict(data, str(path))
