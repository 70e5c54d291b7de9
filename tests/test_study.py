"""The Monte Carlo study: config, trial identity, parallel runs, resume after kills, the pipeline."""
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

import study_faults
from mfrl.learner.campaign.build import build_simulators, run_campaign
from mfrl.learner.campaign.cli import main
from mfrl.learner.study.claims import claims
from mfrl.learner.study.data import load_study
from mfrl.learner.study.db import StudyDB
from mfrl.learner.study.runner import (campaign_for, enumerate_trials, load_study_config, parse_study_config, run_study,
                                run_trial, with_study_overrides)
from mfrl.protocol.errors import ConfigError
from mfrl.services.costly import CostlySimulator
from mfrl.services.gridworld import GridWorld

STUDY_TOML = """
[study]
name = "{name}"
seed = 11
trials = {trials}
iterations = {iterations}
r_inc = [0.0, 5.0]
algorithms = {algorithms}
high_fidelity_delay_s = {delay}

[[fidelities]]
name = "low"
simulator = "gridworld"
options = {{ fidelity = "low" }}

[[fidelities]]
name = "high"
simulator = "gridworld"
options = {{ fidelity = "high" }}
"""


def write_config(tmp_path, name="t", trials=2, iterations=30, algorithms=("sf", "mf", "unidirectional", "random"),
                 delay=0.0) -> Path:
    path = tmp_path / f"{name}.toml"
    algs = "[" + ", ".join(f'"{a}"' for a in algorithms) + "]"
    path.write_text(STUDY_TOML.format(name=name, trials=trials, iterations=iterations, algorithms=algs, delay=delay))
    return path


def timeless(result):
    d = result.comparable()
    d.pop("config"), d.pop("versions")
    return d


def reference(cfg):
    """Every trial of cfg run in-process, one by one: what any resumed or parallel run must store."""
    return {s.key: timeless(run_trial(cfg, s)) for s in enumerate_trials(cfg)}


def assert_complete_and_equal(db_path, cfg, expected):
    with StudyDB(db_path) as db:
        assert db.integrity() == []
        studies = db.studies()
        assert len(studies) == 1
        sid = studies[0].study_id
        keys = [t["trial_key"] for t in db.trials(sid)]
        assert sorted(keys) == sorted(expected)  # every trial exactly once
        assert set(db.trial_status(sid).values()) == {"done"}
        n = db.conn.execute("SELECT COUNT(*) FROM iterations").fetchone()[0]
        assert n == len(expected) * cfg.study.iterations
        for key, want in expected.items():
            assert timeless(db.read_trial(sid, key)) == want, key


# -- config and trial identity ------------------------------------------------------------

def test_the_shipped_study_is_the_papers_experiment(repo):
    cfg = load_study_config(repo / "examples" / "paper-study.toml")
    s, L = cfg.study, cfg.learner
    assert (s.trials, s.iterations, s.r_inc) == (25, 1000, [0.0, 0.25, 1.0, 2.0, 5.0])
    assert set(s.algorithms) == {"sf", "mf", "unidirectional", "random"}
    assert (L.beta, L.t_max, L.epsilon, L.delta, L.m_known, L.m_unknown, L.gamma) == (1250.0, 20, 0.25, 0.5, 10, 5, 0.95)
    assert [f.options["fidelity"] for f in cfg.fidelities] == ["low", "high"]
    trials = enumerate_trials(cfg)
    assert len(trials) == 25 * (3 * 5 + 1) == len({t.key for t in trials})
    high = GridWorld("high")
    starts = {}
    for t in trials:
        assert high.admissible_start(t.initial_state)  # the documented rejection rule
        starts.setdefault(t.index, set()).add((t.initial_state, t.seed))
    # one initial state and seed per index, shared by every algorithm and R_inc (baselines included)
    assert all(len(v) == 1 for v in starts.values())
    assert len({next(iter(v))[0] for v in starts.values()}) >= 15  # drawn, not fixed
    assert len({next(iter(v))[1] for v in starts.values()}) == 25


def test_trial_identity_does_not_depend_on_enumeration_order(repo):
    cfg = with_study_overrides(load_study_config(repo / "examples" / "paper-study.toml"), trials=4)
    flipped = with_study_overrides(cfg, algorithms=list(reversed(cfg.study.algorithms)), r_inc=[5.0, 0.0, 2.0, 1.0, 0.25])
    a = {t.key: t for t in enumerate_trials(cfg)}
    b = {t.key: t for t in enumerate_trials(flipped)}
    assert a == b
    more = {t.key: t for t in enumerate_trials(with_study_overrides(cfg, trials=6))}
    assert all(more[k] == v for k, v in a.items())  # adding trials does not move the existing ones


