"""Checkpoint and resume: killed at any moment and resumed, a campaign ends with the result of
an uninterrupted run, bit for bit, timings aside; the format is plain data and refuses
another version or another config.
"""
from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from procs import REPO, marked_env

from mfrl.learner import checkpoint
from mfrl.learner.campaign.build import CheckpointPlan, build_simulators, initial_state, make_learner, run_campaign
from mfrl.learner.campaign.config import load_config, with_overrides
from mfrl.learner.knowledge import KnowledgeBase
from mfrl.learner.seeding import SeedStream

MF = REPO / "examples" / "gridworld-mf.toml"
TIMINGS = ("wall_time_s", "first_failure_wall_s")


def comparable(d: dict) -> dict:
    """The result without timings, and without where it was written (the runs write to different files)."""
    out = {k: v for k, v in d.items() if k not in TIMINGS}
    out["config"] = {k: v for k, v in d["config"].items() if k != "output"}
    return out


def fresh(cfg):
    sims = build_simulators(cfg)
    return make_learner(cfg, sims), initial_state(cfg, sims)


def test_components_round_trip_exactly_with_shared_objects_kept_shared():
    kb = KnowledgeBase(2, 5, 3)
    for s in [(0, 1), (2, 3), (4, 5)]:
        i = kb.index(s)
        kb.levels[1].update(i, 2, kb.index((9, 9)), 0.1 + 1e-17 * i, False)
    stream = SeedStream(7, "search")
    drawn = [stream.next() for _ in range(5000)]
    value = {"kb": kb, "again": kb, (1, 2): [np.float64(0.3), 2**70, -0.0, float("nan")], "stream": stream,
             "q": np.arange(12, dtype=np.float64).reshape(3, 4) / 7}
    back = checkpoint.from_plain(msgpack.unpackb(msgpack.packb(checkpoint.to_plain(value), use_bin_type=True),
                                                 strict_map_key=False))
    assert back["again"] is back["kb"]  # shared before, shared after
    assert back["kb"].states.states == kb.states.states and back["kb"].levels[1]._slots == kb.levels[1]._slots
    assert back["kb"].levels[1].reward_sum.tobytes() == kb.levels[1].reward_sum.tobytes()
    assert back["q"].tobytes() == value["q"].tobytes()
    assert back[(1, 2)][1] == 2**70 and np.signbit(back[(1, 2)][2]) and np.isnan(back[(1, 2)][3])
    assert list(back) == list(value)  # order kept
    assert [back["stream"].next() for _ in range(5000)] == [stream.next() for _ in range(5000)]
    assert drawn  # (the originals kept drawing; the copy continues from the same position)


def test_a_checkpoint_names_only_learner_classes():
    bad = {"obj": [0, "os:system", []]}
    with pytest.raises(checkpoint.CheckpointError, match="not one of mfrl.learner"):
        checkpoint.from_plain(bad)
    with pytest.raises(checkpoint.CheckpointError, match="cannot checkpoint"):
        checkpoint.to_plain({"x": np.array([object()], dtype=object)})


@pytest.mark.slow
@pytest.mark.parametrize("algorithm,more", [
    ("mf", {}), ("sf", {}), ("unidirectional", {}), ("random", {}), ("cross-entropy", {}),
    ("mf", {"temperature": 0.5}),  # the softmax choice draws from a seed stream of its own
    ("sf", {"hf_budget": 400}),  # stops on the budget, well before the last iteration
])
def test_resumed_at_any_iteration_the_search_ends_as_the_uninterrupted_one(algorithm, more, tmp_path):
    cfg = with_overrides(load_config(MF), iterations=240, algorithm=algorithm, **more)
    learner, s0 = fresh(cfg)
    reference = comparable(learner.search(s0, cfg.iterations).to_dict())
    assert reference["stopped_on"] == ("hf_budget" if "hf_budget" in more else "iterations")
    for k in (1, 17, 120, 239, 240):
        assert_resumed_at(k, cfg, reference, tmp_path / f"{algorithm}-{k}.ck")


