"""``mfrl-sim``: serve simulators over Zenoh, list live instances, check a simulator.

    mfrl-sim serve gridworld --fidelity low|high [--size 4 --goal 3,3 --puddles "1,1 1,2" ...]
    mfrl-sim serve highway --fidelity low|high [--scenario cut-in --sut idm --lanes 3 ...]  (mfrl-falsify[highway])
    mfrl-sim serve --plugin package.module:Class [--plugin-args JSON]
    mfrl-sim serve --gym ENV_ID [--gym-kwargs JSON] [--failure-... options]
    mfrl-sim list                       live simulator (and learner) instances
    mfrl-sim check SIMULATOR-OPTIONS    conformance check of a local simulator
    mfrl-sim check --remote NAME/FIDELITY[/INSTANCE]   ... of a running service
    mfrl-sim router                     a Zenoh router (for machines that reach each other through it)
    mfrl-sim secret [FILE]              where the secret every session authenticates with is (made if missing)

Every command takes the shared Zenoh options (--mode, --connect, --listen, --zenoh-config,
--multicast-scouting). Exit codes (mfrl.protocol.commands): 0 done, 1 check found problems,
2 bad options or configuration, 3 nothing live answered (list, check --remote) or the
simulator failed.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
from typing import Any

from mfrl.protocol import keys
from mfrl.protocol.commands import (EXIT_FAILED, EXIT_OK, EXIT_UNREACHABLE, add_subcommand, add_verbose_argument,
                                    run_command)
from mfrl.protocol.errors import ConfigError, MfrlError
from mfrl.protocol.simulator import AnySimulator
from mfrl.protocol.zenoh_config import ZenohOptions, add_zenoh_arguments, describe, open_session

PROG = "mfrl-sim"
log = logging.getLogger(__name__)

# gridworld options: argparse dest -> GridWorld keyword
GRIDWORLD_OPTIONS = ("size", "goal", "puddles", "puddle_success", "distance_weight", "puddle_penalty",
                     "goal_penalty", "initial_state", "horizon", "dead_end_terminal", "failure_distance")
HIGHWAY_OPTIONS = ("lanes", "traffic", "scenario", "sut", "driver_variation", "traffic_speed_noise", "start_jitter",
                   "perception_noise")
GYM_OPTIONS = ("gym_kwargs", "gym_mode", "gym_wrapper", "state_attr", "failure_terminal_reward_below",
               "failure_reward_below", "failure_info_key", "failure_states", "reward_scale", "reward_min", "reward_max")


# -- option parsing helpers ------------------------------------------------------------------

def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.replace(",", " ").split())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated ints, got {text!r}") from None


def _cell(text: str) -> tuple[int, int]:
    cell = _ints(text)
    if len(cell) != 2:
        raise argparse.ArgumentTypeError(f"expected a cell X,Y, got {text!r}")
    return cell  # type: ignore[return-value]


def _cells(text: str) -> tuple[tuple[int, int], ...]:
    """``"1,1 1,2"`` or ``"1,1;1,2"``; ``""`` or ``none`` for no cells."""
    if text.strip().lower() in ("", "none"):
        return ()
    return tuple(_cell(c) for c in text.replace(";", " ").split())


def _state_groups(text: str) -> tuple[tuple[int, ...], ...]:
    """``"1,2 3,4"`` (states apart by spaces or ';', components by ','): a tuple of states."""
    groups = tuple(_ints(g) for g in text.replace(";", " ").split())
    if not groups or not all(groups):
        raise argparse.ArgumentTypeError(f"expected states as comma-separated ints, apart by spaces, got {text!r}")
    return groups


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not valid JSON ({e}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


SIMULATOR_KINDS = ("gridworld", "highway", "gym", "plugin")


def help_kind(argv: list[str]) -> str | None:
    """The simulator kind a ``--help`` asks about (``serve highway --help``), None if none is named."""
    if not any(a in ("-h", "--help") for a in argv):
        return None
    for a in argv:
        if a in ("gridworld", "highway"):
            return a
        if a == "--gym" or a.startswith("--gym="):
            return "gym"
        if a == "--plugin" or a.startswith("--plugin="):
            return "plugin"
    return None


def add_simulator_arguments(parser: argparse.ArgumentParser, kind: str | None = None) -> None:
    """Options that say which simulator to build (for ``serve`` and ``check``).

    Every option parses whatever ``kind`` is; ``kind`` only chooses which kind's options the
    help shows (``serve highway --help``: highway's alone), so one kind's options never read as
    another's. Without a kind the help lists none of them and says how to ask for each."""
    def group(of: str | tuple[str, ...], title: str) -> Any:
        g = parser.add_argument_group(title)
        if kind == of or (isinstance(of, tuple) and kind in of):
            return g

        class Hidden:  # parses as usual, hidden from this help
            @staticmethod
            def add_argument(*a: Any, **k: Any) -> Any:
                return g.add_argument(*a, **{**k, "help": argparse.SUPPRESS})
        return Hidden

    if kind is None:
        parser.epilog = (f"the options of each simulator: {parser.prog} gridworld --help, {parser.prog} highway "
                         f"--help, {parser.prog} --gym ENV_ID --help, {parser.prog} --plugin MODULE:CLASS --help")
    parser.add_argument("builtin", nargs="?", choices=["gridworld", "highway"], help="a built-in simulator")
    parser.add_argument("--plugin", metavar="MODULE:CLASS", help="a simulator class (or factory) to import")
    parser.add_argument("--plugin-args", type=_json_object, default=None, metavar="JSON",
                        help="keyword arguments for the plug-in, as a JSON object")
    parser.add_argument("--gym", metavar="ENV_ID", help="a Gymnasium environment id (needs mfrl-falsify[gym])")
    parser.add_argument("--fidelity", help="fidelity name in the keys; gridworld: required, low or high (it also "
                                           "selects the dynamics); --plugin: default the simulator's own; "
                                           "--gym: default 'default'; highway: required, low or high")
    parser.add_argument("--episodic", action="store_true",
                        help="see a generative simulator (gridworld, --plugin) as an episodic one: begin/step only")
    parser.add_argument("--failure-reward", type=float, default=None,
                        help="reward of a failure step (gridworld: default 50; gym: replaces the env's reward)")
    g = group("gridworld", "gridworld (see mfrl.services.gridworld; defaults: the paper's world)")
    highway = group("highway", "highway (highway-env; needs mfrl-falsify[highway])")
    g.add_argument("--size", type=int, metavar="N", help="an N x N grid (default 4)")
    g.add_argument("--goal", type=_cell, metavar="X,Y", help="the system under test's goal cell (default 3,3)")
    g.add_argument("--puddles", type=_cells, metavar='"X,Y X,Y ..."',
                   help="puddle cells, or none (default: the centre 2x2 block of the 4x4 grid)")
    g.add_argument("--puddle-success", type=float, metavar="P",
                   help="high fidelity: chance that a move out of a puddle reaches its cell (default 0.2)")
    g.add_argument("--distance-weight", type=float, metavar="W",
                   help="adversary's penalty per cell of distance to the system under test (default 1)")
    g.add_argument("--puddle-penalty", type=float, metavar="R", help="reward of the adversary in a puddle (default -5)")
    g.add_argument("--goal-penalty", type=float, metavar="R",
                   help="reward when the system under test reaches its goal (default -25)")
    if kind == "highway":
        highway.add_argument(
            "--initial-state", type=_ints, metavar="I,J,...",
            help="the cell every episode begins in, one index per state dimension (default: the scene drawn "
                 "from the begin seed; see mfrl.services.highway)")
    else:
        g.add_argument("--initial-state", type=_ints, metavar="SX,SY,AX,AY",
                       help="the state reset() returns (default: a random start from the seed)")
    g.add_argument("--horizon", type=int, metavar="T", help="steps within which a failure must be reachable: for "
                   "random starts and the dead-end terminal (default 20)")
    g.add_argument("--failure-distance", type=int, metavar="K", help="a failure: the agents within Manhattan "
                   "distance K (default 0: the same cell, the paper's)")
    g.add_argument("--dead-end-terminal", action=argparse.BooleanOptionalAction, default=None,
                   help="end a trajectory in a state from which no failure is reachable within --horizon "
                   "(the paper's third terminal; default on)")
    g = highway
    g.add_argument("--lanes", type=int, help="lanes of the highway (default 3)")
    g.add_argument("--traffic", type=int, help="traffic cars besides the ego and the adversary (default 4)")
    g.add_argument("--scenario", choices=["cut-in", "lead-braking", "merge"],
                   help="the scenario type whose distribution scenes are drawn from (default cut-in)")
    g.add_argument("--sut", choices=["idm", "careful"], help="the system under test (default idm)")
    g.add_argument("--perception-noise", type=float, metavar="M",
                   help="high fidelity: sigma of the SUT's perceived gap in m (speed: half of it, in m/s; default 1)")
    g.add_argument("--driver-variation", type=float, metavar="MPS",
                   help="high fidelity: each traffic driver's target speed up to MPS off its start speed, drawn "
                   "per episode (default 1)")
    g.add_argument("--traffic-speed-noise", type=float, metavar="MPS",
                   help="high fidelity: every decision's target speed up to MPS off the driver's (default 0.5)")
    g.add_argument("--start-jitter", type=float, metavar="M",
                   help="high fidelity: traffic start positions jittered by up to M metres (default 1)")
    cells = group(("gym", "plugin"), "observations as cells (--gym, --plugin; see mfrl.services.discretize)")
    cells.add_argument("--discretize", metavar="LOW:HIGH:BINS,...|MODULE:FUNCTION",
                       help="map continuous observations to cells: one LOW:HIGH:BINS per dimension (out-of-range "
                            "values are clipped), or a function with a state_space attribute; a --plugin must be "
                            "episodic, its begin/step returning observation vectors")
    cells.add_argument("--binned-by", choices=["service", "learner"], default=None,
                       help="--plugin: who applies the bins (default service: the replies carry cells; learner: "
                            "they carry the observations and the learner bins them, PROTOCOL.md 9.4)")
    g = group("gym", "gymnasium (see mfrl.services.gym_adapter)")
    g.add_argument("--gym-kwargs", type=_json_object, default=None, metavar="JSON", help="gym.make keyword arguments")
    g.add_argument("--gym-mode", choices=["episodic", "set-state", "auto"], default=None,
                   help="episodic (default): begin/step the wrapped environment; set-state: sample any state by "
                        "setting the unwrapped env's state attribute (toy-text only; mfrl-sim check reports hidden "
                        "state); auto: set-state for the environments known to keep no hidden state")
    g.add_argument("--gym-wrapper", metavar="MODULE:FUNCTION", help="a function env -> wrapped env, applied after "
                                                                    "gym.make (presets then do not apply)")
    g.add_argument("--state-attr", default=None, help="unwrapped attribute holding the state (default s)")
    g.add_argument("--failure-terminal-reward-below", type=float, metavar="X",
                   help="failure: the episode ends with a reward below X (FrozenLake hole: 0.5)")
    g.add_argument("--failure-reward-below", type=float, metavar="X", help="failure: any reward below X")
    g.add_argument("--failure-info-key", metavar="KEY", help="failure: the step's info[KEY] is true")
    g.add_argument("--failure-states", type=_state_groups, metavar='"S S ..."',
                   help="failure: the next state is one of these; one-component states as 3,5,7, "
                        "others as components joined by ',' and states apart: \"1,2 3,4\"")
    g.add_argument("--reward-scale", type=float, help="multiply the env's reward (e.g. -1), default 1")
    g.add_argument("--reward-min", type=float, help="lowest env reward (if the env does not say)")
    g.add_argument("--reward-max", type=float, help="highest env reward (if the env does not say)")


def _given(args: argparse.Namespace, names: tuple[str, ...]) -> list[str]:
    return ["--" + n.replace("_", "-") for n in names if getattr(args, n, None) is not None]


def build_simulator(args: argparse.Namespace) -> AnySimulator:
    """The simulator the options describe (seen episodic with --episodic); ConfigError names what is wrong."""
    sim = _build_simulator(args)
    if not getattr(args, "episodic", False):
        return sim
    if not args.builtin and not args.plugin:
        raise ConfigError("--episodic applies to gridworld and --plugin (Gymnasium environments are episodic already)")
    if sim.info().episodic:
        raise ConfigError("--episodic: this simulator is episodic already")
    from mfrl.services.episodic import EpisodicView

    return EpisodicView(sim)  # type: ignore[arg-type]


def _build_simulator(args: argparse.Namespace) -> AnySimulator:
    from mfrl.services.loader import load_simulator

    kinds = [k for k, v in ((args.builtin, args.builtin), ("--plugin", args.plugin), ("--gym", args.gym)) if v]
    if len(kinds) != 1:
        raise ConfigError("say which simulator: exactly one of 'gridworld', --plugin MODULE:CLASS or --gym ENV_ID"
                          + (f" (got {', '.join(kinds)})" if kinds else ""))
    if not args.plugin and args.plugin_args is not None:
        raise ConfigError("--plugin-args applies to --plugin only")
    gridworld_only = tuple(o for o in GRIDWORLD_OPTIONS if args.builtin != "highway" or o != "initial_state")
    if args.builtin != "gridworld" and _given(args, gridworld_only):
        raise ConfigError(f"{', '.join(_given(args, gridworld_only))} are for gridworld only")
    if args.builtin != "highway" and _given(args, HIGHWAY_OPTIONS):
        raise ConfigError(f"{', '.join(_given(args, HIGHWAY_OPTIONS))} are for highway only")
    if not args.gym and _given(args, GYM_OPTIONS):
        raise ConfigError(f"{', '.join(_given(args, GYM_OPTIONS))} are for --gym only")
    if args.discretize is not None and not (args.gym or args.plugin):
        raise ConfigError("--discretize is for --gym and --plugin only")
    if args.binned_by is not None and not (args.plugin and args.discretize is not None):
        raise ConfigError("--binned-by is for --plugin with --discretize only (a Gymnasium adapter bins itself)")

    if args.builtin == "gridworld":
        if args.fidelity not in ("low", "high"):
            raise ConfigError(f"gridworld needs --fidelity low or high, got {args.fidelity!r}")
        options = {k: getattr(args, k) for k in GRIDWORLD_OPTIONS if getattr(args, k) is not None}
        if args.failure_reward is not None:
            options["failure_reward"] = args.failure_reward
        return load_simulator("gridworld", {"fidelity": args.fidelity, **options})
    if args.builtin == "highway":
        if args.fidelity not in ("low", "high"):
            raise ConfigError(f"highway needs --fidelity low or high, got {args.fidelity!r}")
        options = {k: getattr(args, k) for k in (*HIGHWAY_OPTIONS, "initial_state") if getattr(args, k) is not None}
        if args.failure_reward is not None:
            options["failure_reward"] = args.failure_reward
        return load_simulator("highway", {"fidelity": args.fidelity, **options})
    if args.plugin:
        if ":" not in args.plugin:
            raise ConfigError(f"--plugin must be MODULE:CLASS, got {args.plugin!r}")
        sim = load_simulator(args.plugin, args.plugin_args or {})
        if args.discretize is None:
            return sim
        from mfrl.services.discretize import Binned, LeftToLearner, parse_discretization

        cells = parse_discretization(args.discretize)
        return LeftToLearner(sim, cells) if args.binned_by == "learner" else Binned(sim, cells)  # type: ignore[arg-type]

    from mfrl.services.gym_adapter import FailurePredicate

    if (args.reward_min is None) != (args.reward_max is None):
        raise ConfigError("give both --reward-min and --reward-max, or neither")
    from mfrl.services.discretize import parse_discretization

    failure = FailurePredicate(terminal_reward_below=args.failure_terminal_reward_below,
                               reward_below=args.failure_reward_below, info_key=args.failure_info_key,
                               states=args.failure_states or ())
    wrapper = None
    if args.gym_wrapper is not None:
        from mfrl.services.specs import load_callable

        wrapper = load_callable(args.gym_wrapper, "--gym-wrapper")
    return load_simulator("gym", {
        "env_id": args.gym, "env_kwargs": args.gym_kwargs or {}, "name": args.name,
        "fidelity": args.fidelity or "default", "mode": args.gym_mode or "episodic", "state_attr": args.state_attr or "s",
        "wrapper": wrapper, "discretize": None if args.discretize is None else parse_discretization(args.discretize),
        "failure": failure, "failure_reward": args.failure_reward,
        "reward_scale": 1.0 if args.reward_scale is None else args.reward_scale,
        "reward_range": None if args.reward_min is None else (args.reward_min, args.reward_max),
    })


# -- commands --------------------------------------------------------------------------------

def cmd_serve(args: argparse.Namespace) -> int:
    from mfrl.protocol.server import SimulatorService, print_ready, run_service

    from mfrl.protocol.server import EpisodeTable

    sim = build_simulator(args)
    if args.name is not None:
        keys.check_chunk(args.name, "--name")
    if args.instance is not None:
        keys.check_chunk(args.instance, "--instance")
    if args.delay_ms is not None:
        if args.delay_ms < 0:
            raise ConfigError(f"--delay-ms must be non-negative, got {args.delay_ms:g}")
        from mfrl.services.costly import costly

        sim = costly(sim, args.delay_ms / 1000.0)
    own = sim.info().fidelity
    if args.fidelity and own and args.fidelity != own:
        # allowed (a class may be served under another fidelity's name), but most often a slip:
        # the high-fidelity class served as "low" because its own options were left out
        log.warning("serving a simulator whose info says fidelity %r under --fidelity %r: if that is not "
                    "meant, give the simulator its fidelity in its own options (e.g. --plugin-args "
                    "'{\"fidelity\": \"%s\"}')", own, args.fidelity, args.fidelity)
    episodes = EpisodeTable(max_episodes=args.max_episodes, idle_timeout=args.idle_timeout)
    service = SimulatorService(sim, name=args.name, fidelity=args.fidelity, instance=args.instance, episodes=episodes)
    return run_service(service, ZenohOptions.from_args(args), ready=print_ready)


def _live(session: Any, args: argparse.Namespace, timeout: float) -> tuple[list[Any], list[str]]:
    """One liveliness query: the live simulator instances and learners the filters keep."""
    sims, learners = set(), set()
    for reply in session.liveliness().get(keys.alive_pattern(), timeout=timeout):
        if reply.ok is None:
            continue
        key = str(reply.ok.key_expr)
        sim = keys.parse_sim_alive_key(key)
        if sim is not None and args.name in (None, sim.name) and args.fidelity in (None, sim.fidelity):
            sims.add(sim)
        learner = keys.parse_learner_alive_key(key)
        if learner is not None and args.name is None and args.fidelity is None:
            learners.add(learner)
    return sorted(sims), sorted(learners)


def cmd_list(args: argparse.Namespace) -> int:
    from mfrl.protocol.pool import instance_stats

    options = ZenohOptions.from_args(args)
    deadline = time.monotonic() + args.timeout
    with open_session(options) as session:
        # Until something answers, ask again for up to --timeout: the endpoints may not be
        # connected yet (a service started a moment ago), and then a query returns at once, empty.
        while True:
            sims, learners = _live(session, args, max(0.1, deadline - time.monotonic()))
            if sims or learners or time.monotonic() >= deadline:
                break
            time.sleep(0.2)
        stats = instance_stats(session, sims, timeout=max(1.0, deadline - time.monotonic()))  # calls, latency
    rows = []
    for sim in sims:
        st = stats.get(sim)
        calls, latency = ((str(st.calls), f"{st.mean_latency_ms:.2f}") if not isinstance(st, (str, type(None)))
                          else ("-", "-"))
        rows.append(("simulator", sim.name, sim.fidelity, sim.instance, calls, latency))
    rows += [("learner", "-", "-", learner, "-", "-") for learner in learners]
    rows.sort()
    if not rows:
        print(f"{PROG}: no live instances found ({describe(options)})", file=sys.stderr)
        return EXIT_UNREACHABLE
    header = ("KIND", "NAME", "FIDELITY", "INSTANCE", "CALLS", "MEAN_MS")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    for row in [header, *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip())
    return EXIT_OK


def cmd_check(args: argparse.Namespace) -> int:
    from mfrl.services.conformance import check_simulator
    from mfrl.services.discretize import Binned

    if args.remote:
        if args.builtin or args.plugin or args.gym:
            raise ConfigError("--remote checks a running service: give no local simulator with it")
        parts = args.remote.split("/")
        if len(parts) not in (2, 3):
            raise ConfigError(f"--remote must be NAME/FIDELITY or NAME/FIDELITY/INSTANCE, got {args.remote!r}")
        from mfrl.protocol.client import RemoteSimulator

        with open_session(ZenohOptions.from_args(args)) as session:
            sim = RemoteSimulator(session, parts[0], parts[1], parts[2] if len(parts) == 3 else None,
                                  timeout=args.timeout, wait=args.timeout)
            # checked as the learner sees it: binned here if it leaves binning to the learner
            report = check_simulator(Binned.for_learner(sim), n_starts=args.starts, seed=args.seed)
    else:
        sim = build_simulator(args)
        report = check_simulator(Binned.for_learner(sim), n_starts=args.starts, seed=args.seed)
        from mfrl.services.gym_adapter import GymSimulator

        if isinstance(sim, GymSimulator) and sim.mode == "set-state":  # does set-state agree with episodes?
            checks, problems = sim.hidden_state_problems(episodes=args.starts, seed=args.seed)
            report.checks += checks
            report.kinds["set-state agrees with episodes (no hidden state)"] = [checks - len(problems), len(problems)]
            report.problems.extend(problems)
    print(report)
    if args.verbose:
        print(report.listing())
    return EXIT_OK if report.ok else EXIT_FAILED


def cmd_router(args: argparse.Namespace) -> int:
    from mfrl.protocol.server import stop_on_signals, wait_for

    options = dataclasses.replace(ZenohOptions.from_args(args), mode="router")
    with stop_on_signals() as stop, open_session(options):
        print(f"{PROG}: router running ({describe(options)})", flush=True)
        wait_for(stop)
    return EXIT_OK


def cmd_secret(args: argparse.Namespace) -> int:
    """Where the secret is (made if missing): the per-user one, or FILE."""
    from mfrl.protocol.secret import ensure_secret

    secret = ensure_secret(args.file)
    print(secret.path)
    return EXIT_OK


def build_parser(kind: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; ``kind`` (a simulator kind) chooses whose options ``--help`` shows."""
    parser = argparse.ArgumentParser(prog=PROG, description="Simulator services of mfrl-falsify over Zenoh.",
                                     epilog="Exit codes: 0 done, 1 check found problems, 2 bad options or "
                                            "configuration, 3 nothing live answered or the simulator failed.")
    add_verbose_argument(parser, top=True)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = add_subcommand(sub, "serve", "serve one simulator instance over Zenoh")
    add_simulator_arguments(p, kind)
    p.add_argument("--name", help="simulator name in the keys (default: the simulator's own)")
    p.add_argument("--instance", help="instance id in the keys (default: HOST-PID); unique per service")
    p.add_argument("--delay-ms", type=float, default=None, metavar="MS",
                   help="add MS milliseconds of wall time to every sample or episode step (stand in for an expensive simulator)")
    p.add_argument("--max-episodes", type=int, default=64, metavar="N",
                   help="episodic: most open episodes at once (default 64)")
    p.add_argument("--idle-timeout", type=float, default=300.0, metavar="SECONDS",
                   help="episodic: forget an episode idle this long (default 300)")
    add_zenoh_arguments(p)
    p.set_defaults(func=cmd_serve)

    p = add_subcommand(sub, "list", "list live simulator and learner instances (exit 3 if none answers)")
    p.add_argument("--name", help="only simulators of this name")
    p.add_argument("--fidelity", help="only simulators of this fidelity")
    p.add_argument("--timeout", type=float, default=2.0,
                   help="seconds to wait for a first answer (default 2); a script can wait for services with it")
    add_zenoh_arguments(p)
    p.set_defaults(func=cmd_list)

    p = add_subcommand(sub, "check", "run the conformance checker on a local simulator or a running service")
    add_simulator_arguments(p, kind)
    p.add_argument("--name", help=argparse.SUPPRESS)
    p.add_argument("--remote", metavar="NAME/FIDELITY[/INSTANCE]", help="check a running service instead")
    p.add_argument("--starts", type=int, default=20, help="initial states to check from (default 20)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the checker's resets and samples (default 0); a simulator must pass with any")
    p.add_argument("--timeout", type=float, default=10.0,
                   help="--remote: seconds to wait for the service to appear, and per call (default 10)")
    add_zenoh_arguments(p)
    p.set_defaults(func=cmd_check)

    p = add_subcommand(sub, "secret", "print the path of the secret every session authenticates with (made if "
                                      "missing, mode 0600); copy it to share a deployment (docs/security.md)")
    p.add_argument("file", nargs="?", help="this secret file instead of the per-user one")
    p.set_defaults(func=cmd_secret)

    p = add_subcommand(sub, "router", "run a Zenoh router that clients and peers connect to")
    add_zenoh_arguments(p, mode=False)
    p.set_defaults(func=cmd_router)
    return parser


def _say(e: MfrlError) -> str:
    return f"error: {e}" if isinstance(e, ConfigError) else f"{e.code} error: {e}"


# options whose value may begin with a minus sign that argparse would take for an option
NEGATIVE_VALUE_OPTIONS = ("--discretize",)


def attach_negative_values(argv: list[str]) -> list[str]:
    """``--discretize -1.2:0.6:10`` as ``--discretize=-1.2:0.6:10``: argparse takes a value that
    begins with ``-`` and is not a plain number for an option and says "expected one argument"."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        arg = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if arg in NEGATIVE_VALUE_OPTIONS and nxt[:1] == "-" and (nxt[1:2].isdigit() or nxt[1:2] == "."):
            out.append(f"{arg}={nxt}")
            i += 2
            continue
        out.append(arg)
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    args = attach_negative_values(list(sys.argv[1:] if argv is None else argv))
    return run_command(PROG, build_parser(help_kind(args)), args, _say)


if __name__ == "__main__":
    sys.exit(main())
