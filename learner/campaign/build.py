"""A campaign: build the simulators and the learner a config names, run the search.

This is the only place that turns configuration into running objects; the algorithm
modules never read a config.
"""
from __future__ import annotations

from typing import Any, Callable

from mfrl.learner.campaign.config import CampaignConfig, RemoteRef
from mfrl.learner.mfrl import MFRLFalsify, Rho, identity_rho
from mfrl.learner.results import IterationRecord, SearchResult, versions
from mfrl.protocol.errors import ConfigError
from mfrl.protocol.simulator import Simulator, State
from mfrl.services.loader import import_spec, load_simulator


def remote_simulator(session: Any, ref: RemoteRef, wait: float | None = None) -> Simulator:
    """A proxy to a live instance of ``ref`` that survives the instance's crash (see resilience)."""
    from mfrl.protocol.client import RemoteSimulator
    from mfrl.protocol.client import RetryingSimulator

    waits = iter([ref.wait if wait is None else wait])

    def connect() -> Simulator:
        # The first connection waits for an instance to appear; a reconnect looks briefly
        # (the retry loop repeats it until retry_for runs out).
        return RemoteSimulator(session, ref.name, ref.fidelity, instance=ref.instance,
                               timeout=ref.timeout, wait=next(waits, 0.5))

    return RetryingSimulator(connect, ref.retry_for, label=f"simulator {ref.name}/{ref.fidelity}")


def build_simulators(cfg: CampaignConfig, session: Any = None, wait: float | None = None) -> list[Simulator]:
    """One simulator per configured fidelity, lowest first (remote ones need ``session``)."""
    sims: list[Simulator] = []
    for fid in cfg.fidelities:
        if fid.remote is not None:
            if session is None:
                raise ConfigError(f"fidelity {fid.name!r} is remote: a Zenoh session is needed")
            sims.append(remote_simulator(session, fid.remote, wait))
        else:
            assert fid.simulator is not None
            sims.append(load_simulator(fid.simulator, fid.options))
    return sims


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
        return state
    from mfrl.learner.seeding import derived_seed

    return tuple(sims[-1].reset(derived_seed(cfg.seed, "reset")))


def make_learner(cfg: CampaignConfig, sims: list[Simulator]) -> MFRLFalsify:
    """The learner for cfg.algorithm: MF uses every fidelity, SF only the highest (baselines: see baselines.py)."""
    names, known = [f.name for f in cfg.fidelities], cfg.known_samples()
    if cfg.algorithm in ("random", "cross-entropy", "unidirectional"):
        from mfrl.learner.baselines import make_baseline

        return make_baseline(cfg.algorithm, sims, names, cfg.learner, seed=cfg.seed, rho=load_rho(cfg.rho),
                             known_samples=known, hf_budget=cfg.hf_budget)
    if cfg.algorithm == "sf":
        sims, names, known = sims[-1:], names[-1:], known[-1:]
    return MFRLFalsify(sims, names, cfg.learner, seed=cfg.seed, rho=load_rho(cfg.rho), algorithm=cfg.algorithm,
                       known_samples=known, hf_budget=cfg.hf_budget)


def run_campaign(cfg: CampaignConfig, sims: list[Simulator],
                 on_iteration: Callable[[IterationRecord], None] | None = None,
                 should_stop: Callable[[], bool] | None = None) -> SearchResult:
    """Run cfg's search on ``sims``; the result records the config and versions."""
    s0 = initial_state(cfg, sims)
    learner = make_learner(cfg, sims)
    result = learner.search(s0, cfg.iteration_limit, on_iteration=on_iteration, should_stop=should_stop)
    result.config = cfg.to_dict()
    result.versions = versions()
    return result
