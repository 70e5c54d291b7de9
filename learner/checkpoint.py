"""Checkpoints of a learner: its whole state as plain data, written atomically; no pickle.

What is saved is everything the learner object holds - knowledge (counts, outcomes, reward
sums, the shaping term, the state index), the Q tables that warm-start the next plan, the
switching state, seed-stream positions, plausibility draws, the search's progress (failures,
log, counters) - found by walking the object (so state a learner component adds later is
saved too), minus what the configuration rebuilds: simulators, settings, rho. Those are
"kept": on restore they come from a learner freshly built from the same config.

The file is msgpack. Every value is either plain (nil, bool, int64, float, str, bin) or a
one-key map naming its kind - ``list``, ``tuple``, ``map`` (any keys, order kept), ``set``,
``nd`` (a NumPy array: dtype, shape, raw bytes), ``np`` (a NumPy scalar), ``int`` (beyond
64 bits, as text), ``rng`` (a NumPy bit generator's state), ``obj`` (an object of a class of
``mfrl.learner``, by name: nothing else can be instantiated), ``ref`` (a value seen before:
shared objects stay shared), ``keep``. Restoring is exact: the same bytes of every float, the
same order of every dict, so a resumed search continues bit for bit.

A checkpoint is versioned (``FORMAT``, ``VERSION``), carries the SHA-256 of its body and
records the config it belongs to; ``read`` refuses another version, a damaged file, or a
config that differs (except where the result goes).
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib
import json
import types
from pathlib import Path
from typing import Any

import msgpack
import msgspec
import numpy as np

from mfrl.learner.output import write_atomic
from mfrl.protocol.errors import ConfigError

FORMAT = "mfrl-falsify learner checkpoint"
VERSION = 4  # 2: the body's SHA-256 beside it; 3: the move-up and repeat-penalty state (issue 17);
# 4: what a concurrent search's round leaves to the next (issue 21)
_INT64 = (-(2**63), 2**63 - 1)
_ALLOWED_PREFIX = "mfrl.learner."


class CheckpointError(ConfigError):
    """A checkpoint that cannot be read, is of another version, or belongs to another config."""

    def __init__(self, message: str) -> None:
        super().__init__(message, key="--checkpoint")


def _is_kept(value: Any) -> bool:
    """What a checkpoint does not hold but the config rebuilds: functions (rho), settings structs,
    and every object that is not a learner component (simulators and their wrappers)."""
    if isinstance(value, (type, types.FunctionType, types.BuiltinFunctionType, types.MethodType, functools.partial,
                          msgspec.Struct)):
        return True
    return not (type(value).__module__ or "").startswith(_ALLOWED_PREFIX)


class _Encoder:
    def __init__(self) -> None:
        self.memo: dict[int, int] = {}
        self.alive: list[Any] = []  # keeps encoded objects alive, so ids are not reused

    def _seen(self, value: Any) -> dict | None:
        n = self.memo.get(id(value))
        return None if n is None else {"ref": n}

    def _register(self, value: Any) -> int:
        n = self.memo[id(value)] = len(self.memo)
        self.alive.append(value)
        return n

    def encode(self, v: Any) -> Any:
        t = type(v)
        if v is None or t is bool or t is float or t is str or t is bytes:
            return v
        if t is int:
            return v if _INT64[0] <= v <= _INT64[1] else {"int": str(v)}
        if t is tuple:
            return {"tuple": [self.encode(x) for x in v]}
        ref = self._seen(v)
        if ref is not None:
            return ref
        if t is list:
            n = self._register(v)
            return {"list": [n, [self.encode(x) for x in v]]}
        if t is dict:
            n = self._register(v)
            return {"map": [n, [[self.encode(k), self.encode(x)] for k, x in v.items()]]}
        if t in (set, frozenset):
            return {"set": [t is frozenset, [self.encode(x) for x in v]]}
        if isinstance(v, np.ndarray):
            if v.dtype.hasobject:
                raise CheckpointError("cannot checkpoint an array of Python objects")
            n = self._register(v)
            return {"nd": [n, v.dtype.str, list(v.shape), np.ascontiguousarray(v).tobytes()]}
        if isinstance(v, np.generic):
            return {"np": [v.dtype.str, v.tobytes()]}
        if isinstance(v, np.random.Generator):
            n = self._register(v)
            bg = v.bit_generator
            return {"rng": [n, type(bg).__name__, self.encode(bg.state)]}
        if _is_kept(v):
            return {"keep": None}
        module = t.__module__ or ""
        if not module.startswith(_ALLOWED_PREFIX):
            raise CheckpointError(f"cannot checkpoint a {t.__qualname__} ({module}): not plain data")
        n = self._register(v)
        state = v.__dict__ if hasattr(v, "__dict__") else {f.name: getattr(v, f.name) for f in dataclasses.fields(v)}
        return {"obj": [n, f"{module}:{t.__qualname__}", [[k, self.encode(x)] for k, x in state.items()]]}


class _Decoder:
    def __init__(self) -> None:
        self.memo: dict[int, Any] = {}

    def decode(self, p: Any, template: Any = None) -> Any:
        if not isinstance(p, dict):
            return p
        ((kind, body),) = p.items()
        if kind == "int":
            return int(body)
        if kind == "tuple":
            return tuple(self.decode(x) for x in body)
        if kind == "ref":
            return self.memo[body]
        if kind == "keep":
            if template is None:
                raise CheckpointError("the checkpoint keeps a value (a simulator, rho, settings) that the "
                                      "freshly built learner does not have")
            return template
        if kind == "list":
            n, items = body
            out: list = []
            self.memo[n] = out
            tpl = template if isinstance(template, list) else []
            out.extend(self.decode(x, tpl[i] if i < len(tpl) else None) for i, x in enumerate(items))
            return out
        if kind == "map":
            n, items = body
            d: dict = {}
            self.memo[n] = d
            tpl = template if isinstance(template, dict) else {}
            for k, x in items:
                key = self.decode(k)
                d[key] = self.decode(x, tpl.get(key) if _hashable(key) else None)
            return d
        if kind == "set":
            frozen, items = body
            values = [self.decode(x) for x in items]
            return frozenset(values) if frozen else set(values)
        if kind == "nd":
            n, dtype, shape, data = body
            a = np.frombuffer(data, dtype=np.dtype(dtype)).reshape(shape).copy()
            self.memo[n] = a
            return a
        if kind == "np":
            dtype, data = body
            return np.frombuffer(data, dtype=np.dtype(dtype))[0]
        if kind == "rng":
            n, name, state = body
            bit_generator = getattr(np.random, name, None)
            if not (isinstance(bit_generator, type) and issubclass(bit_generator, np.random.BitGenerator)):
                raise CheckpointError(f"unknown bit generator {name!r}")
            bg = bit_generator()
            bg.state = self.decode(state)
            rng = self.memo[n] = np.random.Generator(bg)
            return rng
        if kind == "obj":
            n, name, attrs = body
            cls = _allowed_class(name)
            obj = template if type(template) is cls else cls.__new__(cls)
            self.memo[n] = obj
            for k, x in attrs:
                object.__setattr__(obj, k, self.decode(x, getattr(template, k, None) if template is not None else None))
            return obj
        raise CheckpointError(f"unknown value kind {kind!r} in the checkpoint")


def _hashable(key: Any) -> bool:
    try:
        hash(key)
    except TypeError:
        return False
    return True


def _allowed_class(name: str) -> type:
    """A class of mfrl.learner named in a checkpoint; nothing else may be built from one."""
    module_name, _, qualname = name.partition(":")
    if not module_name.startswith(_ALLOWED_PREFIX) or not qualname or "<" in qualname:
        raise CheckpointError(f"the checkpoint names the class {name!r}, which is not one of mfrl.learner")
    obj: Any = importlib.import_module(module_name)
    for part in qualname.split("."):
        obj = getattr(obj, part, None)
    if not isinstance(obj, type):
        raise CheckpointError(f"the checkpoint names {name!r}, which is not a class of this version")
    return obj


def to_plain(obj: Any) -> Any:
    """``obj`` (a learner, or any of its components) as plain data (see the module docstring)."""
    return _Encoder().encode(obj)


def from_plain(plain: Any, template: Any = None) -> Any:
    """The value ``to_plain`` made; ``template`` (the same kind of object, freshly built) supplies
    what was kept, and is updated in place where the classes match."""
    return _Decoder().decode(plain, template)


# -- the file ------------------------------------------------------------------------------

def config_key(config: dict[str, Any]) -> dict[str, Any]:
    """The part of a campaign config a checkpoint must match (where results go may differ)."""
    return {k: v for k, v in config.items() if k != "output"}


def config_hash(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config_key(config), sort_keys=True).encode()).hexdigest()


def save(path: str | Path, learner: Any, config: dict[str, Any], extra: dict[str, Any] | None = None) -> None:
    """Write ``learner``'s state atomically: a temporary file, fsync, rename (then fsync the folder).

    Killed at any moment, ``path`` holds either the previous checkpoint or this one, whole; a
    write that fails leaves no temporary file. The body carries its SHA-256, so a file damaged
    later (a flipped bit anywhere, the raw array bytes included) is refused, never loaded.
    """
    path = Path(path)
    body = msgpack.packb({"config_hash": config_hash(config), "config": json.dumps(config_key(config), sort_keys=True),
                          "extra": extra or {}, "learner": to_plain(learner)}, use_bin_type=True)
    data = msgpack.packb({"format": FORMAT, "version": VERSION, "sha256": hashlib.sha256(body).hexdigest(),
                          "body": body}, use_bin_type=True)
    try:
        write_atomic(path, data)
    except OSError as e:
        raise CheckpointError(f"cannot write the checkpoint {str(path)!r}: {e}") from e


def read(path: str | Path, config: dict[str, Any]) -> dict[str, Any]:
    """The checkpoint at ``path``, checked: our format and version, its checksum, the same config."""
    try:
        raw = Path(path).read_bytes()
        doc = msgpack.unpackb(raw, raw=False, strict_map_key=False)
    except OSError as e:
        raise CheckpointError(f"cannot read the checkpoint {str(path)!r}: {e}") from None
    except Exception as e:  # noqa: BLE001 - msgpack raises several types for bad bytes
        raise CheckpointError(f"{path} is not a checkpoint (not msgpack: {e})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a mfrl-falsify learner checkpoint")
    if doc.get("version") != VERSION:
        raise CheckpointError(f"{path} is a checkpoint of format version {doc.get('version')!r}; this "
                              f"version of mfrl-falsify reads version {VERSION} only")
    body = doc.get("body")
    if not isinstance(body, bytes) or hashlib.sha256(body).hexdigest() != doc.get("sha256"):
        raise CheckpointError(f"{path} is damaged: its content does not match its SHA-256 checksum; "
                              "start afresh without --resume (or from a copy)")
    doc = msgpack.unpackb(body, raw=False, strict_map_key=False)
    if doc.get("config_hash") != config_hash(config):
        theirs = json.loads(doc.get("config") or "{}")
        ours = config_key(config)
        keys = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
        raise CheckpointError(f"{path} belongs to another config (differing keys: {', '.join(keys) or '?'}); "
                              "resume with the config it was written for, or start afresh without --resume")
    return doc


def restore(path: str | Path, learner: Any, config: dict[str, Any]) -> dict[str, Any]:
    """Load the checkpoint at ``path`` into ``learner`` (freshly built from ``config``); return its extra."""
    doc = read(path, config)
    restored = from_plain(doc["learner"], learner)
    if restored is not learner:
        raise CheckpointError(f"{path} holds a {type(restored).__name__}, not a {type(learner).__name__}")
    return doc.get("extra") or {}
