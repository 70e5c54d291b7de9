"""``mfrl-learner``: the learner's command line. It only maps options onto a config."""
from __future__ import annotations

import argparse
import json
import signal
import sys
from importlib import resources
from pathlib import Path
from typing import Sequence

from mfrl.learner.campaign import build_simulators, run_campaign
from mfrl.learner.config import CampaignConfig, load_config, with_overrides
from mfrl.learner.results import SearchResult
from mfrl.protocol.errors import ConfigError, MfrlError

EXIT_OK, EXIT_ERROR, EXIT_CONFIG, EXIT_SIMULATOR = 0, 1, 2, 3


def write_json(result: SearchResult, path: str, with_log: bool = True) -> None:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(result.to_dict(with_log=with_log), indent=1) + "\n")
    tmp.replace(out)  # never leave a half-written result behind


def summary(result: SearchResult, json_path: str | None) -> str:
    high = result.fidelities[-1]
    lines = [
        f"{result.algorithm.upper()} search: {result.iterations} iterations, seed {result.seed}, "
        f"initial state {list(result.initial_state)}" + (" (stopped early)" if result.stopped_early else ""),
        "samples: " + ", ".join(f"{k} {v}" for k, v in result.samples.items())
        + f"; plausibility checks in {high}: {result.plausibility_samples}",
        f"failure scenarios: {len(result.failures)} distinct, {len(result.plausible_failures)} plausible in {high}",
    ]
    if result.first_failure_high_fidelity_samples is not None:
        lines.append(f"first plausible failure: iteration {result.first_failure_iteration}, after "
                     f"{result.first_failure_high_fidelity_samples} {high}-fidelity samples")
    else:
        lines.append("no plausible failure found")
    lines.append(f"wall time: {result.wall_time_s:.2f} s")
    if json_path:
        lines.append(f"result: {json_path}")
    return "\n".join(lines)


class _StopFlag:
    """SIGINT / SIGTERM ask the search to stop after the current iteration."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, frame: object) -> None:
        self.requested = True

    def install(self) -> None:
        signal.signal(signal.SIGINT, self)
        signal.signal(signal.SIGTERM, self)


def _progress(cfg: CampaignConfig, enabled: bool):
    from tqdm import tqdm

    bar = tqdm(total=cfg.iterations, disable=not enabled, unit="it", desc=cfg.algorithm.upper(),
               dynamic_ncols=True, file=sys.stderr)

    def update(record) -> None:
        bar.update(1)
        if record.iteration % 20 == 0 or record.iteration == cfg.iterations:
            bar.set_postfix(failures=record.plausible_failures, fidelity=record.fidelity,
                            **{f"n_{k}": v for k, v in record.samples.items()}, refresh=False)

    return bar, update


def run_config(cfg: CampaignConfig, quiet: bool = False) -> SearchResult:
    """Run a campaign with a progress bar; SIGINT/SIGTERM stop it and keep what was found."""
    stop = _StopFlag()
    stop.install()
    bar, update = _progress(cfg, enabled=not quiet)
    try:
        sims = build_simulators(cfg)
        result = run_campaign(cfg, sims, on_iteration=update, should_stop=lambda: stop.requested)
    finally:
        bar.close()
    if cfg.output.json:
        write_json(result, cfg.output.json, with_log=cfg.output.log)
    print(summary(result, cfg.output.json))
    if result.error:
        print(f"mfrl-learner: search stopped: {result.error}", file=sys.stderr)
    return result


def _overridden(path: str | Path, args: argparse.Namespace) -> CampaignConfig:
    return with_overrides(load_config(path), seed=args.seed, iterations=args.iterations,
                          r_inc=args.r_inc, json=args.json)


def cmd_run(args: argparse.Namespace) -> int:
    result = run_config(_overridden(args.config, args), quiet=args.quiet)
    return EXIT_SIMULATOR if result.error else EXIT_OK


def cmd_demo(args: argparse.Namespace) -> int:
    with resources.as_file(resources.files("mfrl.learner") / "default.toml") as path:
        cfg = _overridden(path, args)
    print(f"mfrl-learner demo: the embedded default campaign ({cfg.algorithm.upper()} on the "
          f"paper's grid world, {cfg.iterations} iterations, seed {cfg.seed})")
    run_config(cfg, quiet=args.quiet)
    return EXIT_OK


def _campaign_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, help="override the config's seed")
    p.add_argument("--iterations", type=int, help="override the number of search iterations")
    p.add_argument("--r-inc", type=float, dest="r_inc", help="override the marginal update's R_inc")
    p.add_argument("--json", help="write the result as JSON to this path")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mfrl-learner", description="MF-RL-falsify: find failure scenarios "
                                     "with few high-fidelity samples.")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one falsification campaign from a TOML config")
    run.add_argument("config", help="campaign config (TOML)")
    _campaign_options(run)
    run.set_defaults(func=cmd_run)
    demo = sub.add_parser("demo", help="run the embedded default campaign (the paper's grid world)")
    _campaign_options(demo)
    demo.set_defaults(func=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as e:
        print(f"mfrl-learner: config error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    except MfrlError as e:
        print(f"mfrl-learner: {type(e).__name__} [{e.code}]: {e}", file=sys.stderr)
        return EXIT_SIMULATOR
