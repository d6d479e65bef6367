"""The import graph of the package, read from the source (ast), never imported: no import circle,
no private name used across modules, the kernels free of torch, no Warp configuration at import,
and the layers of docs/architecture.md (a module imports only its own layer or lower ones).

Every import counts, at module level or inside a function; only ``if TYPE_CHECKING:`` blocks
(imports for type annotations) are left out.
"""

import ast
import importlib.util
import re
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "dhagrasp_warp"

# docs/architecture.md, lowest layer first; a module belongs to the longest prefix that names it.
LAYERS = {
    "kernels": ["dhagrasp_warp.kernels", "dhagrasp_warp.pose", "dhagrasp_warp.pool"],
    "torch wrappers": ["dhagrasp_warp.rotation", "dhagrasp_warp.mjcf", "dhagrasp_warp._hand_assets",
                       "dhagrasp_warp.hand", "dhagrasp_warp.collision", "dhagrasp_warp.energies",
                       "dhagrasp_warp.dual_hands", "dhagrasp_warp.contact", "dhagrasp_warp.mirror",
                       "dhagrasp_warp.metrics", "dhagrasp_warp.squeeze", "dhagrasp_warp.dense_points",
                       "dhagrasp_warp.kinematics", "dhagrasp_warp.balance", "dhagrasp_warp.warp_torch"],
    "energy terms": ["dhagrasp_warp.terms", "dhagrasp_warp.seed_energy"],
    "store and runner": ["dhagrasp_warp.store", "dhagrasp_warp.objects", "dhagrasp_warp.demo",
                         "dhagrasp_warp.resume", "dhagrasp_warp.splits", "dhagrasp_warp.dataset",
                         "dhagrasp_warp.runner", "dhagrasp_warp.distributed", "dhagrasp_warp.cli"],
    "pipelines": ["dhagrasp_warp.symopt", "dhagrasp_warp.seed", "dhagrasp_warp.seed_search",
                  "dhagrasp_warp.labels", "dhagrasp_warp.text2dir", "dhagrasp_warp.dir2grasp",
                  "dhagrasp_warp.generate", "dhagrasp_warp.sim", "dhagrasp_warp.scenes", "dhagrasp_warp.render",
                  "dhagrasp_warp.view", "dhagrasp_warp.interop", "dhagrasp_warp.evaluate"],
    "commands": ["dhagrasp_warp.validate"],  # and every package's __main__, and the package itself (its API)
}
FOUNDATION = ("kernels", "torch wrappers")  # all that dhagrasp_warp.store may import besides itself and objects


def packages() -> list[str]:
    """The packages pyproject.toml installs."""
    text = (ROOT / "pyproject.toml").read_text()
    return re.findall(r'"([\w.]+)"', re.search(r"^packages\s*=\s*\[(.*?)\]", text, re.M | re.S).group(1))


@cache
def modules() -> dict[str, Path]:
    """Every module of the package -> its file (the sub-packages mapped to their own folders)."""
    found = {}
    for pkg in packages():
        (folder,) = importlib.util.find_spec(pkg).submodule_search_locations  # imports the parent package only
        for f in Path(folder).glob("*.py"):
            found[pkg if f.stem == "__init__" else f"{pkg}.{f.stem}"] = f
    return found


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return skip


def imports(name: str, source: str, is_package: bool, known) -> list[tuple[str, str | None]]:
    """(module imported, name taken from it or None) for every project import in ``source``, the
    module ``name``; ``from X import y`` counts as importing X.y where that is a module in ``known``."""
    tree = ast.parse(source)
    skip = _type_checking_nodes(tree)
    here = name.split(".") if is_package else name.split(".")[:-1]
    out = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names if a.name.split(".")[0] == PACKAGE]
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(here[: len(here) - node.level + 1] + [node.module or ""]).strip(".") if node.level \
                else node.module
            if base.split(".")[0] != PACKAGE:
                continue
            for a in node.names:
                out.append((f"{base}.{a.name}", None) if f"{base}.{a.name}" in known else (base, a.name))
    return out


