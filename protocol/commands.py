"""What the two command lines (``mfrl-sim``, ``mfrl-learner``) share: exit codes, ``--verbose``, a closed pipe.

Exit codes (the README's table is this one):

    0    done
    1    the command ran and its answer is "no": a conformance check found problems,
         an experiment ended with failed trials
    2    configuration or usage: a bad option or config key, a missing optional package
    3    unreachable: no live simulator or learner answered (``list``, ``status``,
         ``check --remote``, a campaign's remote fidelities), or a simulator failed for good
    130  interrupted (Ctrl-C) before the command finished (``experiment``; resumable)
    141  the reader of the output went away (``... | head``), as a shell reports SIGPIPE
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
from typing import Callable

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_CONFIG = 2
EXIT_UNREACHABLE = 3
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141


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
