"""``mfrl-learner``: the learner's command line. It only maps options onto a config.

Exit codes (mfrl.protocol.commands): 0 done (or stopped by a signal), 1 an experiment ended
with failed trials, 2 configuration or usage (a missing optional package too), 3 no
simulator or learner answered, or a simulator failed for good; 130 an interrupted experiment.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import traceback
from importlib import resources
from pathlib import Path
from typing import Sequence

from mfrl.learner.campaign.build import CheckpointPlan, build_simulators, failed_result, run_campaign
from mfrl.learner.campaign.config import HIGHEST_ONLY, CampaignConfig, load_config, with_overrides
from mfrl.learner.campaign.presence import LearnerPresence
from mfrl.learner.campaign.embedded import LocalGridWorld, free_loopback_port
from mfrl.learner.output import check_writable, save_text, write_atomic
from mfrl.learner.results import SearchResult, failure_diversity, failure_state, wilson
from mfrl.learner.campaign.daemon_cli import add_daemon_commands, iteration_text, print_daemon_status
from mfrl.learner.study.cli import add_study_commands
from mfrl.protocol import keys
from mfrl.protocol.commands import (EXIT_CONFIG, EXIT_FAILED, EXIT_OK, EXIT_UNREACHABLE, add_subcommand,
                                    add_verbose_argument, exit_code_of_code, run_command)
from mfrl.protocol.errors import ConfigError, MfrlError
from mfrl.protocol.secret import run_secret
from mfrl.protocol.zenoh_config import ZenohOptions, add_zenoh_arguments, describe, open_session, reach
from mfrl.protocol.server import stop_on_signals

PROG = "mfrl-learner"


def write_json(result: SearchResult, path: str, with_log: bool = True) -> None:
    """The result as JSON at ``path``, written whole or not at all (learner/output.py)."""
    write_atomic(path, (json.dumps(result.to_dict(with_log=with_log), indent=1) + "\n").encode())


def stop_reason(result: SearchResult) -> str:
    """" (stopped on ...)" for a search a budget stopped, else ""."""
    if result.stopped_on == "hf_budget":
        return f" (stopped on the HF budget of {result.hf_budget} samples)"
    if result.stopped_on == "lf_budget":
        return f" (stopped on the LF budget of {result.lf_budget} samples)"
    if result.stopped_on == "time_budget":
        return f" (stopped on the time budget of {result.time_budget_s:g} s)"
    return ""


def summary(result: SearchResult, json_path: str | None, top: int = 5) -> str:
    """What a campaign found, in a few lines: its confirmed failures most likely first."""
    high = result.fidelities[-1]
    d = failure_diversity(result.failures)
    lines = [
        f"{result.algorithm.upper()} search: {result.iterations} iterations, seed {result.seed}, "
        f"initial state {list(result.initial_state)}" + (" (stopped early)" if result.stopped_early else "")
        + stop_reason(result),
        "search samples: " + ", ".join(f"{k} {v}" for k, v in result.samples.items())
        + f"; checks and re-runs in {high}: {result.plausibility_samples}",
        f"failure scenarios found: {len(result.scenarios)}; confirmed by {high}: {len(result.confirmed_scenarios)}",
        f"failures of {high} (each confirmed by {high} itself, counted once per state path): {len(result.failures)}; "
        f"{d['failure_states']} failure states, {d['modes']} named modes",
    ]
    for f in result.ranked_failures()[:top]:
        rep = f.reproduction
        lo, hi = wilson(rep.failures, rep.tries)
        likely = (f"failed again in {rep.failures} of {rep.tries} fresh re-runs (95% {lo:.2f}-{hi:.2f})"
                  if rep.tries else "likelihood not measured (reproduction_tries = 0)")
        lines.append(f"  failure {f.id}: {len(f.witness.steps)} steps to {list(failure_state(f.witness.steps))}"
                     + (f", mode {f.mode}" if f.mode else "") + f"; {likely}")
    if len(result.failures) > top:
        lines.append(f"  ... {len(result.failures) - top} more in the result")
    if result.first_failure_high_fidelity_samples is not None:
        lines.append(f"first confirmed failure: iteration {result.first_failure_iteration}, after "
                     f"{result.first_failure_high_fidelity_samples} {high}-fidelity samples")
    else:
        lines.append("no confirmed failure")
    lines.append(f"wall time: {result.wall_time_s:.2f} s")
    if json_path:
        lines.append(f"result: {json_path} (re-run a failure: mfrl-learner replay {json_path} --failure ID)")
    return "\n".join(lines)


def _progress(cfg: CampaignConfig, enabled: bool):
    from tqdm import tqdm

    bar = tqdm(total=cfg.iteration_limit, disable=not enabled, unit="it", desc=cfg.algorithm.upper(),
               dynamic_ncols=True, file=sys.stderr)

    def update(record) -> None:
        bar.update(1)
        if record.iteration % 20 == 0 or record.iteration == cfg.iterations:
            bar.set_postfix(failures=record.confirmed, fidelity=record.fidelity,
                            **{f"n_{k}": v for k, v in record.samples.items()}, refresh=False)

    return bar, update


def zenoh_options(cfg: CampaignConfig, args: argparse.Namespace) -> ZenohOptions:
    """The config's [zenoh] table, overridden by the command line's options."""
    z = cfg.zenoh
    cli = ZenohOptions.from_args(args)
    listen = cli.listen or tuple(z.listen)
    config_file = cli.config_file or z.config_file
    # without --listen or a `listen` in the Zenoh config file: this host only, a free port we can print
    return ZenohOptions(mode=cli.mode or z.mode, connect=cli.connect or tuple(z.connect), listen=listen,
                        config_file=config_file, multicast_scouting=cli.multicast_scouting or z.multicast_scouting,
                        default_listen=(f"tcp/127.0.0.1:{free_loopback_port()}",),
                        secret_file=cli.secret_file or z.secret_file, auth=cli.auth and z.auth)


def say_waiting(simulator: str, waited: float, limit: float) -> None:
    """Shown every few seconds while the learner waits for a service that is not live yet."""
    print(f"mfrl-learner: waiting for simulator {simulator} ({waited:.0f} s of at most {limit:g} s; "
          "is its mfrl-sim serve started and reachable?)", file=sys.stderr, flush=True)


def campaign_fidelities(cfg: CampaignConfig) -> list[str]:
    names = [f.name for f in cfg.fidelities]
    return names[-1:] if cfg.algorithm in HIGHEST_ONLY else names


def run_config(cfg: CampaignConfig, args: argparse.Namespace) -> int:
    """Run a campaign as the learner daemon (a Zenoh session, liveliness, progress, status); its exit code.

    Every output path is checked before the first sample (exit 2 naming it). Every way out
    writes the result (``output.json``) and the summary: done, stopped by SIGINT / SIGTERM
    after the current iteration (what was found so far), or failed - a simulator, a plug-in,
    a setting - with the error in the result and everything found up to it. The exit code
    follows the result's ``error_code`` (mfrl.protocol.commands); a result that cannot be
    written where asked is written to a fallback (the message says where) and exits 2 if
    the campaign itself succeeded.
    """
    try:
        check_outputs(cfg, args)
    except ConfigError as e:
        print(f"{PROG}: configuration error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    try:
        result = _run_daemon(cfg, args)
    except Exception as e:  # noqa: BLE001 - the result is written whatever went wrong
        if not isinstance(e, MfrlError):
            traceback.print_exc()
        result = failed_result(cfg, e)
    code = exit_code_of_code(result.error_code)
    where: Path | None = None
    if cfg.output.json:
        text = json.dumps(result.to_dict(with_log=cfg.output.log), indent=1) + "\n"
        try:
            where, error = save_text(text, cfg.output.json, beside=getattr(args, "checkpoint", None))
        except OSError as e:
            where, error = None, e
        if error is not None:
            print(f"{PROG}: cannot write the result to {cfg.output.json} ({error.strerror or error}); "
                  + (f"saved it to {where} instead" if where else "no fallback could be written either"),
                  file=sys.stderr)
            code = code or EXIT_CONFIG
    what = "configuration error" if result.error_code == ConfigError.code else "search stopped"
    if result.error and result.iterations == 0 and not result.scenarios:
        # nothing was searched (a plug-in that cannot be built, a simulator absent at start): the
        # error is the whole story, said first, not after an empty summary that looks like a run
        print(f"{PROG}: {what}: {result.error}", file=sys.stderr)
        print("no search ran" + (f"; the result, with its error, is in {where}" if where else ""))
        return code
    print(summary(result, None if where is None else str(where)))
    if result.error:
        print(f"{PROG}: {what}: {result.error}", file=sys.stderr)
    return code


def check_outputs(cfg: CampaignConfig, args: argparse.Namespace) -> None:
    """Every file the campaign will write can be written (ConfigError naming the option and path)."""
    if cfg.output.json:
        check_writable(cfg.output.json, "--json" if getattr(args, "json", None) else "output.json")
    if getattr(args, "checkpoint", None):
        check_writable(args.checkpoint, "--checkpoint")


def _run_daemon(cfg: CampaignConfig, args: argparse.Namespace) -> SearchResult:
    options = zenoh_options(cfg, args)
    instance = args.instance or keys.default_instance()
    with stop_on_signals() as stop, open_session(options) as session:
        sims = build_simulators(cfg, session, wait=args.wait_for_simulators,
                                on_wait=None if args.quiet else say_waiting)
        presence = LearnerPresence(session, instance, algorithm=cfg.algorithm, iterations=cfg.iterations,
                                   seed=cfg.seed, fidelities=campaign_fidelities(cfg))
        with presence:
            if not args.quiet:
                print(f"mfrl-learner: learner {instance} running ({describe(options)}); "
                      f"status: mfrl-learner status --instance {instance} {reach(options)}", file=sys.stderr)
            bar, update = _progress(cfg, enabled=not args.quiet)
            try:
                result = run_campaign(cfg, sims, should_stop=stop.is_set,
                                      on_iteration=lambda r: (update(r), presence.on_iteration(r)),
                                      checkpoint=checkpoint_plan(args))
            except BaseException as e:
                presence.finish(None, error=f"{type(e).__name__}: {e}")
                raise
            finally:
                bar.close()
            presence.finish(result)
    return result


def checkpoint_plan(args: argparse.Namespace) -> CheckpointPlan | None:
    """--checkpoint PATH [--checkpoint-every N] [--resume], or None."""
    path = getattr(args, "checkpoint", None)
    if path is None:
        if getattr(args, "resume", False):
            raise ConfigError("--resume needs --checkpoint PATH (the checkpoint to resume from)", key="--resume")
        return None
    return CheckpointPlan(Path(path), every=args.checkpoint_every, resume=args.resume,
                          log=lambda message: print(f"{PROG}: {message}", file=sys.stderr))


def _overridden(cfg: CampaignConfig, args: argparse.Namespace) -> CampaignConfig:
    return with_overrides(cfg, seed=args.seed, iterations=args.iterations, r_inc=args.r_inc, json=args.json,
                          hf_budget=args.hf_budget, lf_budget=args.lf_budget, time_budget_s=args.time_budget,
                          temperature=args.temperature, workers=args.workers)


def cmd_run(args: argparse.Namespace) -> int:
    return run_config(_overridden(load_config(args.config), args), args)


def demo_config() -> CampaignConfig:
    """The embedded default campaign (``default.toml`` of this package)."""
    with resources.as_file(resources.files("mfrl.learner.campaign") / "default.toml") as path:
        return load_config(path)


def cmd_demo(args: argparse.Namespace) -> int:
    """The embedded default: local grid-world services on loopback, MF-RL-falsify against them."""
    if args.secret_file is None and not args.no_auth:  # a secret of this run only, for it and its services
        with tempfile.TemporaryDirectory(prefix="mfrl-demo-") as folder:
            args.secret_file = str(run_secret(folder).path)
            return cmd_demo(args)
    cfg = _overridden(demo_config(), args)
    json_path = Path(cfg.output.json or "results/demo.json")
    if args.in_process:
        cfg = with_overrides(cfg, fidelities=[{"name": f.name, "simulator": "gridworld",
                                               "options": {"fidelity": f.remote.fidelity}}
                                              for f in cfg.fidelities if f.remote is not None])
        print(f"mfrl-learner demo: {cfg.algorithm.upper()} on the paper's grid world, in-process simulators")
        return run_config(cfg, args)
    log = json_path.with_name(json_path.stem + "-services.log")
    with LocalGridWorld(log, secret_file=args.secret_file, auth=not args.no_auth) as services:
        print(f"mfrl-learner demo: grid-world services low and high on {', '.join(services.endpoints)} "
              f"(log: {log})")
        print(f"mfrl-learner demo: {cfg.algorithm.upper()} against them, {cfg.iterations} iterations, seed {cfg.seed}")
        args.connect = list(args.connect) + services.endpoints
        code = run_config(cfg, args)
        services.check_alive()
    print("mfrl-learner demo: services stopped")
    return code


def cmd_status(args: argparse.Namespace) -> int:
    """Ask running learner daemons for their status."""
    from mfrl.protocol.messages import decode_learner_status

    options = ZenohOptions.from_args(args)
    found = 0
    with open_session(options) as session:
        if args.instance:
            instances = [args.instance]
        else:
            instances = sorted({i for r in session.liveliness().get(keys.learner_alive_pattern(), timeout=args.timeout)
                                if r.ok is not None and (i := keys.parse_learner_alive_key(str(r.ok.key_expr)))})
        for instance in instances:
            for reply in session.get(keys.learner_status_key(instance), timeout=args.timeout):
                if reply.ok is None:
                    continue
                try:
                    st = decode_learner_status(reply.ok.payload.to_bytes())
                except MfrlError as e:
                    print(f"{instance}: bad status reply: {e}", file=sys.stderr)
                    continue
                found += 1
                print(f"{st.instance}: {st.state}, {st.algorithm.upper()} {iteration_text(st.iteration, st.iterations)}, "
                      f"fidelity {st.fidelity}, samples " + ", ".join(f"{k} {v}" for k, v in st.samples.items())
                      + f", failure scenarios {st.failures}, confirmed failures {st.confirmed_failures}, {st.elapsed_s:.1f} s"
                      + (f", error: {st.error}" if st.error else ""))
        if not args.instance:
            found += print_daemon_status(session, args.timeout)
    if not found:
        print(f"mfrl-learner: no learner answered ({describe(options)})", file=sys.stderr)
        return EXIT_UNREACHABLE
    return EXIT_OK


def _campaign_options(p: argparse.ArgumentParser, demo: CampaignConfig | None = None) -> None:
    """The options of a campaign: they override the config's keys, or (``demo``) the embedded campaign's."""
    if demo is None:
        helps = ["override the config's seed",
                 "override the config's iterations (0: no limit, needs an HF budget)",
                 "override the config's [learner] r_inc (the marginal update's R_inc)",
                 "write the result as JSON to this path (default: the config's [output] json)",
                 "seconds to wait at start for remote simulators to appear (default: each remote's wait, 120 s "
                 "unless the config says; the learner says every few seconds that it waits)",
                 "override the config's [learner] temperature (softmax of the action choice; 0: the paper's "
                 "greedy choice)"]
    else:
        waits = sorted({f.remote.wait for f in demo.fidelities if f.remote is not None})
        helps = [f"the search's seed (default {demo.seed})",
                 f"search iterations (default {demo.iterations}; 0: no limit, needs an HF budget)",
                 f"the marginal update's R_inc (default {demo.learner.r_inc:g})",
                 f"write the result as JSON to this path (default {demo.output.json})",
                 f"seconds to wait at start for the services to appear (default {', '.join(f'{w:g}' for w in waits)} s)",
                 f"softmax temperature of the action choice (default {demo.learner.temperature:g}: the paper's "
                 "greedy choice)"]
    p.add_argument("--seed", type=int, help=helps[0])
    p.add_argument("--iterations", type=int, help=helps[1])
    p.add_argument("--hf-budget", type=int, dest="hf_budget", metavar="N",
                   help="stop before the highest fidelity's samples (search, checks, re-runs) would exceed N")
    p.add_argument("--lf-budget", type=int, dest="lf_budget", metavar="N",
                   help="stop before the samples of all lower fidelities together would exceed N")
    p.add_argument("--time-budget", type=float, dest="time_budget", metavar="S",
                   help="stop the search once it has run for S seconds of wall time")
    p.add_argument("--temperature", type=float, help=helps[5])
    p.add_argument("--workers", type=int, metavar="N",
                   help="N trajectories in flight at once (overrides [learner] workers), sharing one knowledge "
                        "base (their samples of a fidelity in one batch over its instances; 1: one at a time)")
    p.add_argument("--r-inc", type=float, dest="r_inc", help=helps[2])
    p.add_argument("--json", metavar="PATH", help=helps[3])
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--instance", help="this learner's instance name in Zenoh keys (default HOST-PID)")
    p.add_argument("--wait-for-simulators", type=float, default=None, metavar="S", help=helps[4])
    add_zenoh_arguments(p)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="MF-RL-falsify: find failure scenarios "
                                     "with few high-fidelity samples.",
                                     epilog="Exit codes: 0 done, 1 an experiment had failed trials, 2 configuration "
                                            "or usage, 3 no simulator or learner answered or a simulator failed, "
                                            "130 interrupted.")
    add_verbose_argument(parser, top=True)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    run = add_subcommand(sub, "run", "run one falsification campaign from a TOML config")
    run.add_argument("config", help="campaign config (TOML)")
    _campaign_options(run)
    run.add_argument("--checkpoint", metavar="PATH", help="write the learner's whole state to PATH (atomically) "
                     "every --checkpoint-every iterations and whenever the search stops")
    run.add_argument("--checkpoint-every", type=int, default=100, metavar="N",
                     help="iterations between checkpoints (default 100)")
    run.add_argument("--resume", action="store_true", help="continue from --checkpoint PATH if it exists (the "
                     "result equals an uninterrupted run's); the config must be the one it was written with")
    run.set_defaults(func=cmd_run)
    demo_cfg = demo_config()
    demo = add_subcommand(sub, "demo", f"the embedded default: the paper's grid world as two services on loopback, "
                                       f"and {demo_cfg.algorithm.upper()}-RL-falsify against them")
    _campaign_options(demo, demo_cfg)
    demo.add_argument("--in-process", action="store_true", help="the same campaign with in-process simulators")
    demo.set_defaults(func=cmd_demo)
    status = add_subcommand(sub, "status", "ask running learners for their progress (exit 3 if none answers)")
    status.add_argument("--instance", help="one learner instance (default: every live learner)")
    status.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for answers (default 2)")
    add_zenoh_arguments(status)
    status.set_defaults(func=cmd_status)
    rp = add_subcommand(sub, "replay", "re-run a failure from its witness (or with fresh seeds), show it, export it "
                                       "as a scenario (exit 0 reproduced, 1 not reproduced, 2 bad input, 3 no simulator)")
    rp.add_argument("source", help="a campaign result (JSON) or a scenario file")
    which = rp.add_mutually_exclusive_group()
    which.add_argument("--failure", type=int, metavar="ID", help="which confirmed failure of the result, by id "
                       "(default: the most likely, listed first)")
    which.add_argument("--scenario", type=int, metavar="K", help="instead, failure scenario K (from 1) as the search "
                       "found it, confirmed or not, with its recorded seeds")
    rp.add_argument("--fresh", type=int, metavar="N", help="re-run the actions N times with fresh seeds and report how "
                    "many fail again (exit 0 if any does)")
    rp.add_argument("--seed", type=int, default=0, help="seed of the --fresh re-runs (default 0)")
    rp.add_argument("--fidelity", help="fidelity to re-run it in (default: the highest; a scenario file: its own)")
    rp.add_argument("--out", metavar="PNG", help="where to save the picture (default: next to SOURCE)")
    rp.add_argument("--no-render", action="store_true", help="re-run and report only, draw nothing")
    rp.add_argument("--export", metavar="FILE", help="write the failure as a portable scenario file")
    add_zenoh_arguments(rp)
    rp.set_defaults(func=cmd_replay)
    add_daemon_commands(sub)
    add_study_commands(sub)
    return parser


def cmd_replay(args: argparse.Namespace) -> int:
    """Re-run one failure (from a result or a scenario file), print it, draw it, optionally export it."""
    from mfrl.learner.campaign import replay as rp
    from mfrl.learner.campaign import scenario as sc

    try:
        data = json.loads(Path(args.source).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"cannot read {args.source}: {e}") from None
    zenoh: dict = {}
    if sc.is_scenario(data):
        scenario = sc.from_dict(data, args.source)
        if args.fidelity and args.fidelity != scenario.fidelity:
            raise ConfigError(f"{args.source} is a {scenario.fidelity}-fidelity scenario; edit its options to change it")
    else:
        scenario = rp.scenario_from_result(data, args.failure, args.fidelity, origin=args.source,
                                           scenario=args.scenario)
        zenoh = (data.get("config") or {}).get("zenoh") or {}
    if args.export:
        sc.write(scenario, args.export)
        print(f"scenario written: {args.export}")
    if args.fresh is not None and args.fresh < 1:
        raise ConfigError(f"--fresh must be at least 1, got {args.fresh}", key="--fresh")
    if scenario.remote is None:
        return _replay_on(args, scenario, rp.open_simulator(scenario))
    from mfrl.learner.campaign.config import ZenohConfig, parse_struct

    z = parse_struct(zenoh, ZenohConfig, f"{args.source} [zenoh]")
    cli = ZenohOptions.from_args(args)
    options = ZenohOptions(mode=cli.mode or z.mode, connect=cli.connect or tuple(z.connect),
                           listen=cli.listen or tuple(z.listen), config_file=cli.config_file or z.config_file,
                           multicast_scouting=cli.multicast_scouting or z.multicast_scouting,
                           secret_file=cli.secret_file or z.secret_file, auth=cli.auth and z.auth)
    if not options.has_endpoints:
        raise ConfigError(f"{args.source}: fidelity {scenario.fidelity!r} is the remote simulator "
                          f"{scenario.remote.name}/{scenario.remote.fidelity}: replay needs a Zenoh session that "
                          "reaches it (--connect ENDPOINT, --zenoh-config FILE, or a result whose [zenoh] says)",
                          key="--connect")
    with open_session(options) as session:
        sim = rp.open_simulator(scenario, session, on_wait=say_waiting)
        try:
            return _replay_on(args, scenario, sim)
        finally:
            close = getattr(sim, "close", None)
            if callable(close):
                close()


def _replay_on(args: argparse.Namespace, scenario, sim) -> int:
    from mfrl.learner.campaign import replay as rp

    if args.fresh is not None:
        rep = rp.fresh(scenario, sim, args.fresh, args.seed or 0)
        print(f"replay of {args.source}: {len(scenario.steps)} actions in {scenario.fidelity}; "
              + rp.describe_fresh(rep, args.seed or 0))
        return EXIT_OK if rep.failures else EXIT_FAILED
    outcome = rp.replay(scenario, sim)
    print(rp.describe(outcome, sim.info().action_names))
    if not args.no_render:
        stem = Path(args.source).with_suffix("")
        tag = scenario.source.get("failure", scenario.source.get("scenario", ""))
        out = args.out or f"{stem}-failure{tag}-{scenario.fidelity}.png"
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        drawn = rp.render(scenario, sim, out)
        if drawn is None:
            print(f"({scenario.simulator or 'the remote simulator'} cannot draw itself here: no render_scenario)")
        else:
            if drawn.get("text"):
                print(drawn["text"])
            print(f"picture: {drawn['path']}")
    return EXIT_OK if outcome.reproduced else EXIT_FAILED


def _say(e: MfrlError) -> str:
    return f"config error: {e}" if isinstance(e, ConfigError) else f"{type(e).__name__} [{e.code}]: {e}"


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(PROG, build_parser(), None if argv is None else list(argv), _say)
