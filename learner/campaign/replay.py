"""``mfrl-learner replay``: re-run one failure, say if it reproduces, how likely it is, draw it.

The failure comes from a campaign's JSON result (``--failure ID``: a confirmed failure, by
its witness - what the highest fidelity was given when it produced it; ``--scenario K``: a
failure scenario as the search found it, in whichever fidelities) or from a scenario file
(learner/campaign/scenario.py). It is re-run as one episode: a generative simulator samples
each step from the state the previous one *reached* in this re-run, with the step's seed; an
episodic one begins where the campaign's episodes began (the simulator's own reset when the
campaign started there) with the run's begin seed, then steps.

* By default every step takes its recorded seed: a confirmed failure's witness then gives
  the same transitions bit for bit (``reproduced``).
* ``fresh`` tries take fresh step seeds: how often the same actions make the simulator fail
  again (k of N, with a Wilson 95% interval).

The simulator is the one the result's config names - a built-in, a plug-in, or a remote
service reached over Zenoh with the same options as ``run`` - or the scenario file's. A
simulator that can draw itself (``render_scenario``) saves a picture.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mfrl.learner.campaign.scenario import RemoteRef, Scenario, ScenarioStep
from mfrl.learner.reproduction import reproduce, rerun
from mfrl.learner.results import Reproduction, Step, Witness, wilson
from mfrl.protocol.errors import ConfigError
from mfrl.protocol.simulator import State, Transition, is_episodic
from mfrl.protocol.validation import ValidatedSimulator


@dataclass
class ReplayOutcome:
    scenario: Scenario
    states: list[State]  # the initial state, then every state reached
    transitions: list[Transition]

    @property
    def failed_at(self) -> int | None:
        """Index of the step that failed in the re-run (None: no failure)."""
        return next((i for i, t in enumerate(self.transitions) if t.failure), None)

    @property
    def same(self) -> bool | None:
        """Every transition as the campaign recorded it in this fidelity (states, rewards, failure
        flags); None if it recorded none here (a hand-written scenario, or one found in other fidelities)."""
        sc = self.scenario
        mine = [i for i, s in enumerate(sc.steps) if s.next_state is not None and s.fidelity in (None, sc.fidelity)]
        if len(mine) < len(sc.steps):
            return None
        return len(self.transitions) == len(sc.steps) and all(
            list(t.next_state) == s.next_state and (s.reward is None or float(t.reward) == s.reward)
            and (s.failure is None or bool(t.failure) == s.failure) for t, s in zip(self.transitions, sc.steps))

    @property
    def reproduced(self) -> bool:
        """The re-run fails at the last step, as the campaign's did (and bit for bit where it recorded it)."""
        return self.failed_at is not None and self.failed_at == len(self.scenario.steps) - 1 and self.same is not False


def _spec(config: dict[str, Any], fidelity: str) -> dict[str, Any]:
    """The scenario fields naming the simulator of a fidelity of a campaign config."""
    for fid in config.get("fidelities", []):
        if fid.get("name") != fidelity:
            continue
        if fid.get("simulator"):
            return {"simulator": fid["simulator"], "options": dict(fid.get("options") or {})}
        remote = fid.get("remote") or {}
        return {"remote": RemoteRef(name=remote["name"], fidelity=remote["fidelity"], instance=remote.get("instance"),
                                    timeout=float(remote.get("timeout", 10.0)), wait=float(remote.get("wait", 10.0)))}
    raise ConfigError(f"the result's config has no fidelity {fidelity!r}")


def _steps(steps: list[dict[str, Any]], origin: str) -> list[ScenarioStep]:
    if any(s.get("seed") is None for s in steps):
        raise ConfigError(f"{origin}: its steps carry no seeds (written before replay existed); rerun the campaign")
    return [ScenarioStep(action=int(s["action"]), seed=int(s["seed"]), state=list(s["state"]),
                         next_state=list(s["next_state"]), reward=float(s["reward"]),
                         failure=bool(s.get("failure", False)), fidelity=s.get("fidelity")) for s in steps]


