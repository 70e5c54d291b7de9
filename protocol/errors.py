"""The one error hierarchy of mfrl-falsify.

Every error that can cross the wire carries a stable ``code`` (a short string) and a
human-readable message. A remote error reply is re-raised on the learner side as the
class registered for its code, so local and remote failures look the same.
"""
from __future__ import annotations


MAX_MESSAGE = 1024  # characters of a message kept from a simulator (logs, results); the rest is cut


def bounded(text: str, limit: int = MAX_MESSAGE) -> str:
    """``text`` cut to about ``limit`` characters, saying how much was left out (a service's
    message, or a value it sent, must not flood a log or a result)."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text) - limit} more characters cut)"


class MfrlError(Exception):
    """Base class: every error of this project has a code and a message."""

    code = "internal"

    def __init__(self, message: str, *, code: str | None = None) -> None:
        super().__init__(message)
        if code is not None:
            self.code = code

    @property
    def message(self) -> str:
        return str(self.args[0]) if self.args else ""


class ConfigError(MfrlError):
    """A configuration file or option is wrong (unknown key, wrong type, bad value).

    ``key`` is the config key (or part of one) the error is about, if the raiser knows it:
    the campaign prefixes it with where that part sits (``fidelities[1].options``).
    """

    code = "config"

    def __init__(self, message: str, *, code: str | None = None, key: str | None = None) -> None:
        super().__init__(message, code=code)
        self.key = key


class SimulatorError(MfrlError):
    """A simulator rejected a request or failed while serving it."""

    code = "simulator"


class InvalidRequest(SimulatorError):
    """A request names a state, action or seed the simulator cannot take."""

    code = "invalid_request"


class InvalidReply(SimulatorError):
    """A simulator's result breaks its own ``info`` (state out of bounds, reward beyond the
    announced range, a failure that is not terminal, wrong types); ``field``, ``value`` say which."""

    code = "invalid_reply"

    def __init__(self, message: str, *, code: str | None = None, field: str | None = None,
                 value: object = None) -> None:
        super().__init__(message, code=code)
        self.field, self.value = field, value


class ProtocolError(MfrlError):
    """A message is malformed, of an unknown version, or otherwise not ours."""

    code = "protocol"


class SimulatorUnavailable(SimulatorError):
    """No instance of the named simulator answered (absent, killed or frozen)."""

    code = "unavailable"


class SimulatorSilent(SimulatorError):
    """A live instance (its liveliness token is up) gave no reply at all: its query handler most
    likely raised without answering (or an access-control rule dropped the query). Not retried:
    the same query would meet the same fault."""

    code = "no_reply"


class SimulatorTimeout(SimulatorUnavailable):
    """The simulator did not reply within the timeout."""

    code = "timeout"


class UnsupportedOperation(SimulatorError):
    """The operation is not one of this simulator's kind (``sample`` on an episodic one...)."""

    code = "unsupported"


class UnknownEpisode(SimulatorError):
    """The episode id is not open on this instance: never begun, ended, or idle too long."""

    code = "unknown_episode"


class TooManyEpisodes(SimulatorError):
    """The service holds as many open episodes as it allows; end some, or wait for idle ones to expire."""

    code = "too_many_episodes"


ERRORS_BY_CODE: dict[str, type[MfrlError]] = {
    cls.code: cls
    for cls in (MfrlError, ConfigError, SimulatorError, InvalidRequest, InvalidReply, ProtocolError,
                SimulatorUnavailable, SimulatorSilent, SimulatorTimeout, UnsupportedOperation, UnknownEpisode,
                TooManyEpisodes)
}


# the codes a service may send (PROTOCOL.md section 5); the others are raised by clients only
WIRE_CODES = frozenset({InvalidRequest.code, UnsupportedOperation.code, UnknownEpisode.code, TooManyEpisodes.code,
                        ProtocolError.code, SimulatorError.code, ConfigError.code, MfrlError.code})


def error_from_code(code: str, message: str) -> MfrlError:
    """The error a service's error reply stands for: the class registered for ``code``, the
    message bounded (``bounded``). A code no service may send - unknown, or one only clients
    raise (``unavailable``...) - is a ``simulator`` error; ``remote_code`` keeps the original."""
    cls = ERRORS_BY_CODE[code] if code in WIRE_CODES else SimulatorError
    error = cls(bounded(message))
    if cls is SimulatorError and code != SimulatorError.code:
        error.args = (f"{error.message} (the service sent the error code {bounded(code, 64)!r}, "
                      "which is not one of the protocol's)",)
    error.remote_code = code  # type: ignore[attr-defined]
    return error


def error_code(error: BaseException) -> str:
    """The error code of any exception (``internal`` for anything not ours)."""
    return error.code if isinstance(error, MfrlError) else MfrlError.code
