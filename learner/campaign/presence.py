"""A running learner's presence on Zenoh: liveliness, progress and status of one campaign run.

(Not the campaign daemon, which is campaign_daemon.py: this is what every running learner
shows, started by ``mfrl-learner run`` or by the daemon's worker.)

While it runs, a learner

* declares a liveliness token ``mfrl/v1/alive/learner/{instance}`` (``mfrl-learner status``
  finds running learners by it),
* publishes its progress on ``mfrl/v1/learner/{instance}/progress`` (at most every
  ``publish_every_s`` seconds, and always at the end),
* answers queries on ``mfrl/v1/learner/{instance}/status`` with the same ``LearnerStatus``.

The search runs in the main thread; Zenoh callbacks only read the last snapshot, which is
replaced whole (never mutated), so they never wait for the search.
"""
from __future__ import annotations

import time
from typing import Any

from mfrl.learner.results import IterationRecord, SearchResult
from mfrl.protocol import keys
from mfrl.protocol.messages import LearnerStatus, encode_learner_status, error_reply


class LearnerPresence:
    """Liveliness token, progress publisher and status queryable of one learner run."""

    def __init__(self, session: Any, instance: str, *, algorithm: str, iterations: int, seed: int,
                 fidelities: list[str], publish_every_s: float = 0.2) -> None:
        keys.check_chunk(instance, "learner instance")
        self.session = session
        self.instance = instance
        self.publish_every_s = publish_every_s
        self._start = time.monotonic()
        self._last_publish = 0.0
        self.status = LearnerStatus(
            instance=instance, state="running", algorithm=algorithm, iteration=0, iterations=iterations,
            seed=seed, samples={f: 0 for f in fidelities}, plausibility_samples=0, failures=0,
            confirmed_failures=0, fidelity=fidelities[0], elapsed_s=0.0)
        self._declared: list[Any] = []

    def __enter__(self) -> "LearnerPresence":
        self._publisher = self.session.declare_publisher(keys.learner_progress_key(self.instance))
        self._declared = [
            self._publisher,
            self.session.declare_queryable(keys.learner_status_key(self.instance), self._on_status),
            self.session.liveliness().declare_token(keys.learner_alive_key(self.instance)),
        ]
        self._publish()
        return self

    def __exit__(self, *exc: object) -> None:
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - the session may already be closing
                pass
        self._declared = []

    def _on_status(self, query: Any) -> None:
        try:
            query.reply(query.key_expr, encode_learner_status(self.status))
        except Exception as e:  # noqa: BLE001 - never leave a query unanswered
            query.reply_err(error_reply(e))

    def _publish(self) -> None:
        self._last_publish = time.monotonic()
        self._publisher.put(encode_learner_status(self.status))

    def _snapshot(self, **changes: Any) -> None:
        fields = {f: getattr(self.status, f) for f in self.status.__struct_fields__}
        fields.update(changes, elapsed_s=round(time.monotonic() - self._start, 3))
        self.status = LearnerStatus(**fields)

    def on_iteration(self, record: IterationRecord) -> None:
        self._snapshot(iteration=record.iteration, samples=dict(record.samples),
                       plausibility_samples=record.plausibility_samples, failures=record.distinct_failures,
                       confirmed_failures=record.confirmed, fidelity=record.fidelity)
        if time.monotonic() - self._last_publish >= self.publish_every_s:
            self._publish()

    def finish(self, result: SearchResult | None, error: str | None = None) -> None:
        """Publish the final status: finished, stopped (signal) or failed (error)."""
        error = error or (result.error if result else None)
        state = "failed" if error else "stopped" if result is not None and result.stopped_early else "finished"
        changes: dict[str, Any] = {"state": state, "error": error}
        if result is not None:
            changes.update(iteration=result.iterations, samples=dict(result.samples),
                           plausibility_samples=result.plausibility_samples, failures=len(result.scenarios),
                           confirmed_failures=len(result.failures))
        self._snapshot(**changes)
        self._publish()
