"""One simulator object per slot of the concurrent search, for episodic fidelities (``workers`` = N > 1).

An episodic simulator holds one open episode per object (a remote proxy: one episode id on
its service). The concurrent search (learner/concurrent.py) has N trajectories in flight, so
an episodic fidelity needs N objects: slot j's trajectory is an episode of object j.

* ``SlotSimulators(objects)`` is those N objects as one simulator: to everything that uses
  one object at a time (the campaign's first-contact checks, ``simulator_record``, a
  ``workers = 1`` caller) it is its first object; ``close`` closes them all.
  ``learner/campaign/build.py`` builds one for an episodic fidelity when ``workers`` > 1 (N
  objects from the same spec in-process; N connections spread over the service's instances,
  see ``remote_slots`` there), and ``MFRLFalsify`` takes slot j's objects from it
  (``slot_objects``).
* ``run_all`` runs calls at once, one thread each (a remote call blocks on its Zenoh query,
  so the slots' steps run in parallel on their instances), and returns their results in the
  order given - or raises the first error, in that order, once every call has returned.
"""
from __future__ import annotations

from concurrent.futures import Executor, wait
from typing import Any, Callable, Sequence, TypeVar

from mfrl.protocol.simulator import AnySimulator

T = TypeVar("T")


class SlotSimulators:
    """N objects of one episodic fidelity, slot j's trajectory on object j; as a simulator, object 0."""

    def __init__(self, objects: Sequence[AnySimulator]) -> None:
        if not objects:
            raise ValueError("SlotSimulators needs at least one simulator object")
        self.objects = list(objects)

    def __repr__(self) -> str:
        return f"SlotSimulators({len(self.objects)} x {self.objects[0]!r})"

    def __getattr__(self, name: str) -> Any:  # info, begin, step, end, ... of object 0
        if name == "objects":  # (not yet set: copy, unpickling)
            raise AttributeError(name)
        return getattr(self.objects[0], name)

    def instances_used(self) -> list[str]:
        """The service instances any of the objects used (remote ones)."""
        used: set[str] = set()
        for sim in self.objects:
            fn = getattr(sim, "instances_used", None)
            if callable(fn):
                used.update(fn())
        return sorted(used)

    def close(self) -> None:
        for sim in self.objects:
            close = getattr(sim, "close", None)
            if callable(close):
                close()


def slot_objects(sims: Sequence[AnySimulator]) -> list[list[AnySimulator] | None]:
    """Per fidelity, its slot objects (a ``SlotSimulators``'), else None."""
    return [list(sim.objects) if isinstance(sim, SlotSimulators) else None for sim in sims]


def run_all(executor: Executor | None, calls: Sequence[Callable[[], T]]) -> list[T]:
    """Every call at once on ``executor`` (one by one without one, or for a single call); their
    results in order, or the first error in order once all have returned (no call is left running)."""
    if executor is None or len(calls) <= 1:
        return [call() for call in calls]
    futures = [executor.submit(call) for call in calls]
    wait(futures)
    for f in futures:
        e = f.exception()
        if e is not None:
            raise e
    return [f.result() for f in futures]
