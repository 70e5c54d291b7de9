"""The study subcommands of ``mfrl-learner``: experiment, report, studies, export.

``add_study_commands(subparsers)`` registers them on the learner's argparse subparsers;
like the rest of the command line, they only map options onto a config or a call.

What they write goes under ``results/`` (ignored by git) unless ``--out`` says otherwise:
``report DB`` into ``results/STEM/``, ``export DB`` into ``results/STEM/csv/`` (STEM: the
database's file name without its suffix). The committed report in ``docs/results/`` is
written only by ``docs/regenerate-results.sh``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mfrl.protocol.commands import EXIT_CONFIG, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, add_subcommand

RESULTS_DIR = Path("results")


def default_out(db: str, *sub: str) -> Path:
    """``results/STEM[/SUB...]`` for the database ``.../STEM.sqlite``: outputs never land in docs/."""
    return RESULTS_DIR.joinpath(Path(db).stem, *sub)


def cmd_experiment(args: argparse.Namespace) -> int:
    from mfrl.learner.study.runner import (
        load_study_config,
        run_study,
        with_study_overrides,
    )

    from mfrl.learner.output import check_writable

    from mfrl.learner.study.executors import check_executor

    check_executor(args.executor, args.address, args.workers)
    check_writable(args.db, "--db")  # before the first trial, not after hours of them
    cfg = with_study_overrides(load_study_config(args.config), trials=args.trials, iterations=args.iterations,
                               high_fidelity_delay_s=args.hf_delay, workers=args.workers, hf_budget=args.hf_budget)
    s = cfg.study
    from mfrl.learner.study.stats import few_trials_warning

    warning = few_trials_warning(s.trials)
    if warning:
        print(f"mfrl-learner: warning: {warning}", file=sys.stderr)
    try:
        run = run_study(cfg, args.db, progress=not args.quiet, executor=args.executor, address=args.address)
    except KeyboardInterrupt:
        print("mfrl-learner: interrupted; finished trials are stored - rerun the same command to resume",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    verb = "created" if run.created else "resumed"
    print(f"study {run.study_id} ({s.name}, {verb}) in {args.db}: {run.already_done + run.done}/{run.total} trials "
          f"done ({run.done} in this run, {run.workers} workers, {run.wall_time_s:.1f} s)")
    if run.failed:
        print(f"{len(run.failed)} trials failed (see the trials table, column error): {', '.join(run.failed[:5])}"
              + (" ..." if len(run.failed) > 5 else ""))
    if run.message:
        print(f"mfrl-learner: {run.message}", file=sys.stderr)
    if run.outcome == "interrupted":
        print("interrupted: rerun the same command to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    return EXIT_OK if run.outcome == "complete" else EXIT_FAILED


def cmd_report(args: argparse.Namespace) -> int:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print("mfrl-learner: report needs matplotlib: pip install 'mfrl-falsify[report]'", file=sys.stderr)
        return EXIT_CONFIG
    from mfrl.learner.study.markdown import write_report

    out = write_report(args.db, args.out or default_out(args.db), study_id=args.study)
    print(f"report: {out}")
    from mfrl.learner.study.db import StudyDB
    from mfrl.learner.study.stats import few_trials_warning

    with StudyDB(args.db) as db:
        rows = [r for r in db.studies() if args.study is None or r.study_id == args.study]
    warning = few_trials_warning(rows[-1].config["study"]["trials"]) if rows else None
    if warning:
        print(f"mfrl-learner: warning: {warning}", file=sys.stderr)
    return EXIT_OK


def cmd_studies(args: argparse.Namespace) -> int:
    from mfrl.learner.study.db import StudyDB

    with StudyDB(args.db) as db:
        rows = db.studies()
        if args.json:
            print(json.dumps([{"study_id": r.study_id, "name": r.name, "seed": r.seed, "created_at": r.created_at,
                               "trials": r.trials, "done": r.done, "failed": r.failed, "config_hash": r.config_hash,
                               "config": r.config, "versions": r.versions} for r in rows], indent=1))
            return EXIT_OK
        if not rows:
            print(f"{args.db}: no studies")
        for r in rows:
            st = r.config["study"]
            print(f"{r.study_id:>3}  {r.name:<12} seed {r.seed:<6} {st['trials']} trials x {st['iterations']} it, "
                  f"algorithms {','.join(st['algorithms'])}, r_inc {st['r_inc']}, hf delay {st['high_fidelity_delay_s']} s"
                  f"  |  {r.done}/{r.trials} done, {r.failed} failed  |  created {r.created_at}  {r.config_hash[:12]}")
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    from mfrl.learner.study.db import StudyDB

    with StudyDB(args.db) as db:
        if args.study is not None:
            db.study(args.study)  # a clear error for an unknown id
        for path in db.export_csv(args.out or default_out(args.db, "csv"), args.study):
            print(path)
    return EXIT_OK


def add_study_commands(sub: argparse._SubParsersAction) -> None:
    """Register experiment, report, studies and export on ``mfrl-learner``'s subparsers."""
    exp = add_subcommand(sub, "experiment", "run (or resume) a Monte Carlo study into an SQLite database")
    exp.add_argument("config", help="study config (TOML), e.g. examples/paper-study.toml")
    exp.add_argument("--db", required=True, help="results database (SQLite; created if missing), e.g. "
                                                  "results/paper-study.sqlite")
    exp.add_argument("--trials", type=int, help="trials per algorithm and R_inc (overrides [study] trials)")
    exp.add_argument("--iterations", type=int, help="search iterations per trial (overrides [study] iterations)")
    exp.add_argument("--hf-delay", type=float, dest="hf_delay", metavar="SECONDS",
                     help="wall-time cost of each high-fidelity sample (overrides [study] high_fidelity_delay_s)")
    exp.add_argument("--workers", type=int, help="worker processes (0: one per core)")
    exp.add_argument("--hf-budget", type=int, dest="hf_budget", metavar="N",
                     help="most highest-fidelity samples per trial (overrides [study] hf_budget)")
    exp.add_argument("--executor", choices=["local", "dask"], default="local",
                     help="where trials run: local worker processes (default) or a Dask distributed cluster "
                          "(needs --address; pip install 'mfrl-falsify[dask]')")
    exp.add_argument("--address", metavar="ADDR", help="with --executor dask: the Dask scheduler, e.g. "
                     "tcp://10.0.0.1:8786 (start it with `dask scheduler`, workers with `dask worker ADDR`)")
    exp.add_argument("--quiet", action="store_true", help="no progress bar")
    exp.set_defaults(func=cmd_experiment)

    rep = add_subcommand(sub, "report", "write figures (PNG) and report.md for a study (needs mfrl-falsify[report])")
    rep.add_argument("db", help="results database")
    rep.add_argument("--out", help="directory for the figures and report.md (default results/STEM/ for the "
                                   "database STEM.sqlite)")
    rep.add_argument("--study", type=int, help="study id (default: the latest study in the database)")
    rep.set_defaults(func=cmd_report)

    ls = add_subcommand(sub, "studies", "list the studies in a results database")
    ls.add_argument("db", help="results database")
    ls.add_argument("--json", action="store_true", help="print JSON, configs and versions included")
    ls.set_defaults(func=cmd_studies)

    ex = add_subcommand(sub, "export", "export a results database's tables to CSV")
    ex.add_argument("db", help="results database")
    ex.add_argument("--out", help="directory for one CSV per table (default results/STEM/csv/ for the database "
                                  "STEM.sqlite)")
    ex.add_argument("--study", type=int, help="only this study's rows (default: every study)")
    ex.set_defaults(func=cmd_export)
