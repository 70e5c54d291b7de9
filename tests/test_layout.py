"""The folders are the architecture: who may import whom, and every module says what it is."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"protocol": "mfrl.protocol", "services": "mfrl.services", "learner": "mfrl.learner"}

# package of a module -> mfrl packages it must not import (prefix match)
FORBIDDEN = {
    "mfrl.protocol": ("mfrl.services", "mfrl.learner"),
    "mfrl.services": ("mfrl.learner",),
    # the paper's algorithm knows nothing of campaigns, studies or concrete simulators
    "mfrl.learner": ("mfrl.learner.campaign", "mfrl.learner.study", "mfrl.services"),
}


def modules() -> list[tuple[str, Path]]:
    out = []
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out.append((".".join([package, *parts]), path))
    return out


def imported(tree: ast.AST, module: str) -> set[str]:
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = module.split(".")[: -node.level] if not module.endswith("__init__") else module.split(".")
                names.add(".".join([*base, node.module or ""]).rstrip("."))
            elif node.module:
                names.add(node.module)
    return names


def home(module: str) -> str:
    """The layer a module belongs to (mfrl.learner.campaign.* is its own layer, and so is study)."""
    for layer in ("mfrl.learner.campaign", "mfrl.learner.study", "mfrl.learner", "mfrl.services", "mfrl.protocol"):
        if module == layer or module.startswith(layer + "."):
            return layer
    raise AssertionError(module)


def test_every_package_folder_is_found():
    found = {m for m, _ in modules()}
    assert {"mfrl.protocol.server", "mfrl.protocol.client", "mfrl.learner.mfrl", "mfrl.learner.campaign.cli",
            "mfrl.learner.study.runner", "mfrl.services.gridworld"} <= found


@pytest.mark.parametrize("module,path", modules(), ids=[m for m, _ in modules()])
def test_imports_follow_the_layers(module, path):
    # ``python -m mfrl.learner`` is the command's entry point: it starts the campaign CLI
    forbidden = () if module.endswith(".__main__") else FORBIDDEN.get(home(module), ())
    bad = sorted(name for name in imported(ast.parse(path.read_text()), module)
                 if any(name == f or name.startswith(f + ".") for f in forbidden))
    assert not bad, f"{module} imports {bad}; {home(module)} may not import {forbidden}"


@pytest.mark.parametrize("module,path", modules(), ids=[m for m, _ in modules()])
def test_every_module_starts_with_a_docstring(module, path):
    doc = ast.get_docstring(ast.parse(path.read_text()))
    assert doc and doc.strip().splitlines()[0].strip(), f"{path.relative_to(ROOT)} has no docstring line"


def test_the_rule_catches_a_violation():
    tree = ast.parse("from mfrl.learner.mfrl import MFRLFalsify\nimport mfrl.services.gridworld\n")
    assert imported(tree, "mfrl.protocol.x") == {"mfrl.learner.mfrl", "mfrl.services.gridworld"}
