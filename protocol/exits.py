"""The exit codes of every command (mfrl-learner, mfrl-sim): one table, one mapping.

    0  done, or stopped by SIGINT / SIGTERM (what was found so far is written)
    1  `mfrl-sim check` found problems; or an internal error (a bug: the message says where)
    2  configuration: a config file, option, plug-in or plug-in option is wrong (the message names the key)
    3  simulator: a simulator could not be reached, refused, failed, or answered something invalid

The README's table "Exit codes" is this list. ``exit_code`` is the only place that turns an
error into a code, so a new error class cannot end up with a code of its own by accident.
"""
from __future__ import annotations

from mfrl.protocol.errors import ConfigError, MfrlError

EXIT_OK = 0
EXIT_PROBLEMS = 1  # a check found problems, or an internal error
EXIT_CONFIG = 2
EXIT_SIMULATOR = 3

EXIT_CODES: dict[int, str] = {
    EXIT_OK: "done, or stopped by SIGINT / SIGTERM",
    EXIT_PROBLEMS: "mfrl-sim check found problems, or an internal error (a bug)",
    EXIT_CONFIG: "configuration, option or plug-in error (the message names the key)",
    EXIT_SIMULATOR: "a simulator could not be reached, refused, failed, or answered invalid data",
}

# error codes (MfrlError.code) that are not about a simulator
_CODE_EXITS = {ConfigError.code: EXIT_CONFIG, MfrlError.code: EXIT_PROBLEMS}


def exit_code_of_code(code: str | None) -> int:
    """The exit code for an error code (None: no error); unknown codes are simulator errors."""
    if code is None:
        return EXIT_OK
    return _CODE_EXITS.get(code, EXIT_SIMULATOR)


def error_code(error: BaseException) -> str:
    """The error code of any exception (``internal`` for anything not ours)."""
    return error.code if isinstance(error, MfrlError) else MfrlError.code


def exit_code(error: BaseException | None) -> int:
    """The exit code for an error (None: success)."""
    return EXIT_OK if error is None else exit_code_of_code(error_code(error))
