"""Nothing lost at the end: every output is checked before the first sample, a result that
cannot be written where asked goes to a fallback, no temporary file is ever left, and a
checkpoint is written via a temporary file (a process killed inside the write leaves the
previous one whole) and carries a checksum (a flipped bit is refused, not loaded)."""
from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import msgpack
import pytest
from procs import REPO, marked_env

from mfrl.learner import checkpoint, output
from mfrl.learner.campaign.build import CheckpointPlan, build_simulators, run_campaign
from mfrl.learner.campaign.cli import main as learner_main
from mfrl.learner.campaign.config import load_config, with_overrides
from mfrl.protocol.errors import ConfigError

MF = REPO / "examples" / "gridworld-mf.toml"
RUN = ["run", str(MF), "--iterations", "20", "--quiet"]


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith((".tmp", ".probe")))


def test_an_output_path_that_cannot_be_written_is_a_config_error_naming_it(tmp_path):
    (tmp_path / "a-folder").mkdir()
    (tmp_path / "a-file").write_text("x")
    with pytest.raises(ConfigError, match=r"--json .*a-folder: is a folder, not a file"):
        output.check_writable(tmp_path / "a-folder", "--json")
    with pytest.raises(ConfigError, match=r"--checkpoint .*a-file/c.ck: .*a-file is not a folder") as e:
        output.check_writable(tmp_path / "a-file" / "c.ck", "--checkpoint")
    assert e.value.key == "--checkpoint"
    output.check_writable(tmp_path / "new" / "deeper" / "out.json", "--json")  # made when written
    assert leftovers(tmp_path) == [] and not (tmp_path / "new").exists()


