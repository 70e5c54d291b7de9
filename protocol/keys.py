"""Every Zenoh key expression of mfrl-falsify is built here, and nowhere else.

    mfrl/v1/sim/{name}/{fidelity}/{instance}/{op}    queryables of one simulator instance
    mfrl/v1/alive/sim/{name}/{fidelity}/{instance}   its liveliness token
    mfrl/v1/learner/{instance}/progress              a learner daemon's publications
    mfrl/v1/learner/{instance}/status                its status queryable
    mfrl/v1/alive/learner/{instance}                 its liveliness token
    mfrl/v1/learnerd/{daemon}/{op}                   a campaign daemon's queryables (DAEMON_OPERATIONS)
    mfrl/v1/learnerd/{daemon}/progress               its queue, published on every change
    mfrl/v1/alive/learnerd/{daemon}                  its liveliness token

``op`` is one of ``OPERATIONS``: ``info``, the generative ones (reset, sample,
sample_batch) and the episodic ones (begin, step, end); a service declares all of them
and answers those of the other kind with an ``unsupported`` error. Every instance has keys of its own: two queryables on one
key would both receive (and both step) every query, so instances are told apart by key
and announced by liveliness, and a client picks one explicitly.
"""
from __future__ import annotations

import os
import socket
from dataclasses import dataclass

from mfrl.protocol.errors import ConfigError

PREFIX = "mfrl/v1"
GENERATIVE_OPERATIONS: tuple[str, ...] = ("reset", "sample", "sample_batch")
EPISODIC_OPERATIONS: tuple[str, ...] = ("begin", "step", "end")
OPERATIONS: tuple[str, ...] = ("info", *GENERATIVE_OPERATIONS, *EPISODIC_OPERATIONS, "stats")
_FORBIDDEN = set("/*$#?")


def check_chunk(value: object, what: str) -> str:
    """Return ``value`` if it can be one chunk of a key expression, else raise ConfigError.

    A chunk is a non-empty string without ``/ * $ # ?``, whitespace or control characters,
    and not starting with ``@`` (Zenoh reserves those chunks).
    """
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{what} must be a non-empty string, got {value!r}")
    bad = sorted({c for c in value if c in _FORBIDDEN or c.isspace() or not c.isprintable()})
    if bad:
        raise ConfigError(f"{what} {value!r} cannot be part of a key expression: it contains {''.join(bad)!r}"
                          " (not allowed: / * $ # ? whitespace)")
    if value.startswith("@"):
        raise ConfigError(f"{what} {value!r} cannot start with '@' (reserved by Zenoh)")
    return value


def default_instance() -> str:
    """A per-process instance id: host name and pid (a valid key chunk)."""
    host = "".join(c if c.isalnum() or c in "-_." else "-" for c in socket.gethostname()) or "host"
    return f"{host}-{os.getpid()}"


@dataclass(frozen=True, order=True)
class SimInstance:
    """One live simulator service: what its liveliness token names."""

    name: str
    fidelity: str
    instance: str

    def __post_init__(self) -> None:
        check_chunk(self.name, "simulator name")
        check_chunk(self.fidelity, "fidelity")
        check_chunk(self.instance, "instance")

    def __str__(self) -> str:
        return f"{self.name}/{self.fidelity}/{self.instance}"


def sim_prefix(sim: SimInstance) -> str:
    """Common prefix of one simulator instance's queryable keys."""
    return f"{PREFIX}/sim/{sim}"


def sim_key(sim: SimInstance, op: str) -> str:
    """Key of the queryable serving ``op`` for one simulator instance."""
    if op not in OPERATIONS:
        raise ValueError(f"unknown operation {op!r}; expected one of {OPERATIONS}")
    return f"{sim_prefix(sim)}/{op}"


def sim_alive_key(sim: SimInstance) -> str:
    """Key of the liveliness token a simulator instance declares while it serves."""
    return f"{PREFIX}/alive/sim/{sim}"


def sim_alive_pattern(name: str | None = None, fidelity: str | None = None) -> str:
    """Key expression matching the liveliness tokens of the named simulators (None: any)."""
    name = "*" if name is None else check_chunk(name, "simulator name")
    fidelity = "*" if fidelity is None else check_chunk(fidelity, "fidelity")
    return f"{PREFIX}/alive/sim/{name}/{fidelity}/*"


def alive_pattern() -> str:
    """Key expression matching every liveliness token of the project (simulators, learners)."""
    return f"{PREFIX}/alive/**"


def parse_sim_alive_key(key: str) -> SimInstance | None:
    """The instance a simulator liveliness key names, or None if ``key`` is not one."""
    head = f"{PREFIX}/alive/sim/"
    if not key.startswith(head):
        return None
    parts = key[len(head):].split("/")
    if len(parts) != 3:
        return None
    try:
        return SimInstance(*parts)
    except ConfigError:
        return None


def learner_progress_key(instance: str) -> str:
    """Key on which a learner daemon publishes its progress."""
    return f"{PREFIX}/learner/{check_chunk(instance, 'learner instance')}/progress"


def learner_status_key(instance: str) -> str:
    """Key of a learner daemon's status queryable."""
    return f"{PREFIX}/learner/{check_chunk(instance, 'learner instance')}/status"


def learner_alive_key(instance: str) -> str:
    """Key of the liveliness token a learner daemon declares while it runs."""
    return f"{PREFIX}/alive/learner/{check_chunk(instance, 'learner instance')}"


def learner_alive_pattern() -> str:
    """Key expression matching every learner daemon's liveliness token."""
    return f"{PREFIX}/alive/learner/*"


def parse_learner_alive_key(key: str) -> str | None:
    """The learner instance a liveliness key names, or None if ``key`` is not one."""
    head = f"{PREFIX}/alive/learner/"
    if not key.startswith(head) or "/" in key[len(head):]:
        return None
    instance = key[len(head):]
    try:
        return check_chunk(instance, "learner instance")
    except ConfigError:
        return None


DAEMON_OPERATIONS: tuple[str, ...] = ("submit", "status", "result", "cancel")


def daemon_key(daemon: str, op: str) -> str:
    """Key of a campaign daemon's queryable for ``op`` (or its ``progress`` publication)."""
    if op not in DAEMON_OPERATIONS + ("progress",):
        raise ValueError(f"unknown daemon operation {op!r}; expected one of {DAEMON_OPERATIONS}")
    return f"{PREFIX}/learnerd/{check_chunk(daemon, 'daemon instance')}/{op}"


def daemon_alive_key(daemon: str) -> str:
    """Key of the liveliness token a campaign daemon declares while it runs."""
    return f"{PREFIX}/alive/learnerd/{check_chunk(daemon, 'daemon instance')}"


def daemon_alive_pattern() -> str:
    return f"{PREFIX}/alive/learnerd/*"


def parse_daemon_alive_key(key: str) -> str | None:
    """The daemon a liveliness key names, or None if ``key`` is not one."""
    head = f"{PREFIX}/alive/learnerd/"
    if not key.startswith(head) or "/" in key[len(head):]:
        return None
    try:
        return check_chunk(key[len(head):], "daemon instance")
    except ConfigError:
        return None