def test_study_config_errors(tmp_path, repo):
    base = load_study_config(repo / "examples" / "paper-study.toml").to_dict()
    bad = {**base, "study": {**base["study"], "trails": 3}}
    with pytest.raises(ConfigError, match="unknown config key 'study.trails'"):
        parse_study_config(bad)
    with pytest.raises(ConfigError, match="not in \\[learner\\]"):
        parse_study_config({**base, "learner": {**base["learner"], "r_inc": 5.0}})
    remote = parse_study_config({**base, "fidelities": [{"name": "high", "remote": {"name": "g", "fidelity": "high"}}],
                                 "study": {**base["study"], "algorithms": ["sf"]}, "zenoh": {"connect": ["tcp/1.2.3.4:5"]}})
    assert remote.remote and "zenoh" not in remote.identity()  # where it connects is not what it computes
    with pytest.raises(ConfigError, match="unknown config key 'zenoh.conect'"):
        parse_study_config({**base, "zenoh": {"conect": []}})
    with pytest.raises(ConfigError, match="need at least two fidelities"):
        parse_study_config({**base, "fidelities": base["fidelities"][1:]})
    with pytest.raises(ConfigError, match="trials must be at least 1"):
        parse_study_config({**base, "study": {**base["study"], "trials": 0}})


def test_the_study_identity_ignores_only_the_worker_count(repo):
    cfg = load_study_config(repo / "examples" / "paper-study.toml")
    assert with_study_overrides(cfg, workers=7).config_hash() == cfg.config_hash()
    for change in ({"trials": 3}, {"iterations": 10}, {"high_fidelity_delay_s": 0.01}, {"seed": 1}):
        assert with_study_overrides(cfg, **change).config_hash() != cfg.config_hash()


@pytest.mark.slow
def test_a_trial_is_the_campaign_it_names(tmp_path):
    cfg = load_study_config(write_config(tmp_path, iterations=80))
    for spec in enumerate_trials(cfg)[:8]:
        campaign = campaign_for(cfg, spec)
        alone = run_campaign(campaign, build_simulators(campaign))
        assert timeless(run_trial(cfg, spec)) == timeless(alone)
        assert alone.algorithm == spec.algorithm and alone.initial_state == spec.initial_state


def test_costly_high_fidelity_changes_wall_time_only(tmp_path, monkeypatch):
    slept = []
    monkeypatch.setattr("mfrl.services.costly.time.sleep", slept.append)
    inner = GridWorld("high")
    costly = CostlySimulator(inner, 0.25)
    assert costly.info() == inner.info()
    assert costly.sample((1, 1, 2, 2), 0, 5) == inner.sample((1, 1, 2, 2), 0, 5) and slept == [0.25]
    slept.clear()
    plain = load_study_config(write_config(tmp_path, name="plain", iterations=60))
    dear = load_study_config(write_config(tmp_path, name="dear", iterations=60, delay=0.003))
    for spec in enumerate_trials(plain)[:4]:
        slept.clear()
        cheap, slow = run_trial(plain, spec), run_trial(dear, spec)
        assert timeless(cheap) == timeless(slow)
        assert len(slept) == slow.samples["high"] + slow.plausibility_samples and set(slept) == {0.003}
    with pytest.raises(ValueError):
        CostlySimulator(inner, -1)


# -- running and resuming -----------------------------------------------------------------

@pytest.mark.slow
def test_results_do_not_depend_on_the_number_of_workers(tmp_path):
    cfg = load_study_config(write_config(tmp_path))
    expected = reference(cfg)
    for workers in (1, 2):
        db = tmp_path / f"w{workers}.sqlite"
        run = run_study(with_study_overrides(cfg, workers=workers), db, progress=False)
        assert (run.outcome, run.done, run.workers) == ("complete", len(expected), workers)
        assert_complete_and_equal(db, cfg, expected)


@pytest.mark.slow
def test_a_worker_killed_midway_loses_only_unfinished_trials_and_a_rerun_completes(tmp_path):
    cfg = load_study_config(write_config(tmp_path))
    db = tmp_path / "r.sqlite"
    first = run_study(cfg, db, progress=False, trial_fn=study_faults.crash_on_key)
    assert first.outcome == "incomplete" and "worker process died" in first.message
    with StudyDB(db) as d:
        assert d.integrity() == []
        status = d.trial_status(first.study_id)
        assert status[study_faults.CRASH_KEY] == "pending"
        done_before = {k for k, v in status.items() if v == "done"}
        assert first.done == len(done_before) < first.total
    second = run_study(cfg, db, progress=False)
    assert not second.created and second.already_done == len(done_before)
    assert second.outcome == "complete" and second.done == second.total - len(done_before)
    assert_complete_and_equal(db, cfg, reference(cfg))


