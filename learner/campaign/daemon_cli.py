"""``mfrl-learner daemon | submit | result | cancel``: the campaign daemon and its clients.

    mfrl-learner daemon [--db PATH] [--name NAME] [--parallel N] [--allow-module MOD ...] [zenoh options]
    mfrl-learner submit CONFIG.toml [--daemon NAME] [zenoh options]      prints the campaign id alone
    mfrl-learner status [zenoh options]                                 daemons' queues and running learners
    mfrl-learner result ID --json PATH [zenoh options]                  exit codes: commands.campaign_result_exit
    mfrl-learner cancel ID [zenoh options]

Clients find daemons by their liveliness tokens; with several daemons, ``--daemon`` picks
one (``submit`` needs it then; the others ask every daemon and use the one that knows the id).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

from mfrl.protocol import keys
from mfrl.protocol.commands import (EXIT_CANCELLED, EXIT_CONFIG, EXIT_FAILED, EXIT_OK, EXIT_PENDING, EXIT_UNREACHABLE,
                                    add_subcommand, campaign_result_exit)
from mfrl.protocol.errors import ConfigError, InvalidRequest, MfrlError, SimulatorUnavailable, error_from_code
from mfrl.protocol.messages import (CampaignInfo, CampaignList, CampaignQuery, CampaignResult, CampaignSubmit,
                                    ErrorReply, decode_daemon, encode_daemon)
from mfrl.protocol.zenoh_config import ZenohOptions, add_zenoh_arguments, describe, open_session, reach

# exit codes of `mfrl-learner result` beside campaign_result_exit's (protocol/commands.py): written,
# no daemon knows the campaign
EXIT_DONE, EXIT_NO_DAEMON = EXIT_OK, EXIT_UNREACHABLE


def daemons(session: Any, timeout: float) -> list[str]:
    """The live campaign daemons, sorted."""
    return sorted({d for r in session.liveliness().get(keys.daemon_alive_pattern(), timeout=timeout)
                   if r.ok is not None and (d := keys.parse_daemon_alive_key(str(r.ok.key_expr)))})


def ask(session: Any, daemon: str, op: str, request: Any, timeout: float) -> Any:
    """One query to one daemon; an error reply is raised as its typed error."""
    for reply in session.get(keys.daemon_key(daemon, op), payload=encode_daemon(request), timeout=timeout):
        raw = reply.ok.payload.to_bytes() if reply.ok is not None else reply.err.payload.to_bytes()
        if raw == b"Timeout":
            break
        message = decode_daemon(raw)
        if isinstance(message, ErrorReply):
            raise error_from_code(message.code, f"daemon {daemon}: {message.message}")
        return message
    raise SimulatorUnavailable(f"daemon {daemon} did not answer {op!r} within {timeout:g} s")


def _pick(session: Any, args: argparse.Namespace) -> list[str]:
    """The daemons to ask: --daemon, or every live one, waiting up to --timeout for one to appear
    (a daemon started a moment ago, or a connection still being made, is waited for, and said so)."""
    if args.daemon:
        return [args.daemon]
    deadline = time.monotonic() + args.timeout
    found = daemons(session, min(1.0, args.timeout))
    if not found and time.monotonic() < deadline:
        print(f"mfrl-learner: waiting up to {args.timeout:g} s for a campaign daemon ...", file=sys.stderr)
        while not found and time.monotonic() < deadline:
            time.sleep(0.2)
            found = daemons(session, max(0.1, min(1.0, deadline - time.monotonic())))
    if not found:
        raise SimulatorUnavailable(f"no campaign daemon answered ({describe(ZenohOptions.from_args(args))}); "
                                   "start one with `mfrl-learner daemon` and give its endpoint with --connect")
    return found


def _by_id(session: Any, args: argparse.Namespace, op: str) -> Any:
    """Ask every daemon (or --daemon) about args.id; the answer of the one that knows it."""
    last: Exception | None = None
    for daemon in _pick(session, args):
        try:
            return ask(session, daemon, op, CampaignQuery(id=args.id), args.timeout)
        except MfrlError as e:
            last = e
    assert last is not None
    raise last


def hint(args: argparse.Namespace) -> str:
    """The zenoh options of this command, to print in commands for the user to run."""
    parts = [f"--connect {ep}" for ep in args.connect]
    if args.mode:
        parts.insert(0, f"--mode {args.mode}")
    if args.zenoh_config:
        parts.append(f"--zenoh-config {args.zenoh_config}")
    return " ".join(parts)


def iteration_text(iteration: int, iterations: int) -> str:
    """``iteration 12/300``, or ``iteration 12 (no limit)`` for ``iterations = 0`` (a budget or a stop ends it)."""
    return f"iteration {iteration}/{iterations}" if iterations else f"iteration {iteration} (no limit)"


def format_campaign(c: CampaignInfo, daemon: str) -> str:
    limit = f"{c.iterations} iterations" if c.iterations else "no iteration limit"
    line = (f"{c.id}: {c.state}, {c.algorithm.upper()} {limit}, seed {c.seed}, "
            f"submitted {c.submitted} to {daemon}")
    if c.iteration is not None:
        line += ", " + iteration_text(c.iteration, c.iterations)
    if c.attempts > 1:
        line += f", started {c.attempts} times"
    if c.error:
        line += f", error: {c.error.splitlines()[-1] if c.error.strip() else c.error}"
    return line


# -- commands -----------------------------------------------------------------------------

def cmd_daemon(args: argparse.Namespace) -> int:
    import logging

    from mfrl.learner.campaign.embedded import free_loopback_port
    from mfrl.learner.campaign.queue import CampaignQueue
    from mfrl.learner.campaign.campaign_daemon import CampaignDaemon
    from mfrl.protocol.server import stop_on_signals

    logging.basicConfig(level=logging.INFO, format="mfrl-learner daemon: %(message)s", stream=sys.stderr)
    options = ZenohOptions.from_args(args)
    if not options.listen and not options.config_file:
        options = dataclasses.replace(options, listen=(f"tcp/127.0.0.1:{free_loopback_port()}",))
    name = args.name or keys.default_instance()
    from mfrl.learner.output import check_writable

    check_writable(args.db, "--db")
    from mfrl.learner.study.executors import check_executor, dask_client

    check_executor(args.executor, args.address, None)
    client = dask_client(args.address) if args.executor == "dask" else None  # (before the queue is opened)
    db = Path(args.db)
    queue = CampaignQueue(db)
    # the children connect to this daemon (it hears their progress) and to where it connects
    own = [ep.replace("0.0.0.0", "127.0.0.1").replace("[::]", "127.0.0.1") for ep in options.listen]
    child_args: list[str] = []
    for ep in [*own, *options.connect]:
        child_args += ["--connect", ep]
    if options.mode and options.mode != "router":
        child_args += ["--mode", options.mode]
    # the children authenticate as the daemon does
    child_args += ["--secret-file", options.secret_file] if options.secret_file else []
    child_args += [] if options.auth else ["--no-auth"]
    try:
        with stop_on_signals() as stop, open_session(options) as session:
            service = CampaignDaemon(session, name, queue, db.with_name(db.name + ".d"), parallel=args.parallel,
                                      allow_modules=set(args.allow_module), child_args=child_args,
                                      dask_client=client)
            with service:
                print(f"mfrl-learner daemon {name}: ready ({describe(options)}; queue {db})", flush=True)
                print(f"  submit: mfrl-learner submit CONFIG.toml {reach(options)}\n"
                      f"  status: mfrl-learner status {reach(options)}", flush=True)
                service.run(stop)
    finally:
        queue.close()
        if client is not None:
            client.close()
    return 0


def cmd_submit(args: argparse.Namespace) -> int:
    from mfrl.learner.campaign.config import load_config

    load_config(args.config)  # validated here (errors name the file's keys), and again by the daemon
    try:
        data = tomllib.loads(Path(args.config).read_text())
    except OSError as e:
        raise ConfigError(f"cannot read {args.config}: {e}") from None
    options = ZenohOptions.from_args(args)
    with open_session(options) as session:
        found = _pick(session, args)
        if len(found) > 1:
            raise ConfigError(f"several campaign daemons are live ({', '.join(found)}): choose one with --daemon")
        answer = ask(session, found[0], "submit", CampaignSubmit(config=data), args.timeout)
    assert isinstance(answer, CampaignList)
    cid = answer.campaigns[0].id
    print(cid)
    print(f"mfrl-learner: campaign {cid} queued on daemon {answer.daemon}; status: mfrl-learner status {hint(args)}; "
          f"result: mfrl-learner result {cid} --json RESULT.json {hint(args)}".replace("  ", " "), file=sys.stderr)
    return 0


def cmd_result(args: argparse.Namespace) -> int:
    try:
        with open_session(ZenohOptions.from_args(args)) as session:
            answer = _by_id(session, args, "result")
    except (SimulatorUnavailable, InvalidRequest) as e:
        print(f"mfrl-learner: {e}", file=sys.stderr)
        return EXIT_NO_DAEMON
    assert isinstance(answer, CampaignResult)
    c = answer.campaign
    code = campaign_result_exit(c.state, _error_code(answer.json))
    if c.state in ("done", "failed") and answer.json is not None:
        from mfrl.learner.output import save_text

        out, error = save_text(answer.json, args.json)  # (atomic; no temporary file left if it fails)
        if error is not None:
            print(f"mfrl-learner: cannot write {args.json} ({error.strerror or error}); wrote {out} instead",
                  file=sys.stderr)
            code = code or EXIT_CONFIG
        print(f"mfrl-learner: campaign {c.id} {c.state}; result written to {out}", file=sys.stderr)
    else:
        print(f"mfrl-learner: campaign {c.id} is {c.state}" + (f": {c.error}" if c.error else "")
              + ("; ask again later" if code == EXIT_PENDING else ""), file=sys.stderr)
    return code


def _error_code(result_json: str | None) -> str | None:
    """The ``error_code`` of a campaign's result JSON (None without one, or if it is not a result)."""
    if result_json is None:
        return None
    try:
        result = json.loads(result_json)
    except ValueError:
        return None
    code = result.get("error_code") if isinstance(result, dict) else None
    return code if isinstance(code, str) else None


