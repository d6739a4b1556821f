"""The package's layers import in one direction, and no module imports itself round a loop.

Every import counts, also those inside functions (they run too); imports under
``if TYPE_CHECKING:`` do not (they never run). The layer table is the README's
"Architecture" picture: a module may import its own layer and the layers below it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "v2p_envs"

# Layer of each top-level module / subpackage; the README's architecture section explains them.
LAYERS: dict[str, int] = {
    # 0 model: data contracts and the things they describe
    **dict.fromkeys(("paths", "io", "rotations", "objects", "task_spec", "tasks",
                     "bimanual_tasks", "bimanual", "human", "mano_io",
                     "_mjcf_mirror", "hands", "kinematics", "demo", "camera", "hand_geometry",
                     "hand_motion", "hand_mesh", "runs", "references", "arms", "arm_demo",
                     "arm_export"), 0),
    # 1 simulation and pictures of scenes
    **dict.fromkeys(("sim", "render", "render_demo"), 1),
    # 2 stages: demo -> demo
    **dict.fromkeys(("retarget", "retarget_solver", "squeeze", "refine", "perception",
                     "arm_retarget", "arm_feasibility"), 2),
    **dict.fromkeys(("pipeline", "arm_pipeline"), 3),  # the chains that build references
    "envs": 4,  # load references and run them
    "synth": 5,  # ground-truth synthesis: a user of the stages
    **dict.fromkeys(("cli", "cli_envs"), 6),
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST, package: str) -> set[str]:
    """Every v2p_envs module named by an import that runs (absolute names)."""
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("v2p_envs"):
                out.add(target)
                out.update(f"{target}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("v2p_envs"))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        targets = _imports(ast.parse(path.read_text()), package)
        # a name that is not a module (``from x import func``) is dropped; a package's own
        # ancestors are imported by Python anyway and are not edges
        graph[name] = {t for t in targets if t in files and t != name
                       and not name.startswith(t + ".")}
    return graph


def _unit(module: str) -> str:
    """``v2p_envs.refine.physical`` -> ``refine``; ``v2p_envs`` -> ``v2p_envs``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return found


GRAPH = _graph()


def test_every_module_has_a_layer():
    units = {_unit(m) for m in GRAPH} - {"v2p_envs"}
    assert units <= set(LAYERS), f"add to LAYERS (and the README): {sorted(units - set(LAYERS))}"


def test_no_import_goes_up_a_layer():
    up = [f"{src} -> {dst}" for src, dsts in GRAPH.items() if src != "v2p_envs"
          for dst in dsts if _unit(dst) != "v2p_envs"
          and LAYERS[_unit(dst)] > LAYERS[_unit(src)]]
    assert not up, "imports against the layer order:\n" + "\n".join(sorted(up))


@pytest.mark.parametrize("level", ["module", "package"])
def test_no_import_cycle(level):
    if level == "module":
        graph = GRAPH
    else:  # v2p_envs/__init__ registers the envs: a hook, not a layer, so it is left out
        graph = {}
        for src, dsts in GRAPH.items():
            if src == "v2p_envs":
                continue
            graph.setdefault(_unit(src), set()).update(
                _unit(d) for d in dsts if _unit(d) not in (_unit(src), "v2p_envs"))
    assert not _cycles(graph), f"{level} import cycles: {_cycles(graph)}"


def test_stages_do_not_lean_on_synth_or_envs():
    for src, dsts in GRAPH.items():
        if _unit(src) in ("refine", "retarget", "squeeze", "sim", "pipeline"):
            bad = sorted(d for d in dsts if _unit(d) in ("synth", "envs", "cli"))
            assert not bad, f"{src} imports {bad}"


def test_the_walker_sees_lazy_imports_and_skips_type_checking():
    code = ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .demo import X\n"
            "def f():\n    from .envs.core import CoreConfig\n")
    assert _imports(ast.parse(code), "v2p_envs") == {"v2p_envs.envs.core",
                                                     "v2p_envs.envs.core.CoreConfig"}