@pytest.mark.slow
def test_a_trial_that_raises_is_marked_failed_and_rerun(tmp_path):
    cfg = load_study_config(write_config(tmp_path))
    db = tmp_path / "r.sqlite"
    first = run_study(cfg, db, progress=False, trial_fn=study_faults.raise_on_key)
    assert first.outcome == "incomplete" and first.failed == [study_faults.CRASH_KEY]
    assert first.done == first.total - 1
    with StudyDB(db) as d:
        row = [t for t in d.trials(first.study_id) if t["trial_key"] == study_faults.CRASH_KEY][0]
        assert row["status"] == "failed" and "injected failure" in row["error"]
    second = run_study(cfg, db, progress=False)
    assert second.done == 1 and second.outcome == "complete"
    assert_complete_and_equal(db, cfg, reference(cfg))


def _done(db: Path) -> int:
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
        try:
            return con.execute("SELECT COUNT(*) FROM trials WHERE status = 'done'").fetchone()[0]
        finally:
            con.close()
    except sqlite3.OperationalError:  # not created yet
        return 0


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def _workers(pid: int) -> list[int]:
    found = []
    for c in _children(pid):
        try:
            if b"spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes():
                found.append(c)
        except FileNotFoundError:
            pass
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="finds worker processes through /proc")
@pytest.mark.parametrize("kill", ["group", "main", "worker", "sigint"])
def test_a_killed_or_interrupted_study_resumes_with_every_trial_exactly_once(tmp_path, kill):
    # slow high fidelity so that the study is caught mid-way; results do not depend on the delay
    path = write_config(tmp_path, trials=3, iterations=40, algorithms=("sf", "mf"), delay=0.002)
    cfg = load_study_config(path)
    db = tmp_path / "r.sqlite"
    cmd = [sys.executable, "-m", "mfrl.learner", "experiment", str(path), "--db", str(db), "--quiet", "--workers", "2"]
    _workers_seen: list[int] = []
    # output to files, not pipes: a lingering orphan holding a pipe open would hang the test instead of failing it
    out, err_path = (tmp_path / "stdout").open("wb"), tmp_path / "stderr"
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=out, stderr=err_path.open("wb"))
    try:
        deadline = time.monotonic() + 60
        while _done(db) < 2 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, "the study finished before it could be interrupted"
        workers = _workers(proc.pid)
        _workers_seen[:] = workers
        assert workers
        if kill == "group":
            os.killpg(proc.pid, signal.SIGKILL)  # main and workers at once, as a power cut would
        elif kill == "main":
            os.kill(proc.pid, signal.SIGKILL)
        elif kill == "worker":
            os.kill(workers[0], signal.SIGKILL)
        else:
            os.kill(proc.pid, signal.SIGINT)
        code = proc.wait(timeout=60)
        err = err_path.read_bytes()
        if kill == "worker":
            assert code == 1 and b"worker process died" in err
        elif kill == "sigint":
            assert code == 130 and b"rerun the same command" in err
        else:
            assert code == -signal.SIGKILL
        # orphaned workers notice that the main process is gone and exit on their own
        deadline = time.monotonic() + 30
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(w) for w in workers)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for w in _workers_seen:
            if _alive(w):  # never leave a process of ours behind, even when the test fails
                os.kill(w, signal.SIGKILL)
    with StudyDB(db) as d:
        assert d.integrity() == []  # consistent right after the interruption
        runs = d.runs(1)
        assert len(runs) == 1
        if kill in ("group", "main"):
            assert runs[0]["finished_at"] is None  # the killed run never got to record its end
        else:
            assert runs[0]["outcome"] == ("incomplete" if kill == "worker" else "interrupted")
        done_before = sum(v == "done" for v in d.trial_status(1).values())
    assert 2 <= done_before < len(enumerate_trials(cfg))
    rerun = subprocess.run(cmd, capture_output=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    assert b"resumed" in rerun.stdout
    no_delay = with_study_overrides(cfg, high_fidelity_delay_s=0.0)
    assert_complete_and_equal(db, cfg, reference(no_delay))


# -- the whole pipeline -------------------------------------------------------------------

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_the_whole_pipeline_on_a_tiny_study(tmp_path, capsys):
    cfg_path = write_config(tmp_path, trials=3, iterations=30)
    db, out, csvs = tmp_path / "r.sqlite", tmp_path / "report", tmp_path / "csv"
    assert main(["experiment", str(cfg_path), "--db", str(db), "--quiet"]) == 0
    assert "created" in capsys.readouterr().out
    assert main(["experiment", str(cfg_path), "--db", str(db), "--quiet"]) == 0
    assert "(0 in this run" in capsys.readouterr().out  # nothing is run twice
    assert main(["experiment", str(cfg_path), "--db", str(db), "--quiet", "--trials", "2"]) == 0
    said = capsys.readouterr()
    assert "study 2 (t, created)" in said.out  # a smaller study is another study
    assert "warning: 2 trials per point" in said.err and "12.7 standard errors" in said.err  # bands too wide
    assert main(["studies", str(db)]) == 0
    listing = capsys.readouterr().out.strip().splitlines()
    # 3 trials x (3 learners x 2 R_inc + random) = 21; 2 trials: 14
    assert len(listing) == 2 and "21/21 done" in listing[0] and "14/14 done" in listing[1]

    assert main(["report", str(db), "--out", str(out), "--study", "1"]) == 0
    assert "warning: 3 trials per point" in capsys.readouterr().err  # the figures' bands are too wide to read
    names = {"fig3_sample_ratio.png", "fig4_high_fidelity_samples.png", "fig5_failures.png",
             "fig6_failures_per_sample.png", "fig7_baselines.png"}
    assert names <= {p.name for p in out.iterdir()}
    for name in names:
        data = (out / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 5000
    text = (out / "report.md").read_text()
    assert "3 trials per algorithm and R_inc, 30 search iterations" in text
    # each claim's heading carries the verdict its criterion gives on this study's data
    with StudyDB(db) as d:
        judged = {c.title: c.verdict for c in claims(load_study(d, 1))}
    for title in ("High/low sample ratio", "High-fidelity samples, SF vs MF", "Failures per high-fidelity sample",
                  "More failures with the marginal update"):
        line = next(l for l in text.splitlines() if l.startswith(f"### {title}"))
        (full,) = [t for t in judged if t.startswith(title)]
        assert line.rsplit(": ", 1)[1] == judged[full]
        assert judged[full] in ("reproduced", "partly reproduced", "not reproduced")  # measured, not "not measured"
    assert "| it 10 | it 30 |" in text and "| random search | - | 3 |" in text
    assert "Time to the first confirmed failure" in text
    for name in names:
        assert f"]({name})" in text
    # the docs include the claims and the first-failure table by these markers (pymdownx.snippets)
    claims_part = text[text.index("<!-- --8<-- [start:claims] -->"):text.index("<!-- --8<-- [end:claims] -->")]
    assert "## Claims of the paper" in claims_part and "## Figures" not in claims_part
    first = text[text.index("<!-- --8<-- [start:first-failure] -->"):text.index("<!-- --8<-- [end:first-failure] -->")]
    assert first.count("\n|") >= 2

    assert main(["export", str(db), "--out", str(csvs), "--study", "1"]) == 0
    with StudyDB(db) as d:
        n = d.conn.execute("SELECT COUNT(*) FROM iterations i JOIN trials t USING (trial_id) "
                           "WHERE t.study_id = 1").fetchone()[0]
    assert n == 21 * 30
    assert len((csvs / "iterations.csv").read_text().strip().splitlines()) == n + 1


def test_fewer_than_five_trials_are_warned_about():
    from mfrl.learner.study.stats import MIN_TRIALS_FOR_BANDS, few_trials_warning

    assert MIN_TRIALS_FOR_BANDS == 5 and few_trials_warning(5) is None and few_trials_warning(25) is None
    assert "3.2 standard errors" in few_trials_warning(4) and "no 95% confidence band" in few_trials_warning(1)


def test_an_episodic_simulator_made_costly_sleeps_each_step_and_gives_the_same_episodes(monkeypatch):
    """``mfrl-sim serve ... --episodic --delay-ms MS``: the delay goes on every step (services/costly.py)."""
    from mfrl.services import costly as costly_module
    from mfrl.services.costly import CostlyEpisodicSimulator, costly
    from mfrl.services.episodic import EpisodicView
    from mfrl.services.gridworld import GridWorld

    slept = []
    monkeypatch.setattr(costly_module.time, "sleep", slept.append)
    sim = costly(EpisodicView(GridWorld("high")), 0.02)
    plain = EpisodicView(GridWorld("high"))
    assert isinstance(sim, CostlyEpisodicSimulator) and sim.info() == plain.info()
    assert sim.begin((0, 0, 3, 0), 1) == plain.begin((0, 0, 3, 0), 1)
    for k in range(3):
        assert sim.step(k % 4, 10 + k) == plain.step(k % 4, 10 + k)
    assert slept == [0.02] * 3  # one per step, none for begin
    sim.end()
