"""learner/checkpoint.py's plain-data encoding and its file, rule by rule (the mutation run's survivors)."""
from __future__ import annotations

import msgpack
import numpy as np
import pytest

from mfrl.learner import checkpoint as ck
from mfrl.learner.campaign.build import CheckpointPlan, build_simulators, initial_state, make_learner, run_campaign
from mfrl.learner.campaign.config import load_config, with_overrides
from procs import REPO

MF = REPO / "examples" / "gridworld-mf.toml"


def back(value, template=None):
    return ck.from_plain(msgpack.unpackb(msgpack.packb(ck.to_plain(value), use_bin_type=True), raw=False,
                                         strict_map_key=False), template)


def test_ints_beyond_64_bits_travel_as_text_and_those_within_as_ints():
    for v in (2**63 - 1, -(2**63), 0, 1, -1):
        assert ck.to_plain(v) == v and back(v) == v
    for v in (2**63, -(2**63) - 1, 10**30):
        assert ck.to_plain(v) == {"int": str(v)} and back(v) == v


def test_shared_values_stay_shared_and_every_kind_round_trips():
    d, a, lst = {"k": 1}, np.arange(6.0).reshape(2, 3), [1, 2]
    out = back([d, d, a, a, lst, lst, np.int32(7), np.float64(0.1), (1, "x"), {3, 4}, frozenset({5})])
    assert out[0] is out[1] and out[2] is out[3] and out[4] is out[5]
    assert out[0] == d and np.array_equal(out[2], a) and out[2].dtype == a.dtype
    assert type(out[6]) is np.int32 and out[6] == 7 and type(out[7]) is np.float64 and out[7] == 0.1
    assert out[8] == (1, "x") and out[9] == {3, 4} and out[10] == frozenset({5})
    gens = [np.random.default_rng(k) for k in range(6)]
    for g in gens[::2]:
        g.random(3)
    copies = back(gens)  # (each bit generator's state is a fresh dict: kept alive while encoding)
    assert [c.random() for c in copies] == [g.random() for g in gens]


def test_what_cannot_be_read_is_a_checkpoint_error_naming_it():
    assert ck.CheckpointError("x").key == "--checkpoint"
    with pytest.raises(ck.CheckpointError, match="keeps a value"):
        ck.from_plain({"keep": None})
    with pytest.raises(ck.CheckpointError, match="unknown bit generator 'NotAGenerator'"):
        ck.from_plain({"rng": [0, "NotAGenerator", {}]})
    with pytest.raises(ck.CheckpointError, match="unknown bit generator 'Generator'"):
        ck.from_plain({"rng": [0, "Generator", {}]})  # a class of numpy.random, but not a bit generator
    with pytest.raises(ck.CheckpointError, match="unknown value kind 'pickle'"):
        ck.from_plain({"pickle": b""})
    with pytest.raises(ck.CheckpointError, match="not a class of this version"):
        ck.from_plain({"obj": [0, "mfrl.learner.knowledge:NoSuchClass", []]})
    with pytest.raises(ck.CheckpointError, match="not one of mfrl.learner"):
        ck.from_plain({"obj": [0, "os:system", []]})
    with pytest.raises(ck.CheckpointError, match="array of Python objects"):
        ck.to_plain(np.array([object()]))
    assert ck._hashable((1, 2)) is True and ck._hashable([1]) is False


def test_the_file_its_version_and_its_refusals(tmp_path):
    cfg = with_overrides(load_config(MF), iterations=10)
    path = tmp_path / "c.ck"
    run_campaign(cfg, build_simulators(cfg), checkpoint=CheckpointPlan(path, every=5))
    doc = msgpack.unpackb(path.read_bytes(), strict_map_key=False)
    assert doc["format"] == ck.FORMAT and doc["version"] == 4 == ck.VERSION  # the documented format version
    assert ck.config_hash({"a": 1, "b": 2}) == ck.config_hash({"b": 2, "a": 1})
    with pytest.raises(ck.CheckpointError, match="cannot read the checkpoint"):
        ck.read(tmp_path / "missing.ck", cfg.to_dict())
    for not_ours in (msgpack.packb([1, 2]), msgpack.packb({"format": "something else", "version": 2})):
        (tmp_path / "x.ck").write_bytes(not_ours)
        with pytest.raises(ck.CheckpointError, match="is not a mfrl-falsify learner checkpoint"):
            ck.read(tmp_path / "x.ck", cfg.to_dict())
    other = with_overrides(cfg, seed=5)
    with pytest.raises(ck.CheckpointError, match=r"another config \(differing keys: seed\)"):
        ck.read(path, other.to_dict())
    sims = build_simulators(cfg)
    learner = make_learner(cfg, sims)
    extra = ck.restore(str(path), learner, cfg.to_dict())
    assert extra == {"iteration": 10, "final": True} and learner.progress.iteration == 10
    ck.save(str(tmp_path / "str.ck"), learner, cfg.to_dict())  # a str path, like a Path
    assert ck.restore(tmp_path / "str.ck", make_learner(cfg, build_simulators(cfg)), cfg.to_dict()) == {}
    assert initial_state(cfg, sims) is not None


def test_a_checkpoint_of_another_kind_of_object_is_refused_by_restore(tmp_path):
    """A file of our format and config whose body is not a learner (here its seed stream, a
    class of mfrl.learner) is refused by name, and the learner is not handed back as restored."""
    cfg = with_overrides(load_config(MF), iterations=10)
    learner = make_learner(cfg, build_simulators(cfg))
    ck.save(tmp_path / "part.ck", learner.search_seeds, cfg.to_dict(), extra={"iteration": 3})
    assert type(ck.read(tmp_path / "part.ck", cfg.to_dict())["learner"]) is dict  # it reads as a checkpoint
    with pytest.raises(ck.CheckpointError, match=r"part\.ck holds a SeedStream, not a MFRLFalsify"):
        ck.restore(tmp_path / "part.ck", make_learner(cfg, build_simulators(cfg)), cfg.to_dict())
