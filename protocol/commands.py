"""What the two command lines (``mfrl-sim``, ``mfrl-learner``) share: exit codes, ``--verbose``, a closed pipe.

Exit codes (the docs' table is generated from EXIT_MEANINGS below; ``exit_code`` is the one mapping from an error):

    0    done, or stopped by SIGINT / SIGTERM (a campaign writes what it found so far)
    1    the command ran and its answer is "no": a conformance check found problems,
         an experiment ended with failed trials; or an internal error (a bug)
    2    configuration or usage: a bad option or config key, a plug-in that cannot be imported,
         a plug-in's or Gymnasium's options, a missing optional package (the key is named)
    3    a simulator: no live simulator or learner answered (``list``, ``status``,
         ``check --remote``, a campaign's remote fidelities), a refused connection, a timeout,
         no reply, a rejected request, a simulator failure, an invalid or malformed reply
    (``mfrl-learner result`` of a failed campaign exits as its ``run`` did: the code of the
    result's ``error_code``, 1 if it left no result: ``campaign_result_exit``)
    4    ``mfrl-learner result``: the campaign is queued or running (ask again later)
    5    ``mfrl-learner result``: the campaign was cancelled
    130  interrupted (Ctrl-C) before the command finished (``experiment``; resumable)
    141  the reader of the output went away (``... | head``), as a shell reports SIGPIPE
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
from typing import Callable

from mfrl.protocol.errors import ConfigError, MfrlError, error_code

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_CONFIG = 2
EXIT_UNREACHABLE = 3
EXIT_PENDING = 4
EXIT_CANCELLED = 5
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141

EXIT_CODES: dict[int, str] = {
    EXIT_OK: "done, or stopped by SIGINT / SIGTERM",
    EXIT_FAILED: "the answer is no (check found problems, failed trials), or an internal error",
    EXIT_CONFIG: "configuration, option or plug-in error (the message names the key)",
    EXIT_UNREACHABLE: "a simulator could not be reached, refused, failed, or answered invalid data",
    EXIT_PENDING: "result: the campaign is queued or running",
    EXIT_CANCELLED: "result: the campaign was cancelled",
    EXIT_INTERRUPTED: "interrupted before the command finished (resumable)",
    EXIT_BROKEN_PIPE: "the output's reader went away",
}
# What each code means to each command: the docs' exit-code table is generated from this
# (docs/generated/exit-codes.md, by dev/gen_docs.py; a test keeps the file equal to it).
EXIT_MEANINGS: dict[int, tuple[str, str]] = {  # code -> (mfrl-sim, mfrl-learner)
    EXIT_OK: ("done; a service or router stopped by SIGINT / SIGTERM",
              "done; a campaign stopped by SIGINT / SIGTERM (it still writes what it found)"),
    EXIT_FAILED: ("`check` found problems (the report lists them)",
                  "`experiment` ended with failed trials (the trials table says why); an internal error (a bug: "
                  "the traceback says where; the result is still written)"),
    EXIT_CONFIG: ("bad option or configuration; the message names it",
                  "bad option or config key, a plug-in that cannot be imported, a plug-in's or Gymnasium's options: "
                  "the message names the key (`fidelities[1].options`); `report` without matplotlib "
                  "(`pip install 'mfrl-falsify[report]'`)"),
    EXIT_UNREACHABLE: ("nothing live answered: `list` found no instance, `check --remote` found no service within "
                       "`--timeout`; or the simulator failed",
                       "a simulator: absent, refused the connection, timed out, gave no reply, rejected a request, "
                       "failed for good, or answered something invalid (`protocol`, `invalid_reply`); `status` found "
                       "no learner"),
    EXIT_PENDING: ("-", "`result`: the campaign is queued or running (ask again later)"),
    EXIT_CANCELLED: ("-", "`result`: the campaign was cancelled"),
    EXIT_INTERRUPTED: ("-", "`experiment` interrupted (Ctrl-C); rerun the same command to resume"),
    EXIT_BROKEN_PIPE: ("the reader of the output went away (`mfrl-sim ... \\| head`), as a shell reports SIGPIPE",
                       "the same (`mfrl-learner studies --json DB \\| head`)"),
}


def exit_code_table() -> str:
    """The exit codes of both commands as a Markdown table (the docs include it)."""
    rows = ["| code | `mfrl-sim` | `mfrl-learner` |", "| --- | --- | --- |"]
    rows += [f"| {code} | {sim} | {learner} |" for code, (sim, learner) in sorted(EXIT_MEANINGS.items())]
    return "\n".join(rows) + "\n"


# error codes (MfrlError.code) that are not about a simulator; every other code exits 3
_CODE_EXITS = {ConfigError.code: EXIT_CONFIG, MfrlError.code: EXIT_FAILED}


def exit_code_of_code(code: str | None) -> int:
    """The exit code for an error code (None: no error); unknown codes are simulator errors."""
    if code is None:
        return EXIT_OK
    return _CODE_EXITS.get(code, EXIT_UNREACHABLE)


def exit_code(error: BaseException | None) -> int:
    """The exit code for an error (None: success)."""
    return EXIT_OK if error is None else exit_code_of_code(error_code(error))


def campaign_result_exit(state: str, error_code: str | None = None) -> int:
    """``mfrl-learner result``'s exit code for a campaign in ``state`` (the daemon's queue states).

    A failed campaign exits with the code ``mfrl-learner run`` gave it - the daemon runs exactly
    that - so a script sees the same code wherever the campaign ran: its result's ``error_code``
    decides (3 for a simulator, 2 for configuration); a failure that left no error code (the
    worker died, or wrote no result) is 1.
    """
    if state == "failed":
        code = exit_code_of_code(error_code)
        return EXIT_FAILED if code == EXIT_OK else code
    return {"done": EXIT_OK, "queued": EXIT_PENDING, "running": EXIT_PENDING, "cancelled": EXIT_CANCELLED}[state]


def add_verbose_argument(parser: argparse.ArgumentParser, top: bool = False) -> None:
    """``--verbose`` on the command and on each subcommand (so it works before or after it).

    A subcommand's copy defaults to SUPPRESS, so it never resets a ``--verbose`` given before
    the subcommand.
    """
    parser.add_argument("--verbose", "-v", action="store_true", default=False if top else argparse.SUPPRESS,
                        help="log more (to stderr)")


def add_subcommand(sub: "argparse._SubParsersAction[argparse.ArgumentParser]", name: str,
                   summary: str) -> argparse.ArgumentParser:
    """A subcommand whose ``--help`` starts with its one-line summary, and that takes ``--verbose`` too."""
    p = sub.add_parser(name, help=summary, description=summary[0].upper() + summary[1:] + ".")
    add_verbose_argument(p)
    return p


def configure_logging(prog: str, verbose: bool) -> None:
    """INFO with ``--verbose``, else WARNING, to stderr with the command's name."""
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format=f"{prog}: %(levelname)s: %(message)s", stream=sys.stderr)


def exit_with(main: Callable[[], int]) -> int:
    """Run ``main``; if stdout's reader has gone (``| head``), exit quietly with EXIT_BROKEN_PIPE.

    The way the Python documentation recommends (note on SIGPIPE, module signal): point
    stdout at devnull so the interpreter's final flush does not raise again.
    """
    try:
        code = main()
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_BROKEN_PIPE


def run_command(prog: str, parser: argparse.ArgumentParser, argv: "list[str] | None",
                say: Callable[[MfrlError], str]) -> int:
    """One command line's whole run: parse ``argv``, set up logging, run the chosen subcommand.

    A ConfigError or another MfrlError is printed as ``{prog}: {say(error)}`` and exits with
    its code from the one mapping (``exit_code``); a closed output pipe exits quietly.
    """
    def main() -> int:
        args = parser.parse_args(argv)
        configure_logging(prog, args.verbose)
        try:
            return args.func(args)
        except MfrlError as e:
            print(f"{prog}: {say(e)}", file=sys.stderr)
            return exit_code(e)

    return exit_with(main)
