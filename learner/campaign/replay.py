"""``mfrl-learner replay``: re-run one failure's actions and seeds, say if it reproduces, draw it.

The failure comes from a campaign's JSON result (``--failure K``, counting from 1) or from
a scenario file (learner/campaign/scenario.py). It is re-run in one fidelity (default: the
highest) as one episode from its initial state: each step's action with the seed the
campaign sampled it with, each from the state the previous step *reached* in this re-run
(not the state recorded); an episodic one begins with the run's reset seed. A simulator that can draw itself (``render_scenario``, e.g.
highway-env's frames or the grid world's paths) saves a picture.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mfrl.learner.campaign.scenario import Scenario, ScenarioStep
from mfrl.protocol.errors import ConfigError
from mfrl.learner.seeding import derived_seed
from mfrl.protocol.simulator import State, Transition, is_episodic
from mfrl.services.loader import BUILTINS, load_simulator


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
    def reproduced(self) -> bool:
        """The re-run fails, at the last step, as the campaign's did."""
        return self.failed_at is not None and self.failed_at == len(self.scenario.steps) - 1


def simulator_spec(config: dict[str, Any], fidelity: str) -> tuple[str, dict[str, Any]]:
    """(simulator, options) of a fidelity of a campaign config; a remote one maps to its built-in."""
    for fid in config.get("fidelities", []):
        if fid.get("name") != fidelity:
            continue
        if fid.get("simulator"):
            return fid["simulator"], dict(fid.get("options") or {})
        remote = fid.get("remote") or {}
        if remote.get("name") in BUILTINS and remote.get("name") != "gym":
            return remote["name"], {"fidelity": remote.get("fidelity", fidelity)}
        raise ConfigError(f"fidelity {fidelity!r} is the remote simulator {remote.get('name')!r}, which replay cannot "
                          "build in-process; export the failure and edit the scenario's simulator and options")
    raise ConfigError(f"the result's config has no fidelity {fidelity!r}")


def scenario_from_result(result: dict[str, Any], k: int, fidelity: str | None = None,
                         origin: str = "result") -> Scenario:
    """Failure ``k`` (from 1) of a campaign result, to be re-run in ``fidelity`` (default: the highest)."""
    failures = result.get("failures") or []
    if not 1 <= k <= len(failures):
        raise ConfigError(f"{origin} has {len(failures)} failures; --failure must be in 1..{len(failures)}, got {k}")
    names = result.get("fidelities") or []
    fidelity = fidelity or (names[-1] if names else None)
    if fidelity is None or fidelity not in [f.get("name") for f in result.get("config", {}).get("fidelities", [])]:
        raise ConfigError(f"{origin}: no fidelity {fidelity!r} in its config")
    spec, options = simulator_spec(result["config"], fidelity)
    steps = failures[k - 1]["steps"]
    if any(s.get("seed") is None for s in steps):
        raise ConfigError(f"{origin}: its steps carry no seeds (written before replay existed); rerun the campaign")
    start = result.get("initial_state") or steps[0]["state"]
    # an episodic fidelity begins every episode of a run with the run's reset seed (learner/episodes.py)
    return Scenario(simulator=spec, options=options, fidelity=fidelity, initial_state=list(start),
                    begin_seed=derived_seed(int(result.get("seed", 0)), "reset"),
                    steps=[ScenarioStep(int(s["action"]), int(s["seed"]), list(s["state"]), list(s["next_state"]),
                                        s.get("fidelity")) for s in steps],
                    failure=True, source={"result": origin, "failure": k,
                                          "plausible": bool(failures[k - 1].get("plausible"))})


def replay(scenario: Scenario) -> tuple[ReplayOutcome, Any]:
    """Re-run the scenario as one episode; returns the outcome and the simulator (for drawing)."""
    sim = load_simulator(scenario.simulator, scenario.options)
    state: State = tuple(scenario.initial_state)
    episodic = is_episodic(sim)
    if episodic:
        state = tuple(sim.begin(state, scenario.begin_seed or 0))
    states, transitions = [state], []
    try:
        for step in scenario.steps:
            t = sim.step(step.action, step.seed) if episodic else sim.sample(state, step.action, step.seed)
            transitions.append(t)
            state = t.next_state
            states.append(state)
            if t.terminal:
                break
    finally:
        end = getattr(sim, "end", None)
        if episodic and callable(end):
            end()
    return ReplayOutcome(scenario, states, transitions), sim


def render(scenario: Scenario, sim: Any, path: str) -> dict[str, Any] | None:
    """Ask the simulator to draw the scenario (``render_scenario``); None if it cannot draw itself."""
    draw = getattr(sim, "render_scenario", None)
    if draw is None:
        return None
    return draw(tuple(scenario.initial_state), [(s.action, s.seed) for s in scenario.steps],
                scenario.begin_seed or 0, path)


def describe(outcome: ReplayOutcome, action_names: tuple[str, ...] = ()) -> str:
    """The re-run step by step, against what the campaign recorded."""
    sc = outcome.scenario
    lines = [f"replay of {sc.source.get('result', 'scenario')}"
             + (f" failure {sc.source['failure']}" if "failure" in sc.source else "")
             + f" in {sc.simulator} ({sc.fidelity}): {len(sc.steps)} steps from {list(sc.initial_state)}"]
    for i, t in enumerate(outcome.transitions):
        step = sc.steps[i]
        name = action_names[step.action] if step.action < len(action_names) else str(step.action)
        same = "" if step.next_state is None or list(t.next_state) == list(step.next_state) else \
            f"   (campaign: {step.next_state} in {step.fidelity})"
        lines.append(f"  {i + 1:3d}  {list(outcome.states[i])} --{name}--> {list(t.next_state)}  reward {t.reward:.2f}"
                     + ("  FAILURE" if t.failure else "  terminal" if t.terminal else "") + same)
    lines.append("reproduced: the re-run fails at the last step" if outcome.reproduced else
                 f"not reproduced: the re-run {'fails at step %d' % (outcome.failed_at + 1) if outcome.failed_at is not None else 'does not fail'}")
    return "\n".join(lines)
