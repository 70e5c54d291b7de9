"""The Monte Carlo study (Section IV): many trials of SF, MF and the baselines, resumable.

A study config is one TOML file: a ``[study]`` table (trials, iterations, R_inc values,
algorithms, seed), the ``[learner]`` parameters and the ``[[fidelities]]`` of a campaign
(see ``examples/paper-study.toml``). Every trial is the campaign ``campaign_for(cfg,
trial)`` - exactly what ``mfrl-learner run`` would run with that config - so any trial can
be replayed on its own.

Trial identity and seeds (reproducibility regardless of workers and resumes):

* a trial is (algorithm, R_inc, index); random search has no R_inc (it learns nothing);
* the initial state of index i is ``reset`` of the highest fidelity with
  ``derived_seed(study seed, "reset", i)`` - the simulator's documented uniform draw with
  its rejection rule - and is shared by every algorithm and R_inc of index i;
* the learner seed of index i is ``derived_seed(study seed, "trial", i)``, also shared:
  SF at R_inc = 0 and SF at R_inc = 5 of the same index sample the same random numbers
  until their first marginal update, so R_inc comparisons are paired (common random
  numbers), and so are comparisons between algorithms on the same initial state.

Running: trials run in worker processes (spawn) that return ``SearchResult``s; only the
main process writes the database, one transaction per finished trial. A rerun of the same
config finds the study by its config hash and runs only the trials not 'done' (after
deleting any partial rows). SIGINT / SIGTERM stop handing out trials, wait for the
running ones and record them; a second signal stops at once. A killed worker breaks the
pool: the trials finished so far are kept, and a rerun does the rest.
"""
from __future__ import annotations

import hashlib
import json
import os
import signal
import sys
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Literal

import msgspec
from mfrl.learner.campaign.build import build_simulators, close_simulators, make_learner, session_options
from mfrl.learner.episodes import reset_state
from mfrl.learner.campaign.config import (
    Algorithm,
    CampaignConfig,
    FidelityConfig,
    ZenohConfig,
    load_toml,
    parse_struct,
    with_profile,
)
from mfrl.learner.results import SearchResult, versions
from mfrl.learner.seeding import derived_seed
from mfrl.learner.settings import LearnerSettings
from mfrl.learner.study.db import StudyDB, TrialRow
from mfrl.protocol.simulator import Simulator, State
from mfrl.services.loader import load_simulator

LEARNERS_WITH_R_INC = ("sf", "mf", "unidirectional")


class StudySettings(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """The ``[study]`` table: which trials make up the study."""

    name: str = "study"
    seed: int = 0
    trials: int = 25  # Monte Carlo trials per (algorithm, R_inc)
    iterations: int = 1000  # search iterations per trial (with hf_budget: the most per trial)
    hf_budget: int | None = None  # most fidelity-D samples per trial: search, checks and re-runs together
    r_inc: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.25, 1.0, 2.0, 5.0])  # sf, mf, unidirectional
    algorithms: list[Algorithm] = msgspec.field(default_factory=lambda: ["sf", "mf", "unidirectional", "random"])
    high_fidelity_delay_s: float = 0.0  # wall-time cost of one high-fidelity sample (CostlySimulator)
    workers: int = 0  # worker processes; 0: one per core. Not part of the study's identity.

    def __post_init__(self) -> None:
        checks = [
            (self.seed >= 0, f"seed must be non-negative, got {self.seed}"),
            (self.trials >= 1, f"trials must be at least 1, got {self.trials}"),
            (self.iterations >= 1, f"iterations must be at least 1, got {self.iterations}"),
            (self.hf_budget is None or self.hf_budget >= 0, f"hf_budget must be non-negative, got {self.hf_budget}"),
            (bool(self.algorithms), "algorithms must not be empty"),
            (len(set(self.algorithms)) == len(self.algorithms), f"algorithms repeat: {self.algorithms}"),
            (all(r >= 0 for r in self.r_inc), f"r_inc values must be non-negative, got {self.r_inc}"),
            (len(set(self.r_inc)) == len(self.r_inc), f"r_inc values repeat: {self.r_inc}"),
            (self.high_fidelity_delay_s >= 0, f"high_fidelity_delay_s must be non-negative, got {self.high_fidelity_delay_s}"),
            (self.workers >= 0, f"workers must be non-negative, got {self.workers}"),
        ]
        if any(a in LEARNERS_WITH_R_INC for a in self.algorithms):
            checks.append((bool(self.r_inc), "r_inc must list at least one value"))
        for ok, message in checks:
            if not ok:
                raise ValueError(message)


