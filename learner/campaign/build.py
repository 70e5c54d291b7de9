"""A campaign: build the simulators and the learner a config names, run the search.

This is the only place that turns configuration into running objects; the algorithm
modules never read a config.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from mfrl.learner import checkpoint as checkpoints
from mfrl.learner.episodes import reset_state
from mfrl.learner.campaign.config import HIGHEST_ONLY, CampaignConfig, RemoteRef, ZenohConfig
from mfrl.learner.mfrl import MFRLFalsify, Rho, identity_rho
from mfrl.learner.results import IterationRecord, SearchResult, versions
from mfrl.learner.slots import SlotSimulators
from mfrl.protocol.errors import ConfigError, InvalidRequest, MfrlError, error_code
from mfrl.protocol.simulator import Simulator, State, end_episode, is_episodic
from mfrl.protocol.validation import ValidatedSimulator
from mfrl.services.loader import load_simulator
from mfrl.services.specs import import_spec


WaitReport = Callable[[str, float, float], None]  # (simulator name/fidelity, seconds waited, seconds it may wait)


def remote_simulator(session: Any, ref: RemoteRef, wait: float | None = None, home: int | None = None,
                     on_wait: WaitReport | None = None) -> Simulator:
    """``ref`` over Zenoh: every live instance (an ``InstancePool``), or the one ``ref.instance``
    names through a proxy that survives its crash. ``home``: the pool's first choice of instance
    (None: a hash of the session's id); an episodic fidelity keeps to one instance, the one
    least busy when it connects (ties in order from ``home``).

    It first waits up to ``wait`` (default ``ref.wait``) seconds for a live instance, calling
    ``on_wait`` every few seconds while it waits (a service that is starting can take a while)."""
    return remote_simulators(session, ref, 1, wait, home, on_wait)[0]


def remote_simulators(session: Any, ref: RemoteRef, n: int, wait: float | None = None, home: int | None = None,
                      on_wait: WaitReport | None = None) -> list[Simulator]:
    """``remote_simulator`` for ``n`` slots of a concurrent search (learner/slots.py): a generative
    fidelity is one simulator still (its pool spreads each batch over the instances); an episodic
    one, whose open episode lives on one instance per connection, is ``n`` connections - connection
    j to the j-th quietest live instance, so that the slots' steps run on different instances at
    once (with fewer instances than n, connections share instances in turn: a service holds
    several open episodes and replays one before stepping it when another ran in between,
    correct but slower - PROTOCOL.md 9.2). A connection whose instance dies reconnects to the
    quietest live one and replays its episode there (``RetryingSimulator``); with ``ref.instance``
    every connection is to that instance."""
    from mfrl.protocol.client import RemoteSimulator, RetryingSimulator, wait_for_instances
    from mfrl.protocol.pool import quiet_order, quietest_instance, session_home

    limit = ref.wait if wait is None else wait
    label = f"{ref.name}/{ref.fidelity}" + (f"/{ref.instance}" if ref.instance else "")
    wait_for_instances(session, ref.name, ref.fidelity, limit, instance=ref.instance,
                       on_wait=None if on_wait is None else (lambda waited: on_wait(label, waited, limit)))
    # an instance is live: the pool or proxy finds it at once (a few seconds if it just left)
    found = min(limit, _FOUND_WAIT_S)
    if ref.instance is None:
        from mfrl.protocol.pool import InstancePool

        pool = InstancePool(session, ref.name, ref.fidelity, timeout=ref.timeout, wait=found,
                            retry_for=ref.retry_for, home=home)
        if not pool.info().episodic:
            return [pool]
        # an open episode lives on one instance: episodic fidelities use one at a time (and
        # replay the episode on another when it dies)
        pool.close()
    start = session_home(session) if home is None else home
    firsts: list[str | None] = [ref.instance] * n  # (n = 1: the quietest when it connects)
    if ref.instance is None and n > 1:
        order = quiet_order(session, wait_for_instances(session, ref.name, ref.fidelity, found), start)
        firsts = [order[j % len(order)].instance for j in range(n)]

    def connector(first: str | None) -> Callable[[], Simulator]:
        waits = iter([found])

        def connect() -> Simulator:
            # The first connection waits for an instance to appear; a reconnect looks briefly
            # (the retry loop repeats it until retry_for runs out).
            nonlocal first
            instance, limit = ref.instance or first, next(waits, 0.5)
            first = None  # (a reconnect: the quietest live instance then)
            if instance is None:
                live = wait_for_instances(session, ref.name, ref.fidelity, limit)
                instance = quietest_instance(session, live, start).instance
            return RemoteSimulator(session, ref.name, ref.fidelity, instance=instance, timeout=ref.timeout, wait=limit)

        return connect

    return [RetryingSimulator(connector(first), ref.retry_for, label=f"simulator {ref.name}/{ref.fidelity}")
            for first in firsts]


_FOUND_WAIT_S = 5.0


def learner_view(sim: Simulator) -> Simulator:
    """A remote simulator as the learner uses it: its observations binned here when its info
    leaves binning to the learner (``discretization.binned_by == "learner"``, PROTOCOL.md 9.4)."""
    from mfrl.services.discretize import Binned

    return Binned.for_learner(sim)


def build_simulators(cfg: CampaignConfig, session: Any = None, wait: float | None = None,
                     home: int | None = None, on_wait: WaitReport | None = None) -> list[Simulator]:
    """One simulator per configured fidelity, lowest first (remote ones need ``session``; ``wait``
    and ``on_wait`` as in ``remote_simulator``), each wrapped so that a result that breaks its own
    ``info`` is an ``InvalidReply`` naming it."""
    sims: list[Simulator] = []
    slots = slots_wanted(cfg)
    for i, fid in enumerate(cfg.fidelities):
        if fid.remote is not None:
            if session is None:
                raise ConfigError(f"fidelities[{i}].remote ({fid.name!r}): a Zenoh session is needed")
            objects = [learner_view(sim) for sim in
                       remote_simulators(session, fid.remote, slots[i], wait, home, on_wait)]
        else:
            assert fid.simulator is not None
            try:
                objects = [load_simulator(fid.simulator, fid.options)]
                if slots[i] > 1 and is_episodic(objects[0]):  # the other slots' objects, from the same spec
                    objects += [load_simulator(fid.simulator, fid.options) for _ in range(slots[i] - 1)]
            except ConfigError as e:
                key = f"fidelities[{i}].{e.key or 'simulator'}"
                raise ConfigError(f"{key} (fidelity {fid.name!r}): {e}", key=key) from e
        # every result is checked against the simulator's info before the learner sees it
        checked = [ValidatedSimulator(sim) for sim in objects]
        sims.append(checked[0] if len(checked) == 1 else SlotSimulators(checked))
    return sims


def slots_wanted(cfg: CampaignConfig) -> list[int]:
    """Per fidelity, how many simulator objects an episodic one needs: one per slot of a concurrent
    MF-RL-falsify search (``workers`` = N > 1, learner/slots.py) for each fidelity it uses, else 1."""
    n = cfg.learner.workers if cfg.algorithm in ("mf", "sf") else 1
    used = len(cfg.fidelities) - 1 if cfg.algorithm in HIGHEST_ONLY else 0
    return [n if i >= used else 1 for i in range(len(cfg.fidelities))]


def close_simulators(sims: list[Simulator]) -> None:
    """Release what remote simulators hold on their session (local ones hold nothing); a
    ``SlotSimulators`` closes each of its objects."""
    for sim in sims:
        close = getattr(sim, "close", None)
        if close is not None:
            close()


def session_options(z: ZenohConfig) -> Any:
    """The ``ZenohOptions`` of a config's [zenoh] table (a session that listens nowhere unless told)."""
    from mfrl.protocol.zenoh_config import ZenohOptions

    return ZenohOptions(mode=z.mode, connect=tuple(z.connect), listen=tuple(z.listen), config_file=z.config_file,
                        multicast_scouting=z.multicast_scouting, secret_file=z.secret_file, auth=z.auth)


def load_rho(spec: str | None) -> Rho:
    """The state map of ``rho = "module:function"`` (the current folder is importable), else the identity."""
    if spec is None:
        return identity_rho
    fn = import_spec(spec, "rho")
    if not callable(fn):
        raise ConfigError(f"rho {spec!r} is not callable")
    return fn


def initial_state(cfg: CampaignConfig, sims: list[Simulator]) -> State:
    if cfg.initial_state is not None:
        state = tuple(cfg.initial_state)
        space = sims[-1].info().state_space
        if not space.contains(state):
            raise ConfigError(f"initial_state {list(state)} is not a state of {sims[-1].info().name}: "
                              f"{space.dim} ints within {list(space.low)}..{list(space.high)}")
        _check_episodes_begin(cfg, sims, state)
        return state
    from mfrl.learner.seeding import derived_seed

    return reset_state(sims[-1], derived_seed(cfg.seed, "reset"))


def _check_episodes_begin(cfg: CampaignConfig, sims: list[Simulator], state: State) -> None:
    """Every episodic fidelity the search uses must begin an episode in ``initial_state`` (as the
    search will, with the same seed): one that refuses is a configuration error, before any sample."""
    from mfrl.learner.seeding import derived_seed

    used = sims[-1:] if cfg.algorithm in HIGHEST_ONLY else sims
    for fid, sim in zip(cfg.fidelities[-len(used):], used):
        if not is_episodic(sim):
            continue
        try:
            sim.begin(state, derived_seed(cfg.seed, "reset"))  # type: ignore[attr-defined]
        except InvalidRequest as e:
            raise ConfigError(f"initial_state {list(state)}: fidelity {fid.name!r} cannot begin an episode there "
                              f"({e})", key="initial_state") from None
        end_episode(sim)


def make_learner(cfg: CampaignConfig, sims: list[Simulator]) -> MFRLFalsify:
    """The learner for cfg.algorithm: MF uses every fidelity, SF only the highest (baselines: see baselines.py)."""
    names, known = [f.name for f in cfg.fidelities], cfg.known_samples()
    if cfg.algorithm in ("random", "cross-entropy", "unidirectional"):
        if cfg.learner.workers > 1:
            raise ConfigError(f"learner.workers = {cfg.learner.workers}: concurrent search is MF-RL-falsify's (algorithm "
                              f"\"mf\" or \"sf\"), not the {cfg.algorithm} baseline's", key="learner.workers")
        from mfrl.learner.baselines import make_baseline

        learner = make_baseline(cfg.algorithm, sims, names, cfg.learner, seed=cfg.seed, rho=load_rho(cfg.rho),
                                known_samples=known, hf_budget=cfg.hf_budget, lf_budget=cfg.lf_budget,
                                time_budget_s=cfg.time_budget_s)
        learner.begin_from_state = cfg.initial_state is not None
        return learner
    if cfg.algorithm == "sf":
        sims, names, known = sims[-1:], names[-1:], known[-1:]
    try:
        return MFRLFalsify(sims, names, cfg.learner, seed=cfg.seed, rho=load_rho(cfg.rho), algorithm=cfg.algorithm,
                           known_samples=known, hf_budget=cfg.hf_budget, begin_from_state=cfg.initial_state is not None,
                           lf_budget=cfg.lf_budget, time_budget_s=cfg.time_budget_s)
    except ValueError as e:  # settings that fit no simulator (beta of the wrong length, unlike actions)
        raise ConfigError(f"learner: {e}", key="learner") from e


def failed_result(cfg: CampaignConfig, error: BaseException) -> SearchResult:
    """The result of a campaign that failed before its search began: no failures, the error."""
    names = [f.name for f in cfg.fidelities]
    if cfg.algorithm in HIGHEST_ONLY:
        names = names[-1:]
    code = error_code(error)
    return SearchResult(
        algorithm=cfg.algorithm, iterations=0, seed=cfg.seed, initial_state=tuple(cfg.initial_state or ()),
        fidelities=names, samples={n: 0 for n in names}, plausibility_samples=0, scenarios=[], failures=[],
        first_failure_high_fidelity_samples=None, first_failure_iteration=None, log=[],
        config=cfg.to_dict(), versions=versions(), stopped_early=True, stopped_on="error",
        error=f"{type(error).__name__} [{code}]: {error}", error_code=code, hf_budget=cfg.hf_budget,
        lf_budget=cfg.lf_budget, time_budget_s=cfg.time_budget_s)


@dataclass(frozen=True)
class CheckpointPlan:
    """Where a campaign keeps its checkpoint, how often it writes it, and whether to resume from it."""

    path: Path
    every: int = 100  # iterations between two checkpoints (one is also written at every stop)
    resume: bool = False  # continue from ``path`` if it exists (else start from the beginning)
    log: Callable[[str], None] = lambda message: None

    def __post_init__(self) -> None:
        if self.every < 1:
            raise ConfigError(f"--checkpoint-every must be at least 1, got {self.every}", key="--checkpoint-every")


def run_campaign(cfg: CampaignConfig, sims: list[Simulator],
                 on_iteration: Callable[[IterationRecord], None] | None = None,
                 should_stop: Callable[[], bool] | None = None,
                 checkpoint: CheckpointPlan | None = None) -> SearchResult:
    """Run cfg's search on ``sims``; the result records the config and versions.

    A simulator error before the search (the handshake, reset) gives a result holding only
    that error (a ConfigError is raised); errors during the search keep what was found.
    With ``checkpoint``, the learner's whole state is written there every ``every``
    iterations and when the search stops (not after an error: then the last whole
    iteration's checkpoint stands), and ``resume`` continues from it bit for bit.
    """
    try:
        s0 = initial_state(cfg, sims)
        learner = make_learner(cfg, sims)
    except ConfigError:
        raise
    except MfrlError as e:
        return failed_result(cfg, e)
    config = cfg.to_dict()
    resumed = False
    on_boundary = None
    if checkpoint is not None:
        if checkpoint.resume and checkpoint.path.exists():
            checkpoints.restore(checkpoint.path, learner, config)
            resumed = True
            done = learner.progress.iteration if learner.progress is not None else 0
            checkpoint.log(f"resuming from {checkpoint.path} after iteration {done}")
        elif checkpoint.resume:
            checkpoint.log(f"no checkpoint at {checkpoint.path} yet: starting from the beginning")

        last = [learner.progress.iteration if learner.progress is not None else 0]

        def on_boundary(final: bool) -> None:  # (workers > 1: after whole rounds, which may pass a multiple)
            assert learner.progress is not None
            done = learner.progress.iteration
            if final or done // checkpoint.every > last[0] // checkpoint.every:
                last[0] = done
                checkpoints.save(checkpoint.path, learner, config, extra={"iteration": done, "final": final})

    result = learner.search(s0, cfg.iteration_limit, on_iteration=on_iteration, should_stop=should_stop,
                            on_boundary=on_boundary, resume=resumed)
    result.config = cfg.to_dict()
    result.versions = versions()
    return result
