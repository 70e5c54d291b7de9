"""A benchmark's printed report, kept as the file the documentation includes.

    python benchmarks/bench_remote.py --record      # prints as always, and writes docs/results/bench/bench_remote.md

Every figure the docs quote about speed comes from such a file, written by the run that
measured it (never retyped): the file holds the command, the date, the machine's load and
cores, the versions, and the report exactly as printed. ``run(main)`` is each benchmark's
entry point: without ``--record`` it only runs ``main``.
"""
from __future__ import annotations

import contextlib
import datetime
import io
import os
import platform
import sys
from importlib import metadata
from pathlib import Path
from typing import Callable

OUT = Path(__file__).resolve().parent.parent / "docs" / "results" / "bench"


class _Tee(io.TextIOBase):
    def __init__(self, *streams) -> None:
        self.streams = streams

    def write(self, text: str) -> int:
        for s in self.streams:
            s.write(text)
            s.flush()
        return len(text)


def _versions() -> str:
    names = ("mfrl-falsify", "eclipse-zenoh", "numpy", "msgpack")
    found = []
    for n in names:
        try:
            found.append(f"{n} {metadata.version(n)}")
        except metadata.PackageNotFoundError:
            pass
    return ", ".join([f"Python {platform.python_version()}", *found])


def run(main: Callable[[], int | None], name: str | None = None) -> int:
    """Run a benchmark's ``main``; with ``--record`` in argv, also write its report's file
    (``name``.md, by default the script's name: a benchmark of several parts names each part's)."""
    record = "--record" in sys.argv[1:]
    if not record:
        return main() or 0
    sys.argv = [a for a in sys.argv if a != "--record"]
    script = Path(sys.argv[0]).stem
    name = name or script
    command = " ".join(["python", f"benchmarks/{script}.py", *sys.argv[1:]])
    load_before = os.getloadavg()[0]
    started = datetime.datetime.now(datetime.timezone.utc)
    captured = io.StringIO()
    with contextlib.redirect_stdout(_Tee(sys.stdout, captured)):
        code = main() or 0
    load_after = os.getloadavg()[0]
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{name}.md").write_text(
        f"Written by `{command} --record` on {started:%Y-%m-%d %H:%M} UTC (exit {code}); "
        f"{os.cpu_count()} cores, load average {load_before:.1f} at the start and {load_after:.1f} at the end "
        f"(the machine is shared: figures under load differ from a quiet machine's); {_versions()}.\n\n"
        "```text\n" + captured.getvalue().rstrip("\n") + "\n```\n")
    return code