class StudyConfig(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    """A study: the ``[study]`` table plus the campaign tables every trial shares."""

    fidelities: list[FidelityConfig]
    study: StudySettings = StudySettings()
    rho: str | None = None
    learner: LearnerSettings = LearnerSettings()
    zenoh: ZenohConfig = ZenohConfig()  # the session of every worker, if a fidelity is remote

    def __post_init__(self) -> None:
        if not self.fidelities:
            raise ValueError("at least one [[fidelities]] entry is needed")
        if self.learner.r_inc != 0:
            raise ValueError("set R_inc in [study] r_inc (a list), not in [learner]")
        multi = [a for a in self.study.algorithms if a in ("mf", "unidirectional")]
        if multi and len(self.fidelities) < 2:
            raise ValueError(f"algorithms {multi} need at least two fidelities")

    def to_dict(self) -> dict[str, Any]:
        return msgspec.json.decode(msgspec.json.encode(self))  # JSON-plain (tuples as lists), as a result holds it

    @property
    def remote(self) -> bool:
        return any(f.remote is not None for f in self.fidelities)

    def identity(self) -> dict[str, Any]:
        """What determines the study's results and timings: everything but the worker count
        and where the Zenoh session connects."""
        d = self.to_dict()
        d["study"].pop("workers")
        d.pop("zenoh")
        return d

    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.identity(), sort_keys=True).encode()).hexdigest()


def parse_study_config(data: dict[str, Any], source: str = "<study config>") -> StudyConfig:
    return parse_struct(with_profile(data), StudyConfig, source)


def load_study_config(path: str | Path) -> StudyConfig:
    return load_toml(path, StudyConfig, "study config", transform=with_profile)


def with_study_overrides(cfg: StudyConfig, **overrides: Any) -> StudyConfig:
    """Command-line overrides of [study] keys (None: keep the file's value), re-validated."""
    data = cfg.to_dict()
    for key, value in overrides.items():
        if value is not None:
            data["study"][key] = value
    return parse_study_config(data, "command line")


# -- trials -------------------------------------------------------------------------------

@dataclass(frozen=True)
class TrialSpec:
    """One trial: its identity, initial state and seed (all derived from the study seed)."""

    algorithm: str
    r_inc: float | None
    index: int
    initial_state: State
    seed: int

    @property
    def key(self) -> str:
        return trial_key(self.algorithm, self.r_inc, self.index)

    def row(self) -> TrialRow:
        return TrialRow(self.key, self.algorithm, self.r_inc, self.index, tuple(self.initial_state), self.seed)


def trial_key(algorithm: str, r_inc: float | None, index: int) -> str:
    return f"{algorithm}/{index}" if r_inc is None else f"{algorithm}/r_inc={r_inc:g}/{index}"


def trial_initial_state(study_seed: int, index: int, high: Simulator) -> State:
    """Index i's initial state: the highest fidelity's uniform admissible draw (rejection rule)."""
    return reset_state(high, derived_seed(study_seed, "reset", index))


def trial_seed(study_seed: int, index: int) -> int:
    return derived_seed(study_seed, "trial", index)


def enumerate_trials(cfg: StudyConfig, high: Simulator | None = None) -> list[TrialSpec]:
    """Every trial of the study, index-major (an interrupted study has whole indices done)."""
    if high is None and cfg.fidelities[-1].remote is not None:
        with _session(cfg) as session:  # closed before any worker starts
            sims = build_simulators(_campaign(cfg), session)
            try:
                return enumerate_trials(cfg, sims[-1])
            finally:
                close_simulators(sims)
    s = cfg.study
    high = high or load_simulator(cfg.fidelities[-1].simulator or "", cfg.fidelities[-1].options)
    out = []
    for i in range(s.trials):
        s0, seed = trial_initial_state(s.seed, i, high), trial_seed(s.seed, i)
        for alg in s.algorithms:
            for r in (s.r_inc if alg in LEARNERS_WITH_R_INC else [None]):
                out.append(TrialSpec(alg, r, i, s0, seed))
    return out


def campaign_for(cfg: StudyConfig, spec: TrialSpec) -> CampaignConfig:
    """The single campaign this trial is (``mfrl-learner run`` of it gives the same result)."""
    learner = msgspec.structs.replace(cfg.learner, r_inc=spec.r_inc or 0.0)
    return CampaignConfig(fidelities=cfg.fidelities, algorithm=spec.algorithm, iterations=cfg.study.iterations,
                          hf_budget=cfg.study.hf_budget, seed=spec.seed, initial_state=list(spec.initial_state),
                          rho=cfg.rho, learner=learner, zenoh=cfg.zenoh)


