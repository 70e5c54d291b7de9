"""One campaign of the daemon, in a child process: ``mfrl-learner run`` of a stored config.

    python -m mfrl.learner.campaign.worker CONFIG.json RESULT.json --parent PID --instance ID [zenoh options]

The config is the JSON the daemon's queue holds (validated again here); the result is
written to RESULT.json by the same code as ``mfrl-learner run --json``; the exit code is
``run``'s. With ``--checkpoint PATH`` it checkpoints as ``run --checkpoint PATH --resume`` does.
The process exits at once, writing nothing, when the daemon (``--parent``) is gone: a
SIGKILLed daemon starts the campaign again when it restarts, from its last checkpoint.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

from mfrl.learner.campaign.cli import run_config
from mfrl.protocol.commands import EXIT_CONFIG
from mfrl.learner.campaign.config import parse_config, with_overrides
from mfrl.protocol.errors import ConfigError
from mfrl.protocol.zenoh_config import add_zenoh_arguments


def _watch(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(0.2)
    os._exit(1)  # orphaned: the daemon died


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mfrl-learner-worker")
    ap.add_argument("config")
    ap.add_argument("result")
    ap.add_argument("--parent", type=int, required=True)
    ap.add_argument("--instance", required=True)
    ap.add_argument("--checkpoint", metavar="PATH", help="checkpoint the campaign there and resume from it if it exists")
    ap.add_argument("--checkpoint-every", type=int, default=100, metavar="N")
    add_zenoh_arguments(ap)
    args = ap.parse_args(argv)
    threading.Thread(target=_watch, args=(args.parent,), daemon=True).start()
    try:
        cfg = with_overrides(parse_config(json.loads(Path(args.config).read_text()), args.config), json=args.result)
    except ConfigError as e:
        print(f"mfrl-learner: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    args.quiet, args.wait_for_simulators = True, None
    args.resume = args.checkpoint is not None  # a restarted daemon's campaign goes on from its last checkpoint
    return run_config(cfg, args)


if __name__ == "__main__":
    sys.exit(main())
