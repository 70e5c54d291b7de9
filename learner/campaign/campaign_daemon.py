"""The campaign daemon (``mfrl-learner daemon``): a long-lived learner service with a queue.

It takes whole campaign configs over Zenoh (``submit``; never code), keeps them in its
SQLite queue (queue.py), runs them one or ``parallel`` at a time, publishes its queue on
every change, and answers ``status``, ``result`` and ``cancel`` (keys.daemon_key; messages
in protocol/messages.py, documented in PROTOCOL.md).

Each campaign runs in a child process (``python -m mfrl.learner.campaign.worker``): exactly
``mfrl-learner run CONFIG --json PATH`` of the stored config, in its own Zenoh session
(connected to the daemon's own endpoint and to the daemon's --connect endpoints), so the
result file is the same JSON and a campaign that crashes cannot take the daemon with it.
The child exits when the daemon dies; the queue does not: started again after a SIGKILL,
the daemon puts the campaigns that were running back at the head of the queue and runs
them again from their last checkpoint (``ID/checkpoint.msgpack``, as ``run --checkpoint
--resume``; the result equals an uninterrupted run).

A config that names Python code to import - a ``module:Class`` simulator, a ``rho``, a
Gymnasium ``module:Env`` id - is refused unless its module was allowed with
``--allow-module``: a submission may come from any host that reaches the daemon.
"""
from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from mfrl.learner.campaign.config import CampaignConfig, parse_config
from mfrl.learner.campaign.queue import CampaignQueue
from mfrl.protocol import keys
from mfrl.protocol.errors import ConfigError, InvalidRequest, MfrlError
from mfrl.protocol.messages import (CampaignList, CampaignQuery, CampaignResult, CampaignSubmit, decode_daemon,
                                    decode_learner_status, encode_daemon, error_reply)

log = logging.getLogger("mfrl.learnerd")


def code_modules(cfg: CampaignConfig) -> set[str]:
    """The Python modules a config would import: plug-in simulators, rho, Gymnasium entry points."""
    out = set()
    for fid in cfg.fidelities:
        if fid.simulator and ":" in fid.simulator:
            out.add(fid.simulator.partition(":")[0])
        if fid.simulator == "gym" and ":" in str(fid.options.get("env_id", "")):
            out.add(str(fid.options["env_id"]).partition(":")[0])
    if cfg.rho:
        out.add(cfg.rho.partition(":")[0])
    return out


def check_allowed(cfg: CampaignConfig, allowed: set[str]) -> None:
    refused = sorted(code_modules(cfg) - allowed)
    if refused:
        raise ConfigError(f"this config imports Python code from {', '.join(refused)}; the daemon runs such "
                          f"configs only if started with --allow-module {' --allow-module '.join(refused)}")


@dataclass
class _Running:
    proc: Any  # a subprocess.Popen, or a DaskCampaign (learner/campaign/dask_campaigns.py): the same calls
    out: Path
    log_path: Path