def _fidelity(result: dict[str, Any], fidelity: str | None, origin: str) -> str:
    names = result.get("fidelities") or []
    fidelity = fidelity or (names[-1] if names else None)
    if fidelity is None or fidelity not in [f.get("name") for f in result.get("config", {}).get("fidelities", [])]:
        raise ConfigError(f"{origin}: no fidelity {fidelity!r} in its config")
    return fidelity


def scenario_from_result(result: dict[str, Any], failure: int | None = None, fidelity: str | None = None,
                         origin: str = "result", scenario: int | None = None) -> Scenario:
    """A confirmed failure of a campaign result by its id (default: the most likely, listed first), from
    its witness; or (``scenario``, from 1) a failure scenario as the search found it. Re-run in
    ``fidelity`` (default: the highest)."""
    if scenario is not None:
        found = result.get("scenarios") or []
        if not 1 <= scenario <= len(found):
            raise ConfigError(f"{origin} has {len(found)} failure scenarios; --scenario must be in 1..{len(found)}, "
                              f"got {scenario}")
        fs = found[scenario - 1]
        fidelity = _fidelity(result, fidelity, origin)
        start_from_reset = result.get("config", {}).get("initial_state") is None
        return Scenario(fidelity=fidelity, steps=_steps(fs["steps"], origin), **_spec(result["config"], fidelity),
                        initial_state=None if start_from_reset and _episodic_run(result) else list(fs["steps"][0]["state"]),
                        begin_seed=_begin_seed(result) if fs.get("begin_seed") is None else fs["begin_seed"],
                        source={"result": origin, "scenario": scenario, "confirmed": bool(fs.get("confirmed"))})
    failures = result.get("failures") or []
    if not failures:
        raise ConfigError(f"{origin} has no confirmed failure" + (
            f" ({len(result.get('scenarios') or [])} unconfirmed failure scenarios: replay one with --scenario K)"
            if result.get("scenarios") else ""))
    if failure is None:
        f = failures[0]
    else:
        f = next((x for x in failures if x.get("id") == failure), None)
        if f is None:
            ids = sorted(x.get("id") for x in failures)
            raise ConfigError(f"{origin} has no failure {failure} (its failures: {', '.join(map(str, ids))})")
    w = f["witness"]
    fidelity = _fidelity(result, fidelity or w["fidelity"], origin)
    begin = w.get("begin")
    return Scenario(fidelity=fidelity, steps=_steps(w["steps"], origin), **_spec(result["config"], fidelity),
                    initial_state=(list(w["initial_state"]) if begin is None else
                                   None if begin.get("initial_state") is None else list(begin["initial_state"])),
                    begin_seed=_begin_seed(result) if begin is None else begin.get("seed"),
                    source={"result": origin, "failure": f["id"], "mode": f.get("mode")})


def _episodic_run(result: dict[str, Any]) -> bool:
    return any(s.get("kind") == "episodic" for s in result.get("simulators") or [])


def _begin_seed(result: dict[str, Any]) -> int:
    from mfrl.learner.seeding import derived_seed

    # every episode of a run begins with the run's reset seed (learner/episodes.py)
    return derived_seed(int(result.get("seed", 0)), "reset")


def open_simulator(scenario: Scenario, session: Any = None, on_wait: Any = None) -> Any:
    """The scenario's simulator, validated like a campaign's (a remote one needs ``session``;
    ``on_wait`` is told while it waits for the service, as in build.remote_simulator)."""
    if scenario.remote is not None:
        from mfrl.learner.campaign.build import learner_view, remote_simulator
        from mfrl.learner.campaign.config import RemoteRef as CampaignRemote

        if session is None:
            raise ConfigError(f"fidelity {scenario.fidelity!r} is the remote simulator {scenario.remote.name!r}: "
                              "replay needs a Zenoh session (give --connect ENDPOINT, or the result's [zenoh])")
        r = scenario.remote
        ref = CampaignRemote(name=r.name, fidelity=r.fidelity, instance=r.instance, timeout=r.timeout, wait=r.wait,
                             retry_for=0.0)
        return ValidatedSimulator(learner_view(remote_simulator(session, ref, on_wait=on_wait)))
    from mfrl.services.loader import load_simulator

    assert scenario.simulator is not None
    return ValidatedSimulator(load_simulator(scenario.simulator, scenario.options))


