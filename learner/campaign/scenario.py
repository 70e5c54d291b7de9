"""Portable scenario files: one failure as JSON (simulator, fidelity, initial state, actions, seeds).

A scenario file holds what it takes to re-run a failure without the campaign that found
it: which simulator (a built-in name or ``package.module:Class``, with its options), in
which fidelity, from which initial state with which begin seed, and every step's action
and seed (with the states the campaign saw, for comparison). ``format`` and ``version``
say what the file is; a reader refuses a version it does not know.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mfrl.protocol.errors import ConfigError

FORMAT = "mfrl-scenario"
VERSION = 1


@dataclass(frozen=True)
class ScenarioStep:
    action: int
    seed: int
    state: list[int] | None = None  # as the campaign saw it (None in a hand-written file)
    next_state: list[int] | None = None
    fidelity: str | None = None  # the fidelity the campaign sampled this step in


@dataclass(frozen=True)
class Scenario:
    simulator: str  # built-in name or package.module:Class
    options: dict[str, Any]  # its options, the fidelity included
    fidelity: str  # the fidelity name in the campaign
    initial_state: list[int]
    steps: list[ScenarioStep]
    begin_seed: int | None = None  # an episodic simulator's begin seed (None: the simulator's default)
    failure: bool = True  # the campaign saw this end in a failure
    source: dict[str, Any] = field(default_factory=dict)  # where it came from (result file, failure index)

    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "version": VERSION, **asdict(self)}


def is_scenario(data: dict[str, Any]) -> bool:
    return data.get("format") == FORMAT


def from_dict(data: dict[str, Any], origin: str = "scenario") -> Scenario:
    """Read a scenario; ConfigError names what is missing or wrong."""
    if not is_scenario(data):
        raise ConfigError(f"{origin}: not a scenario file (format {data.get('format')!r}, expected {FORMAT!r})")
    if data.get("version") != VERSION:
        raise ConfigError(f"{origin}: scenario version {data.get('version')!r} is not supported (this reader: {VERSION})")
    try:
        steps = [ScenarioStep(action=int(s["action"]), seed=int(s["seed"]), state=s.get("state"),
                              next_state=s.get("next_state"), fidelity=s.get("fidelity")) for s in data["steps"]]
        return Scenario(simulator=str(data["simulator"]), options=dict(data.get("options") or {}),
                        fidelity=str(data["fidelity"]), initial_state=[int(x) for x in data["initial_state"]],
                        steps=steps, begin_seed=None if data.get("begin_seed") is None else int(data["begin_seed"]),
                        failure=bool(data.get("failure", True)), source=dict(data.get("source") or {}))
    except (KeyError, TypeError, ValueError) as e:
        raise ConfigError(f"{origin}: malformed scenario ({type(e).__name__}: {e})") from None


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