def test_run_checks_its_outputs_before_the_first_sample(tmp_path, capsys):
    (tmp_path / "out").mkdir()
    code = learner_main([*RUN, "--json", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and f"--json {tmp_path / 'out'}: is a folder" in err
    assert "search" not in err and "samples" not in capsys.readouterr().out  # nothing ran
    (tmp_path / "a-file").write_text("x")
    code = learner_main([*RUN, "--json", str(tmp_path / "r.json"), "--checkpoint", str(tmp_path / "a-file" / "c.ck")])
    assert code == 2 and "--checkpoint" in capsys.readouterr().err and not (tmp_path / "r.json").exists()


def _mount_tmpfs(where: Path, options: str) -> None:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root and mount to make a read-only or full file system")
    where.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True, text=True)
    if p.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {p.stderr.strip()}")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["read-only", "full"])
def test_a_read_only_or_full_file_system_is_refused_up_front(tmp_path, kind):
    mnt = tmp_path / kind
    _mount_tmpfs(mnt, "ro,size=1m" if kind == "read-only" else "size=256k")
    try:
        if kind == "full":
            with open(mnt / "filler", "wb") as f:
                try:
                    while True:
                        f.write(b"\0" * 65536)
                        f.flush()
                except OSError as e:
                    assert e.errno == errno.ENOSPC
        p = subprocess.run([sys.executable, "-m", "mfrl.learner", *RUN, "--json", str(mnt / "out.json")],
                           capture_output=True, text=True, timeout=120, env=marked_env(), cwd=REPO)
        assert p.returncode == 2, p.stderr
        why = "Read-only file system" if kind == "read-only" else "file system is full"
        assert f"--json {mnt / 'out.json'}" in p.stderr and why in p.stderr, p.stderr
        assert "Traceback" not in p.stderr and leftovers(mnt) == []
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


def test_a_result_that_cannot_be_written_at_the_end_goes_beside_the_checkpoint(tmp_path, monkeypatch, capsys):
    target = tmp_path / "results" / "out.json"
    ck = tmp_path / "ck" / "c.ck"
    real = output.write_atomic

    def full_disk(path, data):
        if Path(path) == target:  # the disk fills up while the campaign runs
            real(path, data[: len(data) // 2])  # (what a half-done write would leave: replaced below)
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, data)

    monkeypatch.setattr(output, "write_atomic", full_disk)
    code = learner_main([*RUN, "--json", str(target), "--checkpoint", str(ck)])
    err = capsys.readouterr().err
    fallback = ck.parent / f"out-{os.getpid()}.json"
    assert code == 2 and f"cannot write the result to {target} (No space left on device); saved it to {fallback}" in err
    result = json.loads(fallback.read_text())
    assert result["iterations"] == 20 and result["error"] is None
    assert leftovers(tmp_path / "results") == [] and leftovers(ck.parent) == []


def test_save_text_falls_back_to_the_temporary_folder_and_raises_when_nothing_takes_it(tmp_path, monkeypatch):
    blocked = tmp_path / "file"
    blocked.write_text("a file where a folder should be")
    monkeypatch.setattr(output.tempfile, "gettempdir", lambda: str(tmp_path / "tmp"))
    where, error = output.save_text("x", blocked / "out.json")
    assert where == tmp_path / "tmp" / f"out-{os.getpid()}.json" and where.read_text() == "x" and error is not None
    where, error = output.save_text("y", tmp_path / "ok.json", beside=blocked / "c.ck")
    assert (where, error) == (tmp_path / "ok.json", None)
    monkeypatch.setattr(output.tempfile, "gettempdir", lambda: str(blocked))
    with pytest.raises(OSError):
        output.save_text("z", blocked / "out.json", beside=blocked / "c.ck")


def test_a_write_that_fails_leaves_no_temporary_file(tmp_path, monkeypatch):
    def no_space(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(output.os, "fsync", no_space)
    with pytest.raises(OSError):
        output.write_atomic(tmp_path / "r.json", b"data")
    cfg = with_overrides(load_config(MF), iterations=12)
    result = run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(tmp_path / "c.ck", every=5))
    assert result.error_code == "config" and "cannot write the checkpoint" in result.error
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # neither a .tmp nor a half checkpoint


def _first_array_bytes(body: bytes) -> bytes:
    """The raw bytes of the first NumPy array of at least 64 bytes in a checkpoint's body."""
    def walk(v):
        if isinstance(v, dict):
            if "nd" in v and len(v) == 1 and len(v["nd"][3]) >= 64:
                return v["nd"][3]
            v = list(v.values())
        if isinstance(v, list):
            for x in v:
                found = walk(x)
                if found is not None:
                    return found
        return None

    found = walk(msgpack.unpackb(body, raw=False, strict_map_key=False))
    assert found is not None
    return found


def test_a_checkpoint_with_a_flipped_bit_in_its_array_bytes_is_refused(tmp_path):
    cfg = with_overrides(load_config(MF), iterations=30)
    path = tmp_path / "c.ck"
    run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(path, every=10))
    raw = bytearray(path.read_bytes())
    array = _first_array_bytes(msgpack.unpackb(bytes(raw), strict_map_key=False)["body"])
    at = raw.find(array) + len(array) // 2
    raw[at] ^= 0x01  # one bit inside the raw bytes of an array: still valid msgpack, still a float
    path.write_bytes(bytes(raw))
    with pytest.raises(checkpoint.CheckpointError, match="damaged: its content does not match its SHA-256"):
        run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(path, resume=True))
    raw[at] ^= 0x01
    path.write_bytes(bytes(raw))
    resumed = run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(path, resume=True))
    assert resumed.error is None and resumed.iterations == 30


KILL_IN_WRITE = r"""
import os, signal, sys, time
from mfrl.learner import checkpoint, output
from mfrl.learner.campaign.build import build_simulators, initial_state, make_learner
from mfrl.learner.campaign.config import load_config, with_overrides

cfg = with_overrides(load_config(sys.argv[1]), iterations=40)
sims = build_simulators(cfg)
learner = make_learner(cfg, sims)
learner.search(initial_state(cfg, sims), 40)
real_fsync = os.fsync

def fsync_then_hang(fd):
    if os.fstat(fd).st_size > 0 and not os.path.isdir(f"/proc/self/fd/{fd}"):
        print("in the write", flush=True)
        time.sleep(60)  # killed here: the new bytes are written, not yet renamed into place
    real_fsync(fd)

output.os.fsync = fsync_then_hang
checkpoint.save(sys.argv[2], learner, cfg.to_dict(), extra={"iteration": 40, "final": True})
"""