def _witness(scenario: Scenario, sim: Any) -> Witness:
    """The scenario as a witness of ``sim`` (where it begins, its actions; states filled by the re-run)."""
    episodic = is_episodic(sim)
    if episodic or scenario.initial_state is not None:
        start: State = tuple(scenario.initial_state or ())
    else:  # a generative simulator from its own reset
        start = tuple(sim.reset(scenario.begin_seed or 0))
    steps = [Step(start if i == 0 else (), s.action, (), 0.0, scenario.fidelity, seed=s.seed)
             for i, s in enumerate(scenario.steps)]
    return Witness(scenario.fidelity, "episodic" if episodic else "generative", steps,
                   None if scenario.initial_state is None else tuple(scenario.initial_state), scenario.begin_seed)


def replay(scenario: Scenario, sim: Any) -> ReplayOutcome:
    """Re-run the scenario with its recorded seeds."""
    states: list[State] = []
    transitions = rerun(sim, _witness(scenario, sim), [s.seed for s in scenario.steps], states=states)
    return ReplayOutcome(scenario, states + [tuple(t.next_state) for t in transitions], transitions)


def fresh(scenario: Scenario, sim: Any, n: int, seed: int = 0) -> Reproduction:
    """n re-runs of the scenario's actions with fresh step seeds: how many fail again."""
    return reproduce(sim, _witness(scenario, sim), n, seed)


def describe_fresh(rep: Reproduction, seed: int) -> str:
    lo, hi = wilson(rep.failures, rep.tries)
    return (f"fresh seeds (seed {seed}): failed again in {rep.failures} of {rep.tries} re-runs "
            f"(95% Wilson interval {lo:.2f}-{hi:.2f})")


def render(scenario: Scenario, sim: Any, path: str) -> dict[str, Any] | None:
    """Ask the simulator to draw the scenario (``render_scenario``); None if it cannot draw itself."""
    draw = getattr(sim, "render_scenario", None)
    if draw is None:
        return None
    start: State | None = None if scenario.initial_state is None else tuple(scenario.initial_state)
    if start is None and not is_episodic(sim):
        start = tuple(sim.reset(scenario.begin_seed or 0))
    return draw(start, [(s.action, s.seed) for s in scenario.steps], scenario.begin_seed or 0, path)


def describe(outcome: ReplayOutcome, action_names: tuple[str, ...] = ()) -> str:
    """The re-run step by step, against what the campaign recorded."""
    sc = outcome.scenario
    where = sc.simulator or f"remote {sc.remote.name}/{sc.remote.fidelity}"  # type: ignore[union-attr]
    src = sc.source
    what = (f" failure {src['failure']}" if "failure" in src else f" scenario {src['scenario']}" if "scenario" in src
            else "")
    start = "the simulator's reset" if sc.initial_state is None else str(list(sc.initial_state))
    lines = [f"replay of {src.get('result', 'scenario')}{what} in {where} ({sc.fidelity}): {len(sc.steps)} steps "
             f"from {start}"]
    for i, t in enumerate(outcome.transitions):
        step = sc.steps[i]
        name = action_names[step.action] if step.action < len(action_names) else str(step.action)
        same = "" if step.next_state is None or list(t.next_state) == list(step.next_state) else \
            f"   (campaign: {step.next_state} in {step.fidelity})"
        lines.append(f"  {i + 1:3d}  {list(outcome.states[i])} --{name}--> {list(t.next_state)}  "
                     f"reward {t.reward:.2f}" + ("  FAILURE" if t.failure else "  terminal" if t.terminal else "")
                     + same)
    if outcome.reproduced:
        lines.append("reproduced: the re-run fails at the last step" + (
            ", every transition as recorded (bit for bit)" if outcome.same else ""))
    elif outcome.failed_at is not None and outcome.failed_at == len(sc.steps) - 1:
        lines.append("not reproduced: the re-run fails at the last step, but its transitions differ from the recorded ones")
    else:
        lines.append("not reproduced: the re-run " + (f"fails at step {outcome.failed_at + 1}"
                                                      if outcome.failed_at is not None else "does not fail"))
    return "\n".join(lines)
