"""Campaign configuration: one TOML file, validated whole before anything runs.

Every table is a typed struct that rejects unknown keys, so a typo such as ``gama`` is
an error naming ``learner.gama`` rather than a silently ignored setting.
"""
from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, Literal, TypeVar

import msgspec

from mfrl.learner.settings import LearnerSettings
from mfrl.protocol.errors import ConfigError

T = TypeVar("T")

Algorithm = Literal["mf", "sf", "random", "unidirectional"]  # random, unidirectional: baselines


class RemoteRef(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """A simulator service found on Zenoh by name and fidelity."""

    name: str
    fidelity: str
    instance: str | None = None  # None: every live instance, the load spread over them (InstancePool)
    timeout: float = 10.0  # seconds to wait for one reply
    wait: float = 10.0  # seconds to wait at start for a live instance to appear
    retry_for: float = 30.0  # seconds to keep retrying a call when the instance dies (0: never)

    def __post_init__(self) -> None:
        if self.timeout <= 0 or self.wait < 0 or self.retry_for < 0:
            raise ValueError("timeout must be positive; wait and retry_for must not be negative")


class FidelityConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """One fidelity, lowest first: an in-process simulator or a remote service."""

    name: str
    simulator: str | None = None  # built-in name ("gridworld") or "package.module:Class"
    options: dict[str, Any] = {}
    remote: RemoteRef | None = None

    def __post_init__(self) -> None:
        if (self.simulator is None) == (self.remote is None):
            raise ValueError(f"fidelity {self.name!r} needs exactly one of 'simulator' or 'remote'")
        if self.remote is not None and self.options:
            raise ValueError(f"fidelity {self.name!r}: 'options' apply to in-process simulators only")


class ZenohConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """The learner's Zenoh session; the command line's --mode/--connect/--listen override it."""

    mode: Literal["peer", "client", "router"] | None = None
    connect: list[str] = []
    listen: list[str] = []
    config_file: str | None = None
    multicast_scouting: str | None = None  # an interface ("lo"), "auto", or None: off


class OutputConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    json: str | None = None  # where to write the result (None: do not write)
    log: bool = True  # include the per-iteration log in the JSON


class CampaignConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """A falsification campaign: which simulators, which algorithm, how long, which seed."""

    fidelities: list[FidelityConfig]
    algorithm: Algorithm = "mf"
    iterations: int = 1000
    seed: int = 0
    initial_state: list[int] | None = None  # None: reset(seed) of the highest fidelity
    rho: str | None = None  # "package.module:function" mapping (d, state) -> state of d-1
    learner: LearnerSettings = LearnerSettings()
    zenoh: ZenohConfig = ZenohConfig()
    output: OutputConfig = OutputConfig()

    def __post_init__(self) -> None:
        if not self.fidelities:
            raise ValueError("at least one [[fidelities]] entry is needed")
        names = [f.name for f in self.fidelities]
        if len(set(names)) != len(names):
            raise ValueError(f"fidelity names must be distinct, got {names}")
        if self.iterations < 0:
            raise ValueError(f"iterations must be non-negative, got {self.iterations}")
        if self.seed < 0:
            raise ValueError(f"seed must be non-negative, got {self.seed}")
        if self.algorithm in ("mf", "unidirectional") and len(self.fidelities) < 2:
            raise ValueError(f"algorithm {self.algorithm!r} needs at least two fidelities")

    def to_dict(self) -> dict[str, Any]:
        return msgspec.to_builtins(self)


def _explain(e: msgspec.ValidationError) -> str:
    """msgspec says '... - at `$.learner`'; say it as a config key: 'learner'."""
    message, _, where = str(e).partition(" - at `$")
    where = where.rstrip("`").lstrip(".")
    unknown = re.fullmatch(r"Object contains unknown field `(.+)`", message)
    if unknown:
        key = f"{where}.{unknown.group(1)}" if where else unknown.group(1)
        return f"unknown config key '{key}'"
    return f"{message} (at config key '{where}')" if where else message


def parse_struct(data: dict[str, Any], schema: type[T], source: str) -> T:
    """Validate a decoded TOML document against ``schema``; problems name the key."""
    try:
        return msgspec.convert(data, schema, strict=True)
    except msgspec.ValidationError as e:
        raise ConfigError(f"{source}: {_explain(e)}") from None


def load_toml(path: str | Path, schema: type[T], what: str = "config file") -> T:
    """Read and validate one TOML file (a missing file or bad TOML is a ConfigError)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{what} {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    return parse_struct(data, schema, str(path))


def parse_config(data: dict[str, Any], source: str = "<config>") -> CampaignConfig:
    return parse_struct(data, CampaignConfig, source)


def load_config(path: str | Path) -> CampaignConfig:
    return load_toml(path, CampaignConfig)


def with_overrides(cfg: CampaignConfig, **overrides: Any) -> CampaignConfig:
    """Apply command-line overrides (None means: keep the file's value), re-validated."""
    data = cfg.to_dict()
    for key, value in overrides.items():
        if value is None:
            continue
        if key == "r_inc":
            data["learner"]["r_inc"] = value
        elif key == "json":
            data["output"]["json"] = value
        else:
            data[key] = value
    return parse_config(data, "command line")