@cache
def graph() -> dict[str, list[tuple[str, str | None]]]:
    mods = modules()
    return {m: imports(m, f.read_text(), f.stem == "__init__", mods) for m, f in mods.items()}


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``edges`` (module -> modules it imports) as [a, b, ..., a], or None."""
    state, path = {}, []

    def visit(m):
        state[m] = "open"
        path.append(m)
        for n in sorted(edges.get(m, ())):
            if state.get(n) == "open":
                return path[path.index(n):] + [n]
            if n not in state and (found := visit(n)):
                return found
        state[m] = "done"
        path.pop()
        return None

    for m in sorted(edges):
        if m not in state and (found := visit(m)):
            return found
    return None


def layer(module: str) -> str | None:
    if module == PACKAGE or module.endswith(".__main__"):
        return "commands"
    best = max(((p, name) for name, ps in LAYERS.items() for p in ps if module == p or module.startswith(p + ".")),
               key=lambda t: len(t[0]), default=(None, None))
    return best[1]


def test_the_checker_reads_relative_and_type_only_imports():
    source = ("from __future__ import annotations\nfrom typing import TYPE_CHECKING\nfrom ..store import reader\n"
              "from .scene import SimSettings as S, _private\nif TYPE_CHECKING:\n    from ..seed import SeedConfig\n"
              "def f():\n    import dhagrasp_warp.hand\n")
    got = imports("dhagrasp_warp.sim.validate", source, False, {"dhagrasp_warp.store.reader"})
    assert sorted(got, key=str) == sorted([("dhagrasp_warp.store.reader", None), ("dhagrasp_warp.sim.scene", "SimSettings"),
                                           ("dhagrasp_warp.sim.scene", "_private"), ("dhagrasp_warp.hand", None)], key=str)
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_every_mapped_package_is_read():
    mods = modules()
    for m in ("dhagrasp_warp.kernels.mesh_sdf", "dhagrasp_warp.sim.validate", "dhagrasp_warp.scenes.stage",
              "dhagrasp_warp.store.reader", "dhagrasp_warp.symopt.core", "dhagrasp_warp.validate"):
        assert m in mods, m


def test_no_import_circle():
    edges = {m: {target for target, _ in imps if target in graph()} for m, imps in graph().items()}
    assert find_cycle(edges) is None, " -> ".join(find_cycle(edges))


def test_no_module_imports_another_modules_private_name():
    private = [(m, f"{target}.{name}") for m, imps in graph().items() for target, name in imps
               if name and name.startswith("_") and not name.startswith("__")]
    assert private == []


def test_kernels_import_no_torch():
    for m, f in modules().items():
        if m.startswith("dhagrasp_warp.kernels"):
            tree = ast.parse(f.read_text())
            names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
            names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and not n.level]
            assert not [n for n in names if n.split(".")[0] == "torch"], m


def _sets_warp_config(node: ast.AST) -> bool:
    targets = node.targets if isinstance(node, ast.Assign) else [node.target] \
        if isinstance(node, (ast.AugAssign, ast.AnnAssign)) else []
    if isinstance(node, ast.Call) and ast.unparse(node.func) == "setattr" and node.args:
        targets = [node.args[0]]
    return any(re.match(r"(wp|warp)\.config\b", ast.unparse(t)) for t in targets)


def test_no_warp_configuration_at_import():
    def at_import(node):  # statements that run when the module is imported (not inside a function)
        for child in ast.iter_child_nodes(node):
            if not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                yield child
                yield from at_import(child)

    for m, f in modules().items():
        bad = [n.lineno for n in at_import(ast.parse(f.read_text())) if _sets_warp_config(n)]
        assert not bad, f"{f.relative_to(ROOT)}:{bad[0]}: sets wp.config at import; only a command's start may"


def test_imports_follow_the_layers_of_docs_architecture():
    order = list(LAYERS)
    unplaced = sorted(m for m in modules() if layer(m) is None)
    assert not unplaced, f"modules without a layer (add them to docs/architecture.md and LAYERS): {unplaced}"
    upward = []
    for m, imps in graph().items():
        for target, _ in imps:
            if target in modules() and order.index(layer(target)) > order.index(layer(m)):
                upward.append(f"{m} ({layer(m)}) imports {target} ({layer(target)})")
    assert upward == []


@pytest.mark.parametrize("scope, allowed", [
    ("dhagrasp_warp.store", lambda t: t.startswith("dhagrasp_warp.store") or t == "dhagrasp_warp.objects"
     or layer(t) in FOUNDATION),
    ("dhagrasp_warp.distributed", lambda t: False),  # generic Ray plumbing: no pipeline, no store
    ("dhagrasp_warp.kernels", lambda t: t.startswith("dhagrasp_warp.kernels")),
])
def test_what_the_store_distributed_and_kernels_may_import(scope, allowed):
    bad = [(m, t) for m, imps in graph().items() if m == scope or m.startswith(scope + ".")
           for t, _ in imps if t in modules() and not allowed(t)]
    assert bad == []
