"""The import layers of the project, read from the source with ``ast`` (every import: module
level, inside functions and under ``if TYPE_CHECKING``).

Layers, lowest first: the core ``affordance`` (imports no domain); the domain root
(``domains/hooks/{config,errors,figures,threads}.py``); then ``sim`` < ``grasping`` < ``rl`` <
``experiments`` < ``benchmarks`` < ``cli``. A module may import its own layer and those below it, never above;
and no set of project modules imports each other in a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOMAIN_LAYERS = ("sim", "grasping", "rl", "experiments", "benchmarks", "cli")
PACKAGE_ROOTS = ("affordance", "domains", "domains.hooks")
"""Package ``__init__`` modules that only name their subpackages; edges to them are ignored."""


def _modules(root: Path) -> dict[str, Path]:
    out: dict[str, Path] = {}
    for top in ("affordance", "domains"):
        for path in sorted((root / top).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _targets(module: str, path: Path, node: ast.Import | ast.ImportFrom) -> list[str]:
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if node.level:
        package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
        base = package[: len(package) - (node.level - 1)]
        target = ".".join([*base, node.module] if node.module else base)
    else:
        target = node.module or ""
    # ``from pkg import name`` imports pkg, and pkg.name where name is a module
    return [target] + [f"{target}.{alias.name}" for alias in node.names]


def import_graph(root: Path) -> dict[str, set[str]]:
    """``module -> project modules it imports`` (the nearest enclosing project module)."""
    mods = _modules(root)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for module, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if not isinstance(node, ast.Import | ast.ImportFrom):
                continue
            for target in _targets(module, path, node):
                while target and target not in mods:
                    target = target.rpartition(".")[0]
                if (target and target != module and not module.startswith(target + ".")
                        and target not in PACKAGE_ROOTS):
                    graph[module].add(target)
    return graph


def layer(module: str) -> int | None:
    """-2 for the core, -1 for the domain root, 0.. for the domain's subpackages."""
    parts = module.split(".")
    if parts[0] == "affordance":
        return -2
    if parts[:2] != ["domains", "hooks"] or len(parts) < 3:
        return None
    return DOMAIN_LAYERS.index(parts[2]) if parts[2] in DOMAIN_LAYERS else -1


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for module, targets in graph.items():
        for target in targets:
            a, b = layer(module), layer(target)
            if a is not None and b is not None and b > a:
                bad.append(f"{module} -> {target}")
    return sorted(bad)


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    cycles.append(sorted(comp))
    return cycles


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph(ROOT)


def test_no_upward_imports(graph: dict[str, set[str]]) -> None:
    assert upward_imports(graph) == []


def test_no_import_cycles(graph: dict[str, set[str]]) -> None:
    assert import_cycles(graph) == []


def test_checker_finds_upward_imports_and_cycles(tmp_path: Path) -> None:
    """The checker itself: a lazy upward import, a relative-import cycle and a TYPE_CHECKING
    import in a synthetic tree are all reported."""
    files = {  # scene -> camera -> gripper -> scene and scene -> rl.env -> camera
        "affordance/__init__.py": "",
        "affordance/a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                           "    from domains.hooks.errors import HookDomainError\n",
        "domains/__init__.py": "",
        "domains/hooks/__init__.py": "",
        "domains/hooks/errors.py": "",
        "domains/hooks/sim/__init__.py": "",
        "domains/hooks/sim/scene.py": "def f():\n    from domains.hooks.rl import env\n",
        "domains/hooks/sim/gripper.py": "from . import scene\n",
        "domains/hooks/sim/camera.py": "from .gripper import x\n",
        "domains/hooks/rl/__init__.py": "",
        "domains/hooks/rl/env.py": "from domains.hooks.sim import camera\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    (tmp_path / "domains/hooks/sim/scene.py").write_text(
        "from domains.hooks.sim.camera import y\ndef f():\n    from domains.hooks.rl import env\n")
    g = import_graph(tmp_path)
    assert upward_imports(g) == ["affordance.a -> domains.hooks.errors",
                                 "domains.hooks.sim.scene -> domains.hooks.rl",
                                 "domains.hooks.sim.scene -> domains.hooks.rl.env"]
    assert import_cycles(g) == [["domains.hooks.rl.env", "domains.hooks.sim.camera",
                                 "domains.hooks.sim.gripper", "domains.hooks.sim.scene"]]