def assert_resumed_at(k: int, cfg, reference: dict, path: Path) -> None:
    """Stopped at iteration k with a checkpoint, then resumed by a fresh learner: the reference result."""
    learner, s0 = fresh(cfg)

    def boundary(final: bool) -> None:
        if learner.progress.iteration == k or final:
            checkpoint.save(path, learner, cfg.to_dict())

    learner.search(s0, cfg.iterations, should_stop=lambda: learner.progress.iteration >= k, on_boundary=boundary)
    resumed, s0 = fresh(cfg)
    checkpoint.restore(path, resumed, cfg.to_dict())
    assert resumed.progress.iteration == min(k, len(reference["log"]))
    assert comparable(resumed.search(s0, cfg.iterations, resume=True).to_dict()) == reference, (cfg.algorithm, k)


def test_the_checkpoint_refuses_another_config_and_another_version(tmp_path):
    cfg = with_overrides(load_config(MF), iterations=30)
    path = tmp_path / "c.ck"
    run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(path, every=10))
    other = with_overrides(cfg, seed=9)
    with pytest.raises(checkpoint.CheckpointError, match="another config.*seed"):
        run_campaign(other, build_simulators(other), checkpoint=CheckpointPlan(path, resume=True))
    moved = with_overrides(cfg, json=str(tmp_path / "elsewhere.json"))  # where the result goes may differ
    run_campaign(moved, build_simulators(moved), checkpoint=CheckpointPlan(path, resume=True))
    doc = msgpack.unpackb(path.read_bytes(), strict_map_key=False)
    doc["version"] = checkpoint.VERSION + 1
    path.write_bytes(msgpack.packb(doc, use_bin_type=True))
    with pytest.raises(checkpoint.CheckpointError, match=f"format version {checkpoint.VERSION + 1}"):
        run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(path, resume=True))
    path.write_bytes(b"\x80\x03not a checkpoint")  # e.g. a pickle
    with pytest.raises(checkpoint.CheckpointError):
        run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(path, resume=True))


def learner_cmd(config: Path, out: Path, ck: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "mfrl.learner", "run", str(config), "--quiet", "--json", str(out),
            "--checkpoint", str(ck), "--checkpoint-every", "5", "--resume", *extra]


def checkpoint_iteration(ck: Path) -> int | None:
    """The iteration the checkpoint at ``ck`` stands at (None: none written yet)."""
    try:
        body = msgpack.unpackb(ck.read_bytes(), strict_map_key=False)["body"]
        return msgpack.unpackb(body, strict_map_key=False)["extra"]["iteration"]
    except (OSError, ValueError, KeyError):
        return None


def kill_and_resume(cmd: list[str], kills: list[tuple[str, float]]) -> tuple[list[str], subprocess.CompletedProcess]:
    """Run ``cmd`` and SIGKILL it at each kill in turn (restarting it each time), then run it to the end.

    A kill is ("after", seconds) - any moment, start-up included - or ("past", iteration):
    a random few milliseconds after the checkpoint has passed that iteration.
    """
    ck = Path(cmd[cmd.index("--checkpoint") + 1])
    what = []
    for kind, value in kills:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=marked_env(), cwd=REPO)
        deadline = time.monotonic() + (value if kind == "after" else 300)
        while proc.poll() is None and time.monotonic() < deadline:
            if kind == "past" and (checkpoint_iteration(ck) or 0) >= value:
                time.sleep(random.Random(value).uniform(0, 0.05))
                break
            time.sleep(0.01)
        if proc.poll() is not None:
            what.append(f"{kind} {value:g}: had finished")
            continue
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        at = checkpoint_iteration(ck)
        what.append(f"{kind} {value:g}: killed " + ("before the first checkpoint" if at is None
                                                    else f"with the checkpoint at iteration {at}"))
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=marked_env(), cwd=REPO)
    return what, done


def reference_run(config: Path, tmp_path: Path, *extra: str) -> tuple[dict, float]:
    out = tmp_path / "reference.json"
    t0 = time.monotonic()
    p = subprocess.run(learner_cmd(config, out, tmp_path / "reference.ck", *extra), capture_output=True, text=True,
                       timeout=600, env=marked_env(), cwd=REPO)
    assert p.returncode == 0, p.stderr
    return json.loads(out.read_text()), time.monotonic() - t0