def _campaign(cfg: StudyConfig) -> CampaignConfig:
    """A campaign of the study's fidelities (to reach the simulators outside a trial)."""
    return CampaignConfig(fidelities=cfg.fidelities, algorithm="sf", iterations=1, zenoh=cfg.zenoh)


def _session(cfg: StudyConfig) -> Any:
    from mfrl.protocol.zenoh_config import open_session

    return open_session(session_options(cfg.zenoh))


_SLOT: int | None = None  # a local worker process's slot (0, 1, ...): the instance its pools try first
_IN_WORKER = False
_SESSION: tuple[Any, Any] | None = None  # (options, session): a worker's session, kept between trials
_SESSION_LOCK = threading.Lock()  # (a Dask worker runs trials in threads)


def _close_worker_session() -> None:
    global _SESSION
    if _SESSION is not None:
        _SESSION[1].close()
        _SESSION = None


def _worker_session(cfg: StudyConfig) -> Any:
    """The worker's own Zenoh session (one per process, reused by its trials: opening one
    can take half a second). It is closed by a multiprocessing finaliser when the worker
    ends, before the interpreter waits for Zenoh's threads (a session left open hangs there)."""
    global _SESSION
    from multiprocessing import util

    options = session_options(cfg.zenoh)
    with _SESSION_LOCK:
        if _SESSION is not None and _SESSION[0] == options:
            return _SESSION[1]
        if _SESSION is None:
            util.Finalize(None, _close_worker_session, exitpriority=100)
        _close_worker_session()
        _SESSION = (options, _session(cfg))
        return _SESSION[1]


def run_trial(cfg: StudyConfig, spec: TrialSpec) -> SearchResult:
    """Run one trial (in a worker process). The high fidelity gets the configured cost.

    With remote fidelities each worker process has its own Zenoh session (called in the
    main process, the trial opens and closes one), and the trial's pools start on the
    instance of this worker's slot, so concurrent trials start out on different instances.
    """
    campaign = campaign_for(cfg, spec)
    if not cfg.remote:
        return _search(cfg, campaign, spec, build_simulators(campaign))
    if _IN_WORKER:
        return _remote_search(cfg, campaign, spec, _worker_session(cfg))
    with _session(cfg) as session:
        return _remote_search(cfg, campaign, spec, session)


def _remote_search(cfg: StudyConfig, campaign: CampaignConfig, spec: TrialSpec, session: Any) -> SearchResult:
    sims = build_simulators(campaign, session, home=_SLOT)
    try:
        return _search(cfg, campaign, spec, sims)
    finally:
        close_simulators(sims)


def _search(cfg: StudyConfig, campaign: CampaignConfig, spec: TrialSpec, sims: list[Simulator]) -> SearchResult:
    if cfg.study.high_fidelity_delay_s > 0:
        from mfrl.services.costly import CostlySimulator

        sims[-1] = CostlySimulator(sims[-1], cfg.study.high_fidelity_delay_s)
    learner = make_learner(campaign, sims)
    return learner.search(tuple(spec.initial_state), campaign.iteration_limit)


# -- the runner ---------------------------------------------------------------------------

def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _watch_parent(parent: int) -> None:
    """Exit when the main process is gone (a killed main must not leave workers behind)."""
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(0.5)


def _worker_init(parent: int, slots: Any = None) -> None:
    global _SLOT, _IN_WORKER
    _IN_WORKER = True
    # Ctrl-C reaches the whole process group: the main process alone decides what to do.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if slots is not None:  # a shared counter: worker k gets slot k
        with slots.get_lock():
            _SLOT, slots.value = slots.value, slots.value + 1
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _on_dask_worker(trial_fn: TrialFn, cfg: StudyConfig, spec: TrialSpec) -> SearchResult:
    """One trial in a Dask worker process: it keeps one Zenoh session for its trials, like a local
    worker (learner/study/executors.py)."""
    global _IN_WORKER
    _IN_WORKER = True
    return trial_fn(cfg, spec)


