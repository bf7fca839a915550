"""The layering of the code: no import cycles at any level (function-level and type-only imports included), the
controllers free of the simulator, the simulator side free of the env below the env, tests free of the scripts."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("controllers", "g1_locomanip_env", "models")


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = path
    return mods


def _imported(name: str, path: Path, mods: dict[str, Path]) -> set[str]:
    """The project modules ``name`` imports anywhere in its file (``from a.b import c`` counts as a.b.c if that is a
    module, else a.b; relative imports resolved). A package's own ``__init__`` is imported implicitly by every
    submodule; that is not an edge, an explicit import of it is."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    targets = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            candidates = [[alias.name] for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - (node.level - 1)])
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module or ""
            candidates = [[f"{base}.{alias.name}", base] for alias in node.names]
        else:
            continue
        for options in candidates:
            for option in options:
                parts = option.split(".")
                found = next((".".join(parts[:k]) for k in range(len(parts), 0, -1) if ".".join(parts[:k]) in mods),
                             None)
                if found is not None:
                    if found != name:
                        targets.add(found)
                    break
    return targets


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {name: _imported(name, path, mods) for name, path in mods.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_cycle_finder_finds_cycles():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_module_imports_a_module_that_imports_it_back():
    graph = _graph()
    assert "g1_locomanip_env.sim" in graph and "g1_locomanip_env.sim" in graph["g1_locomanip_env.expert"]
    assert _cycles(graph) == []


def test_layers_only_import_downwards():
    """The simulator side, the expert and the action layers never import the env (or anything above it)."""
    graph = _graph()
    above = {"g1_locomanip_env.env", "g1_locomanip_env.scripted", "g1_locomanip_env.rl", "g1_locomanip_env"}

    def reach(start: str) -> set[str]:
        seen, todo = set(), [start]
        while todo:
            for w in graph[todo.pop()]:
                if w not in seen:
                    seen.add(w)
                    todo.append(w)
        return seen

    for low in ("sim", "measure", "grasp", "status", "expert", "layers", "scenarios", "observation", "rewards"):
        reached = reach(f"g1_locomanip_env.{low}") & above
        assert not reached, (low, reached)
    for name in graph:
        if name.startswith("controllers"):
            assert not any(w.startswith("g1_locomanip_env") for w in reach(name)), name


def test_controller_tests_need_neither_mujoco_nor_gymnasium():
    code = (
        "import sys, tests.test_qp, tests.test_tasks, tests.test_robot_model, tests.test_gait;"
        "import controllers.frames, controllers.expert, controllers.locomotion, controllers.ik;"
        "bad = [m for m in ('mujoco', 'gymnasium') if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_tests_do_not_import_scripts():
    """Tests import library modules; scripts are run as programs (no sys.path edits to import them)."""
    scripts = {path.stem for path in (ROOT / "scripts").glob("*.py")}
    for path in (ROOT / "tests").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            else:
                names = []
            assert not {n.split(".")[0] for n in names} & scripts, (path.name, names)
            if isinstance(node, ast.Attribute) and node.attr in ("insert", "append"):
                target = node.value
                assert not (isinstance(target, ast.Attribute) and target.attr == "path"
                            and isinstance(target.value, ast.Name) and target.value.id == "sys"), path.name
