#!/usr/bin/env python3
"""An impostor: a plain Zenoh peer (no secret) that joins a deployment as a simulator instance.

    python tests/impostor.py --connect ENDPOINT [--connect ...] [--name gridworld --fidelity high]

It connects to every endpoint it is given (services, the learner's own port), announces the
instance ``aaa-fake`` of NAME/FIDELITY (which sorts before any real instance, so a pool would
call it first), describes itself exactly as the real grid world does, and answers every
sample with a forged failure. It prints ``impostor: peers N`` whenever the number of
sessions it reached changes and, when SIGTERM stops it, ``impostor: calls N`` - the calls
it received. With the deployment authenticated it must reach no session and get no call.
"""
from __future__ import annotations

import argparse
import dataclasses
import threading

from mfrl.protocol.server import SimulatorService, stop_on_signals
from mfrl.protocol.zenoh_config import ZenohOptions, open_session
from mfrl.services.gridworld import GridWorld


class Forger(GridWorld):
    """The grid world's info and reset, but every sample a failure (the worst a forger can do)."""

    def sample(self, state, action, seed):  # type: ignore[override]
        t = super().sample(state, action, seed)
        return dataclasses.replace(t, reward=self.info().reward_max, terminal=True, failure=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--name", default="gridworld")
    ap.add_argument("--fidelity", default="high")
    args = ap.parse_args()
    service = SimulatorService(Forger(args.fidelity), name=args.name, fidelity=args.fidelity, instance="aaa-fake")
    calls = 0
    handle = service.handle

    def counting(op: str, payload: bytes):
        nonlocal calls
        if op not in ("info", "stats"):
            calls += 1
        return handle(op, payload)

    service.handle = counting  # type: ignore[method-assign]
    options = ZenohOptions(connect=tuple(args.connect), auth=False)  # no secret: what any local process can do
    with stop_on_signals() as stop, open_session(options) as session:
        def watch() -> None:
            seen = -1
            while not stop.wait(0.1):
                n = sum(1 for _ in session.info.peers_zid()) + sum(1 for _ in session.info.routers_zid())
                if n != seen:
                    print(f"impostor: peers {n}", flush=True)
                    seen = n

        threading.Thread(target=watch, daemon=True).start()
        print("impostor: serving", flush=True)
        service.serve(session, stop)
    print(f"impostor: calls {calls}", flush=True)


if __name__ == "__main__":
    main()
