"""Campaign configuration: one TOML file, validated whole before anything runs.

Every table is a typed struct that rejects unknown keys, so a typo such as ``gama`` is
an error naming ``learner.gama`` rather than a silently ignored setting. The [learner]
table is first filled from its profile (``settings.resolve_profile``: the product defaults
unless it says ``profile = "paper"``), so a parsed config records every value it ran with.
"""
from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, Callable, Literal, TypeVar

import msgspec

from mfrl.learner.settings import LearnerSettings, resolve_profile
from mfrl.protocol.errors import ConfigError

T = TypeVar("T")

Algorithm = Literal["mf", "sf", "random", "cross-entropy", "unidirectional"]  # the last three: baselines
HIGHEST_ONLY = ("sf", "random", "cross-entropy")  # algorithms that use the highest fidelity alone


DEFAULT_WAIT_S = 120.0


class RemoteRef(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """A simulator service found on Zenoh by name and fidelity."""

    name: str
    fidelity: str
    instance: str | None = None  # None: every live instance, the load spread over them (InstancePool)
    timeout: float = 10.0  # seconds to wait for one reply
    # seconds to wait at start for a live instance to appear: a service declares itself once its
    # simulator is built, which can take tens of seconds (highway-env's imports on a loaded machine)
    wait: float = DEFAULT_WAIT_S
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
    known_samples: int | None = None  # samples that make a pair known here (None: 1 if trusted deterministic, else m)

    def __post_init__(self) -> None:
        if self.known_samples is not None and self.known_samples < 1:
            raise ValueError(f"fidelity {self.name!r}: known_samples must be at least 1, got {self.known_samples}")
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
    secret_file: str | None = None  # the shared secret (None: the per-user one; docs/security.md)
    auth: bool = True  # false: no authentication (--no-auth)


class OutputConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    json: str | None = None  # where to write the result (None: do not write)
    log: bool = True  # include the per-iteration log in the JSON


class CampaignConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """A falsification campaign: which simulators, which algorithm, how long, which seed."""

    fidelities: list[FidelityConfig]
    algorithm: Algorithm = "mf"
    iterations: int = 1000  # 0: no iteration limit (needs hf_budget)
    hf_budget: int | None = None  # most fidelity-D samples: search, checks and reproduction re-runs together
    lf_budget: int | None = None  # most samples of all lower fidelities together (search samples)
    time_budget_s: float | None = None  # most wall-clock seconds of the search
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
        for name, limit in (("hf_budget", self.hf_budget), ("lf_budget", self.lf_budget),
                            ("time_budget_s", self.time_budget_s)):
            if limit is not None and limit < 0:
                raise ValueError(f"{name} must be non-negative, got {limit}")
        if self.iterations == 0 and self.hf_budget is None and self.time_budget_s is None and (
                self.lf_budget is None or self.algorithm in HIGHEST_ONLY):
            raise ValueError("iterations = 0 means no iteration limit, which needs a budget: hf_budget or "
                             "time_budget_s (or lf_budget, for an algorithm that samples the lower fidelities)")
        if self.seed < 0:
            raise ValueError(f"seed must be non-negative, got {self.seed}")
        if self.algorithm in ("mf", "unidirectional") and len(self.fidelities) < 2:
            raise ValueError(f"algorithm {self.algorithm!r} needs at least two fidelities")

    def to_dict(self) -> dict[str, Any]:
        return msgspec.json.decode(msgspec.json.encode(self))  # JSON-plain (tuples as lists), as a result holds it

    @property
    def iteration_limit(self) -> int | None:
        """The search's iteration limit (None: none, the HF budget ends the run)."""
        return self.iterations or None

    def known_samples(self) -> list[int | None]:
        """Each fidelity's configured known threshold, lowest first (None: the learner decides)."""
        return [f.known_samples for f in self.fidelities]


def with_profile(data: Any) -> Any:
    """The decoded document with its [learner] table filled from its profile."""
    if not isinstance(data, dict):
        return data
    return {**data, "learner": resolve_profile(data.get("learner", {}))}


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


def load_toml(path: str | Path, schema: type[T], what: str = "config file",
              transform: Callable[[Any], Any] = lambda d: d) -> T:
    """Read and validate one TOML file (a missing file or bad TOML is a ConfigError);
    ``transform`` prepares the decoded document (profiles)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{what} {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    return parse_struct(transform(data), schema, str(path))


def parse_config(data: dict[str, Any], source: str = "<config>") -> CampaignConfig:
    return parse_struct(with_profile(data), CampaignConfig, source)


def load_config(path: str | Path) -> CampaignConfig:
    return load_toml(path, CampaignConfig, transform=with_profile)


def with_overrides(cfg: CampaignConfig, **overrides: Any) -> CampaignConfig:
    """Apply command-line overrides (None means: keep the file's value), re-validated."""
    data = cfg.to_dict()
    for key, value in overrides.items():
        if value is None:
            continue
        if key in ("r_inc", "temperature", "workers"):
            data["learner"][key] = value
        elif key == "json":
            data["output"]["json"] = value
        else:
            data[key] = value
    return parse_config(data, "command line")