def check_kills(config: Path, tmp_path: Path, seed: int, iterations: int, *extra: str) -> list[str]:
    reference, duration = reference_run(config, tmp_path, *extra)
    rng = random.Random(seed)
    points, killed = [], 0
    plans = [
        [("after", rng.uniform(0.1, 1.0) * duration)],  # one kill at any moment of the run
        sorted([("past", rng.randrange(1, iterations)) for _ in range(2)]),  # two kills mid-search
        [("after", rng.uniform(0.1, 0.6) * duration), *sorted(("past", rng.randrange(1, iterations))
                                                                for _ in range(2))],
    ]
    for n, kills in enumerate(plans):
        out, ck = tmp_path / f"run{n}.json", tmp_path / f"run{n}.ck"
        what, done = kill_and_resume(learner_cmd(config, out, ck, *extra), kills)
        assert done.returncode == 0, done.stderr
        assert comparable(json.loads(out.read_text())) == comparable(reference), what
        points.append(f"run {n}: " + ", ".join(what))
        killed += sum("killed" in w for w in what)
    assert killed >= 3, points  # most kills landed while the campaign ran
    print(f"\nkill points ({config.name}, reference {duration:.2f} s):\n  " + "\n  ".join(points))
    return points


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_gives_the_uninterrupted_result(tmp_path):
    cfg = tmp_path / "mf.toml"
    cfg.write_text(MF.read_text().replace("iterations = 1000", "iterations = 600"))
    check_kills(cfg, tmp_path, 11, 600)


@pytest.mark.slow
def test_sigkill_with_remote_fidelities_then_resume_gives_the_uninterrupted_result(start_service, tmp_path):
    low = start_service("gridworld", "--fidelity", "low", "--instance", "ck-low")
    high = start_service("gridworld", "--fidelity", "high", "--instance", "ck-high")
    cfg = tmp_path / "remote.toml"
    cfg.write_text((REPO / "examples" / "gridworld-mf-remote.toml").read_text())
    text = cfg.read_text()
    assert "iterations = 1000" in text
    cfg.write_text(text.replace("iterations = 1000", "iterations = 300"))
    check_kills(cfg, tmp_path, 23, 300, "--connect", low.endpoint, "--connect", high.endpoint)


@pytest.mark.slow
def test_sigterm_writes_the_checkpoint_and_the_result_and_resume_finishes_it(tmp_path):
    cfg = tmp_path / "mf.toml"
    cfg.write_text(MF.read_text().replace("iterations = 1000", "iterations = 800"))
    campaign = load_config(cfg)
    reference = comparable(run_campaign(campaign, build_simulators(campaign)).to_dict())
    out, ck = tmp_path / "out.json", tmp_path / "c.ck"
    cmd = learner_cmd(cfg, out, ck)
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=marked_env(),
                            cwd=REPO)
    try:
        deadline = time.monotonic() + 120
        while (checkpoint_iteration(ck) or 0) < 100 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
    stopped = json.loads(out.read_text())
    doc = msgpack.unpackb(msgpack.unpackb(ck.read_bytes(), strict_map_key=False)["body"], strict_map_key=False)
    assert stopped["stopped_early"] and stopped["error"] is None and 100 <= stopped["iterations"] < 800
    assert doc["extra"]["final"] is True and doc["extra"]["iteration"] == stopped["iterations"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=marked_env(), cwd=REPO)
    assert p.returncode == 0 and f"after iteration {stopped['iterations']}" in p.stderr, p.stderr
    assert comparable(json.loads(out.read_text())) == reference


def test_a_checkpoint_that_cannot_be_written_stops_the_search_keeping_the_result(tmp_path):
    cfg = with_overrides(load_config(MF), iterations=100)
    blocked = tmp_path / "file"
    blocked.write_text("a file where a folder should be")
    result = run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(blocked / "c.ck", every=10))
    assert result.stopped_early and result.error_code == "config" and result.iterations == 10
    assert "cannot write the checkpoint" in result.error and "c.ck" in result.error


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ["mf", "sf"])
def test_resumed_over_episodic_fidelities_the_search_ends_as_the_uninterrupted_one(algorithm, tmp_path):
    """Both fidelities episodic (Gymnasium's FrozenLake through the adapter's default mode): a
    checkpoint holds no open episode, so the resumed search begins its next trajectory as an
    episode of its own and ends with the uninterrupted result."""
    pytest.importorskip("gymnasium")
    cfg = with_overrides(load_config(REPO / "examples" / "frozenlake" / "frozenlake-mf.toml"), iterations=60,
                         algorithm=algorithm)
    assert {sim.info().kind for sim in build_simulators(cfg)} == {"episodic"}
    learner, s0 = fresh(cfg)
    reference = comparable(learner.search(s0, cfg.iterations).to_dict())
    for k in (1, 23, 59):
        assert_resumed_at(k, cfg, reference, tmp_path / f"{algorithm}-{k}.ck")