class CampaignDaemon:
    """Queryables, liveliness, progress and the run loop of one campaign daemon."""

    def __init__(self, session: Any, name: str, queue: CampaignQueue, workdir: Path, *, parallel: int = 1,
                 allow_modules: set[str] | None = None, child_args: list[str] | None = None,
                 dask_client: Any = None) -> None:
        """``dask_client``: run each campaign as a task of that Dask cluster instead of a local child
        (learner/campaign/dask_campaigns.py)."""
        keys.check_chunk(name, "daemon instance")
        if parallel < 1:
            raise ConfigError(f"--parallel must be at least 1, got {parallel}")
        self.session, self.name, self.queue, self.workdir = session, name, queue, Path(workdir)
        self.parallel = parallel
        self.allowed = set(allow_modules or ())
        self.child_args = list(child_args or [])
        self.dask_client = dask_client
        self.running: dict[str, _Running] = {}
        self.progress: dict[str, int] = {}  # campaign -> last iteration its child published
        self._lock = threading.Lock()  # the queue is used from Zenoh callbacks and the main loop
        self._wake = threading.Event()
        self._declared: list[Any] = []

    # -- Zenoh -------------------------------------------------------------------------------

    def __enter__(self) -> "CampaignDaemon":
        handlers: dict[str, Callable[[Any], Any]] = {"submit": self._submit, "status": self._status,
                                                     "result": self._result, "cancel": self._cancel}
        self._publisher = self.session.declare_publisher(keys.daemon_key(self.name, "progress"))
        self._declared = [self._publisher]
        self._declared += [self.session.declare_queryable(keys.daemon_key(self.name, op), self._answer(fn))
                           for op, fn in handlers.items()]
        self._declared.append(self.session.declare_subscriber(f"{keys.PREFIX}/learner/*/progress", self._on_progress))
        self._declared.append(self.session.liveliness().declare_token(keys.daemon_alive_key(self.name)))
        return self

    def __exit__(self, *exc: object) -> None:
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - the session may be closing
                pass
        self._declared = []

    def _answer(self, fn: Callable[[Any], Any]) -> Callable[[Any], None]:
        def on_query(query: Any) -> None:
            try:
                payload = query.payload
                request = decode_daemon(b"" if payload is None else payload.to_bytes())
                with self._lock:
                    reply = fn(request)
                query.reply(query.key_expr, encode_daemon(reply))
            except BaseException as e:  # noqa: BLE001 - every query gets an answer
                try:
                    query.reply_err(error_reply(e))
                except BaseException:  # noqa: BLE001
                    pass

        return on_query

    def _on_progress(self, sample: Any) -> None:
        try:
            status = decode_learner_status(sample.payload.to_bytes())
        except MfrlError:
            return
        self.progress[status.instance] = status.iteration

    def _list(self, cid: str | None) -> CampaignList:
        infos = self.queue.info(cid)
        if cid is not None and not infos:
            raise InvalidRequest(f"daemon {self.name} has no campaign {cid!r}")
        return CampaignList(daemon=self.name, campaigns=[self._with_progress(i) for i in infos])

    def _with_progress(self, info: Any) -> Any:
        import msgspec

        it = self.progress.get(info.id)
        return msgspec.structs.replace(info, iteration=it) if it is not None and info.state == "running" else info

    def _submit(self, request: Any) -> CampaignList:
        if not isinstance(request, CampaignSubmit):
            raise InvalidRequest(f"the submit key takes a campaign_submit, got a {type(request).__name__}")
        cfg = parse_config(request.config, "submitted config")
        check_allowed(cfg, self.allowed)
        cid = self.queue.submit(cfg.to_dict())
        log.info("campaign %s queued", cid)
        self._changed()
        return self._list(cid)

    def _query_id(self, request: Any, op: str) -> str | None:
        if not isinstance(request, CampaignQuery):
            raise InvalidRequest(f"the {op} key takes a campaign_query, got a {type(request).__name__}")
        return request.id

    def _status(self, request: Any) -> CampaignList:
        return self._list(self._query_id(request, "status"))

    def _result(self, request: Any) -> CampaignResult:
        cid = self._query_id(request, "result")
        if cid is None:
            raise InvalidRequest("result needs a campaign id")
        info = self._list(cid).campaigns[0]
        return CampaignResult(campaign=info, json=self.queue.result(cid))

    def _cancel(self, request: Any) -> CampaignList:
        cid = self._query_id(request, "cancel")
        if cid is None:
            raise InvalidRequest("cancel needs a campaign id")
        state = self.queue.request_cancel(cid)
        if state is None:
            raise InvalidRequest(f"daemon {self.name} has no campaign {cid!r}")
        running = self.running.get(cid)
        if running is not None and running.proc.poll() is None:
            running.proc.terminate()  # the run stops after its current iteration
        self._changed()
        return self._list(cid)

    def _changed(self) -> None:
        self._wake.set()
        try:
            self._publisher.put(encode_daemon(CampaignList(daemon=self.name, campaigns=self.queue.info())))
        except Exception as e:  # noqa: BLE001 - publishing is best effort
            log.warning("cannot publish the queue: %s", e)

    # -- the run loop ------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        """Run queued campaigns until ``stop``; then stop the running ones (they are queued again)."""
        with self._lock:
            again = self.queue.requeue_running()
            if again:
                log.warning("campaigns %s were running when the daemon stopped: queued again", ", ".join(again))
            self._changed()
        try:
            while not stop.is_set():
                with self._lock:
                    self._reap()
                    while len(self.running) < self.parallel and self._start_next():
                        pass
                self._wake.wait(0.2)
                self._wake.clear()
        finally:
            for r in self.running.values():
                if r.proc.poll() is None:
                    r.proc.terminate()
            for cid, r in self.running.items():
                try:
                    r.proc.wait(30)
                except subprocess.TimeoutExpired:
                    r.proc.kill()
                    r.proc.wait()
            with self._lock:
                self.queue.requeue_running()  # a stopped daemon resumes them when it starts again

    def _start_next(self) -> bool:
        nxt = self.queue.next_queued()
        if nxt is None:
            return False
        cid, config = nxt
        try:
            check_allowed(parse_config(config, f"campaign {cid}"), self.allowed)
        except ConfigError as e:
            self.queue.finish(cid, "failed", error=str(e))
            self._changed()
            return True
        self.queue.mark_running(cid)
        attempt = next(i.attempts for i in self.queue.info(cid))
        d = self.workdir / cid
        d.mkdir(parents=True, exist_ok=True)
        (d / "config.json").write_text(json.dumps(config))
        out, log_path = d / f"result-{attempt}.json", d / f"log-{attempt}.txt"
        if self.dask_client is not None:
            from mfrl.learner.campaign.dask_campaigns import DaskCampaign

            proc: Any = DaskCampaign(self.dask_client, config, cid, self.child_args, out, log_path, attempt)
        else:
            cmd = [sys.executable, "-m", "mfrl.learner.campaign.worker", str(d / "config.json"), str(out),
                   "--parent", str(os.getpid()), "--instance", cid, "--checkpoint", str(d / "checkpoint.msgpack"),
                   *self.child_args]
            with log_path.open("w") as f:
                proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.running[cid] = _Running(proc, out, log_path)
        log.info("campaign %s started (attempt %d, pid %s)", cid, attempt, proc.pid)
        self._changed()
        return True

    def _reap(self) -> None:
        for cid, r in list(self.running.items()):
            rc = r.proc.poll()
            if rc is None:
                continue
            del self.running[cid]
            self.progress.pop(cid, None)
            text = r.out.read_text() if r.out.exists() else None
            if self.queue.cancel_requested(cid):
                self.queue.finish(cid, "cancelled", result=text)
            elif rc == 0 and text is not None:
                self.queue.finish(cid, "done", result=text)
            else:
                tail = r.log_path.read_text()[-2000:] if r.log_path.exists() else ""
                self.queue.finish(cid, "failed", result=text, error=f"exit {rc}: {tail.strip()}")
            log.info("campaign %s: %s", cid, self.queue.state(cid))
            self._changed()

