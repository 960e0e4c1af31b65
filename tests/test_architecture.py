"""The layers of docs/architecture.md, checked on the source: no import circle, and each package imports only
the layers below it (models -> motion -> envs -> actions -> training -> analysis; export beside motion on
models; bench and cli on top). Reads the files (``ast``), imports nothing."""

from __future__ import annotations

import ast
from collections import defaultdict
from functools import lru_cache
from pathlib import Path

import pytest

import mshuman

SRC = Path(mshuman.__file__).resolve().parent

# package -> the packages it may import (besides itself); "mshuman" is the root package (it registers the envs)
BASE = {"errors", "io", "paths", "settings", "cores"}
MAY_IMPORT = {
    "errors": set(), "io": {"errors"}, "paths": {"errors"}, "settings": {"errors"}, "cores": set(),
    "models": BASE,
    "motion": BASE | {"models"},
    "export": BASE | {"models"},
    "envs": BASE | {"models", "motion"},
    "actions": BASE | {"models", "motion", "envs"},
    "training": BASE | {"models", "motion", "envs", "actions", "mshuman"},
    "analysis": BASE | {"models", "motion", "envs", "actions", "training", "mshuman"},
    "bench": BASE | {"models", "motion", "envs", "actions", "training", "mshuman"},
    "cli": BASE | {"models", "motion", "envs", "actions", "training", "analysis", "export", "bench", "mshuman"},
    "__main__": {"cli"},
    "mshuman": {"envs"},
}


@lru_cache(maxsize=1)
def module_names() -> dict[str, Path]:
    out = {}
    for p in SRC.rglob("*.py"):
        parts = ("mshuman",) + p.relative_to(SRC).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


@lru_cache(maxsize=1)
def import_graph() -> dict[str, set[str]]:
    """Module -> the mshuman modules it imports (at any depth: function-level imports count too)."""
    mods = module_names()
    edges: dict[str, set[str]] = defaultdict(set)
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in mods]
                targets = subs if len(subs) == len(node.names) else [mod, *subs]
            else:
                continue
            edges[name] |= {t for t in targets if t in mods and t != name}
    return edges


def layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "mshuman"


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_the_checker_sees_circles_and_layer_breaks():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    edges = import_graph()
    assert "mshuman.envs.walk" in edges and "mshuman.models.loading" in edges["mshuman.envs.base"]
    assert layer("mshuman.training.runner") == "training" and layer("mshuman") == "mshuman"


def test_no_import_circle():
    assert cycles(import_graph()) == []


def test_every_package_has_a_layer():
    assert {layer(m) for m in module_names()} <= set(MAY_IMPORT)


@pytest.mark.parametrize("package", sorted(MAY_IMPORT))
def test_imports_follow_the_layers(package):
    wrong = sorted(f"{a} -> {b}" for a, bs in import_graph().items() if layer(a) == package
                   for b in bs if layer(b) != package and layer(b) not in MAY_IMPORT[package])
    assert wrong == [], f"{package} may import only {sorted(MAY_IMPORT[package])}"