def test_a_process_killed_inside_the_checkpoint_write_leaves_the_previous_checkpoint_whole(tmp_path):
    cfg = with_overrides(load_config(MF), iterations=20)
    path = tmp_path / "c.ck"
    run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(path, every=10))
    before = path.read_bytes()
    proc = subprocess.Popen([sys.executable, "-c", KILL_IN_WRITE, str(MF), str(path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=marked_env(), cwd=REPO)
    try:
        line = proc.stdout.readline()
        assert line == "in the write\n", proc.stderr.read()
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    assert path.read_bytes() == before  # the previous checkpoint, whole and untouched
    assert checkpoint.read(path, cfg.to_dict())["extra"]["iteration"] == 20
    assert (tmp_path / ".c.ck.tmp").exists()  # the killed write's bytes went to the temporary file
    run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(path, every=10))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.ck"]  # the next write replaced it


def test_a_study_database_that_cannot_be_written_is_refused_before_any_trial(tmp_path, capsys):
    (tmp_path / "db-folder").mkdir()
    code = learner_main(["experiment", str(REPO / "examples" / "paper-study.toml"), "--db", str(tmp_path / "db-folder"),
                         "--trials", "1", "--quiet"])
    assert code == 2 and f"--db {tmp_path / 'db-folder'}: is a folder" in capsys.readouterr().err


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_the_output_helpers_at_their_edges(tmp_path, monkeypatch):
    """Each rule of check_writable, write_atomic and save_text alone (the mutation run's survivors)."""
    before = open_fds()
    output.check_writable(str(tmp_path / "as-a-str.json"), "--json")  # a str path, like a Path
    output.write_atomic(str(tmp_path / "new" / "folder" / "r.json"), b"whole")
    assert (tmp_path / "new" / "folder" / "r.json").read_bytes() == b"whole" and open_fds() == before  # no fd left
    (tmp_path / "a-dir").mkdir()
    with pytest.raises(IsADirectoryError):
        output.write_atomic(tmp_path / "a-dir", b"x")  # the rename fails: raised, the temporary file gone
    assert leftovers(tmp_path) == []

    def refuse(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    with monkeypatch.context() as m:
        m.setattr(output.tempfile, "mkstemp", refuse)
        with pytest.raises(ConfigError, match=r"--json .*: cannot write there \(Read-only file system\)"):
            output.check_writable(tmp_path / "r.json", "--json")

    class Free:
        f_frsize = 4096

        def __init__(self, free: int) -> None:
            self.f_bavail = free // 4096

    for free, ok in ((output.MIN_FREE_BYTES, True), (output.MIN_FREE_BYTES - 4096, False), (2**20, True)):
        monkeypatch.setattr(output.os, "statvfs", lambda _, free=free: Free(free))
        if ok:
            output.check_writable(tmp_path / "r.json", "--json")
        else:
            with pytest.raises(ConfigError, match=r"the file system is full \(1044480 bytes free\)"):
                output.check_writable(tmp_path / "r.json", "--json")
    monkeypatch.undo()
    blocked = tmp_path / "file"
    blocked.write_text("a file where a folder should be")
    monkeypatch.setattr(output.tempfile, "gettempdir", lambda: str(tmp_path / "tmp"))
    where, error = output.save_text("z", blocked / "out.json", beside=blocked / "c.ck")  # beside fails too: the temp
    assert where == tmp_path / "tmp" / f"out-{os.getpid()}.json" and error is not None
