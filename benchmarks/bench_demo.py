#!/usr/bin/env python3
"""Wall time of the embedded-default run (`mfrl-learner demo`), start to finish.

    python benchmarks/bench_demo.py [--repeats 3]

Times the whole command - starting the two grid-world services, the 1000-iteration MF
search through Zenoh, writing the result, stopping the services - and, as the reference
measured in the same run, the same campaign with in-process simulators
(`mfrl-learner demo --in-process`). Both must give the same search result.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed(*extra: str, out: Path) -> tuple[float, dict]:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mfrl.learner", "demo", "--quiet", "--json", str(out), *extra],
                   check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    return wall, json.loads(out.read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        services, local = [], []
        for _ in range(args.repeats):
            w, remote = timed(out=Path(tmp) / "remote.json")
            services.append((w, remote["wall_time_s"]))
            w, inproc = timed("--in-process", out=Path(tmp) / "local.json")
            local.append((w, inproc["wall_time_s"]))
        same = all(remote[k] == inproc[k] for k in ("samples", "plausibility_samples", "failures", "log"))
    med = lambda xs, i: statistics.median(x[i] for x in xs)  # noqa: E731
    print(f"{'figure':44} {'services (demo)':>16} {'in-process (reference)':>24}")
    print(f"{'whole command, wall time (median of ' + str(args.repeats) + ')':44} {med(services, 0):>14.2f} s {med(local, 0):>22.2f} s")
    print(f"{'of which the search itself':44} {med(services, 1):>14.2f} s {med(local, 1):>22.2f} s")
    print(f"samples: {remote['samples']}, plausibility {remote['plausibility_samples']}; "
          f"identical search results: {'yes' if same else 'NO'}")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from record import run
    sys.exit(run(main))
