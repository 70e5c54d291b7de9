"""The one error hierarchy of mfrl-falsify.

Every error that can cross the wire carries a stable ``code`` (a short string) and a
human-readable message. A remote error reply is re-raised on the learner side as the
class registered for its code, so local and remote failures look the same.
"""
from __future__ import annotations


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


def error_from_code(code: str, message: str) -> MfrlError:
    """Rebuild the error class registered for ``code`` (unknown codes keep their code)."""
    cls = ERRORS_BY_CODE.get(code, MfrlError)
    return cls(message, code=code)


def error_code(error: BaseException) -> str:
    """The error code of any exception (``internal`` for anything not ours)."""
    return error.code if isinstance(error, MfrlError) else MfrlError.code