def cmd_cancel(args: argparse.Namespace) -> int:
    with open_session(ZenohOptions.from_args(args)) as session:
        answer = _by_id(session, args, "cancel")
    c = answer.campaigns[0]
    print(f"mfrl-learner: campaign {c.id} is {c.state}"
          + (" (it stops after its current iteration)" if c.state == "running" else ""), file=sys.stderr)
    return 0


def print_daemon_status(session: Any, timeout: float) -> int:
    """``mfrl-learner status``'s part: every daemon's queue; returns how many daemons answered."""
    n = 0
    for daemon in daemons(session, timeout):
        try:
            answer = ask(session, daemon, "status", CampaignQuery(), timeout)
        except MfrlError as e:
            print(f"daemon {daemon}: {e}", file=sys.stderr)
            continue
        n += 1
        print(f"daemon {daemon}: {len(answer.campaigns)} campaigns")
        for c in answer.campaigns:
            print("  " + format_campaign(c, daemon))
    return n


def add_daemon_commands(sub: Any) -> None:
    p = add_subcommand(sub, "daemon", "a long-lived learner service: queue and run submitted campaigns")
    p.add_argument("--db", default="learnerd.sqlite", help="the queue and results (SQLite; default learnerd.sqlite)")
    p.add_argument("--name", help="this daemon's name in Zenoh keys (default HOST-PID)")
    p.add_argument("--parallel", type=int, default=1, metavar="N", help="campaigns run at once (default 1)")
    p.add_argument("--executor", choices=["local", "dask"], default="local",
                   help="where campaigns run: child processes here (default) or tasks of a Dask cluster "
                        "(needs --address; the daemon must listen where the workers can reach it)")
    p.add_argument("--address", metavar="ADDR", help="with --executor dask: the Dask scheduler, e.g. tcp://10.0.0.1:8786")
    p.add_argument("--allow-module", action="append", default=[], metavar="MODULE",
                   help="accept configs that import Python code from MODULE (repeatable; default: none)")
    add_zenoh_arguments(p)
    p.set_defaults(func=cmd_daemon)

    def client(name: str, help_: str, func: Any, with_id: bool = True) -> argparse.ArgumentParser:
        c = add_subcommand(sub, name, help_)
        if with_id:
            c.add_argument("id", help="the campaign id `submit` printed")
        c.add_argument("--daemon", help="the daemon's name (default: any live daemon)")
        c.add_argument("--timeout", type=float, default=5.0,
                       help="seconds to wait for a daemon to appear and for its answers (default 5)")
        add_zenoh_arguments(c)
        c.set_defaults(func=func)
        return c

    s = client("submit", "hand a campaign config to a learner daemon (prints its id)", cmd_submit, with_id=False)
    s.add_argument("config", help="campaign config (TOML)")
    r = client("result", f"write a campaign's result JSON (exit {EXIT_DONE}: written, {EXIT_PENDING}: queued or "
                         f"running, failed: as its run exited ({EXIT_UNREACHABLE}: a simulator, {EXIT_CONFIG}: configuration, "
                         f"{EXIT_FAILED}: no result), {EXIT_CANCELLED}: cancelled, {EXIT_NO_DAEMON}: "
                         "no daemon knows it)", cmd_result)
    r.add_argument("--json", required=True, metavar="PATH", help="where to write the result")
    client("cancel", "cancel a queued or running campaign", cmd_cancel)