class _Stop:
    """First SIGINT / SIGTERM: finish the running trials, start no more. Second: stop now."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: object) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print("\nmfrl-learner: stopping after the running trials (signal again to stop now)", file=sys.stderr)


Outcome = Literal["complete", "interrupted", "incomplete"]


@dataclass
class StudyRun:
    """What one invocation of a study did."""

    study_id: int
    run_id: int
    created: bool
    total: int
    already_done: int
    done: int = 0  # finished in this run
    failed: list[str] = field(default_factory=list)
    not_run: int = 0
    outcome: Outcome = "complete"
    workers: int = 0
    wall_time_s: float = 0.0
    message: str = ""


TrialFn = Callable[[StudyConfig, TrialSpec], SearchResult]


def run_study(cfg: StudyConfig, db_path: str | Path, *, progress: bool = True, trial_fn: TrialFn = run_trial,
              install_signals: bool = True, executor: str = "local", address: str | None = None) -> StudyRun:
    """Run (or resume) the study ``cfg`` into the database at ``db_path``; its trials in local worker
    processes, or (``executor = "dask"``) on the Dask cluster whose scheduler is at ``address``
    (learner/study/executors.py)."""
    from mfrl.learner.study.executors import check_executor, dask_executor

    start = time.perf_counter()
    check_executor(executor, address, None)
    specs = enumerate_trials(cfg)
    cluster = dask_executor(address or "") if executor == "dask" else None
    try:
        return _run_study(cfg, db_path, specs, start, progress, trial_fn, install_signals, cluster)
    finally:
        if cluster is not None:
            cluster[2]()


def _run_study(cfg: StudyConfig, db_path: str | Path, specs: list[TrialSpec], start: float, progress: bool,
               trial_fn: TrialFn, install_signals: bool, cluster: tuple[Any, int, Any] | None) -> StudyRun:
    with StudyDB(db_path) as db:
        study_id, created = db.get_or_create_study(cfg.study.name, cfg.to_dict(), cfg.config_hash(), cfg.study.seed,
                                                   versions())
        db.ensure_trials(study_id, [s.row() for s in specs])
        db.reset_unfinished(study_id)
        status = db.trial_status(study_id)
        todo = [s for s in specs if status[s.key] != "done"]
        n_workers = min(cluster[1] if cluster else cfg.study.workers or available_cores(), len(todo))
        run = StudyRun(study_id, db.start_run(study_id, n_workers, versions()), created, len(specs),
                       len(specs) - len(todo), workers=n_workers)
        stop = _Stop()
        previous = {}
        if install_signals and threading.current_thread() is threading.main_thread():
            previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            if todo:
                _run_pool(cfg, todo, db, run, n_workers, stop, trial_fn, progress, None if cluster is None else cluster[0])
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            run.wall_time_s = time.perf_counter() - start
            done_now = run.already_done + run.done
            if run.outcome == "complete" and (run.failed or done_now < run.total):
                run.outcome = "incomplete"
            db.finish_run(run.run_id, run.outcome, run.done, run.wall_time_s)
    return run


def _run_pool(cfg: StudyConfig, todo: list[TrialSpec], db: StudyDB, run: StudyRun, n_workers: int, stop: _Stop,
              trial_fn: TrialFn, progress: bool, cluster: Any = None) -> None:
    """The trials ``todo`` on ``n_workers`` local processes, or on ``cluster`` (a Dask executor)."""
    from tqdm import tqdm

    bar = tqdm(total=run.total, initial=run.already_done, unit="trial", desc=cfg.study.name, disable=not progress,
               dynamic_ncols=True, file=sys.stderr)
    if cluster is not None:
        pool = cluster
        pending: dict[Future, TrialSpec] = {pool.submit(_on_dask_worker, trial_fn, cfg, s): s for s in todo}
    else:
        ctx = get_context("spawn")
        pool = ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_worker_init,
                                   initargs=(os.getpid(), ctx.Value("i", 0)))
        pending = {pool.submit(trial_fn, cfg, s): s for s in todo}
    broken = False
    try:
        while pending:
            finished, _ = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            for fut in finished:
                spec = pending.pop(fut)
                if fut.cancelled():
                    run.not_run += 1
                    continue
                exc = fut.exception()
                if isinstance(exc, BrokenProcessPool):
                    broken = True
                    run.not_run += 1
                elif exc is not None:
                    text = "".join(traceback.format_exception(exc)).strip()
                    db.mark_failed(run.study_id, spec.key, text, run.run_id)
                    run.failed.append(spec.key)
                    bar.write(f"mfrl-learner: trial {spec.key} failed: {type(exc).__name__}: {exc}")
                else:
                    db.write_trial(run.study_id, spec.key, fut.result(), run.run_id)
                    run.done += 1
                    bar.update(1)
                bar.set_postfix(failed=len(run.failed), refresh=False)
            if stop.requested and run.outcome != "interrupted":
                run.outcome = "interrupted"
                for fut in pending:
                    fut.cancel()
        pool.shutdown(wait=True)
    except KeyboardInterrupt:  # the second signal: do not wait for running trials
        run.outcome = "interrupted"
        run.not_run += len(pending)
        for proc in list(getattr(pool, "_processes", {}).values()):  # no public API for this before 3.14
            proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    finally:
        bar.close()
    if broken:
        run.outcome = "incomplete"
        run.message = ("a worker process died; the trials finished so far are stored, "
                       "rerun the same command to run the rest")
