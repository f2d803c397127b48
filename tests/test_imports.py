"""The import graph of the product packages: no cycle, the stages' layering, and each module imports alone.

The graph is built from the source (every ``import`` statement, at module
level and inside functions, since a function-level import only hides a cycle
until the function runs), not from what one run happens to import.
"""

from __future__ import annotations

import ast
import functools
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Source folder -> the import name it installs as (pyproject's package-dir).
PACKAGES = {"calib": "irhandeye.calib", "vision": "irhandeye.vision", "robot": "irhandeye.robot",
            "formats": "irhandeye.formats", "irhandeye": "irhandeye"}
#: The packages whose modules are imported one by one in a fresh interpreter.
FRESH = ("irhandeye.robot", "irhandeye.formats", "irhandeye")
#: The modules of calib that the file formats use: the error, and the pose-vector conversions and the
#: rigid-transform check, the names of the setups (they import nothing of the project but each other).
FORMATS_USE = {"irhandeye", "irhandeye.calib", "irhandeye.calib.errors", "irhandeye.calib.transforms",
               "irhandeye.calib.setups"}
#: Modules that run something when imported (``python -m irhandeye``).
NOT_IMPORTED = {"irhandeye.__main__"}


def stage(mod: str) -> str:
    """``calib``, ``vision``, ``robot``, ``formats`` or ``cli`` (the command line, ``irhandeye`` itself)."""
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ("calib", "vision", "robot", "formats") else "cli"


def _modules(root: Path = ROOT, packages=PACKAGES) -> dict[str, Path]:
    if not isinstance(packages, dict):
        packages = {p: p for p in packages}
    out = {}
    for folder, name0 in packages.items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = (name0, *path.relative_to(root / folder).with_suffix("").parts)
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The project module an imported dotted name lands in (``a.b.func`` -> ``a.b``), or None."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def import_graph(root: Path = ROOT, packages=PACKAGES) -> dict[str, set[str]]:
    """module -> the project modules it imports (anywhere in its source), parent packages included."""
    modules = _modules(root, packages)
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")
                    anchor = anchor[: len(anchor) - (node.level - 1)]
                    base = ".".join([*anchor, base] if base else anchor)
                names = [f"{base}.{a.name}" if base else a.name for a in node.names] + [base]
            for name in names:
                target = _resolve(name, modules)
                while target:  # importing a.b.c runs a/__init__ and a/b/__init__ too
                    if target != mod:
                        targets.add(target)
                    target = target.rpartition(".")[0] if "." in target else None
        graph[mod] = targets
    return graph


@functools.lru_cache(maxsize=None)
def project_graph() -> dict[str, set[str]]:
    """:func:`import_graph` of this project, parsed once per process (1.5 s: every source file)."""
    return import_graph()


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as ``[a, b, ..., a]``, or None (iterative depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    for start in sorted(graph):
        if state.get(start):
            continue
        path = [start]
        stack = [iter(sorted(graph[start]))]
        state[start] = 1
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                state[path.pop()] = 2
                stack.pop()
                continue
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if not state.get(nxt):
                state[nxt] = 1
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def test_find_cycle_finds_a_planted_cycle():
    """The checker itself: a cycle hidden two levels deep is found, an acyclic graph passes."""
    graph = {"a": {"b"}, "b": {"c", "d"}, "c": set(), "d": {"e"}, "e": {"b"}}
    assert find_cycle(graph) == ["b", "d", "e", "b"]
    graph["e"] = {"c"}
    assert find_cycle(graph) is None


def test_function_level_and_relative_imports_are_edges(tmp_path):
    """An import inside a function counts: it is how the old sources <-> ur cycle hid."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "sources.py").write_text("def open_source():\n    from pkg.ur import URSource\n")
    (pkg / "ur.py").write_text("from .sources import open_source\nclass URSource: pass\n")
    graph = import_graph(tmp_path, ("pkg",))
    assert graph["pkg.sources"] == {"pkg", "pkg.ur"} and graph["pkg.ur"] == {"pkg", "pkg.sources"}
    assert find_cycle(graph) == ["pkg.sources", "pkg.ur", "pkg.sources"]
    assert "irhandeye.robot.ur" in project_graph()["irhandeye.robot.sources"]  # the factory imports every source


def test_no_import_cycle():
    cycle = find_cycle(project_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_stages_import_one_way():
    """calib imports neither vision, robot nor the file formats; the formats import of calib only its
    error and transforms, and no other stage; no stage imports the command line; a source never
    imports the URL factory that opens it."""
    graph = project_graph()
    for mod, targets in graph.items():
        top = {stage(t) for t in targets if t != "irhandeye"}
        if stage(mod) == "calib":
            assert not top & {"vision", "robot", "formats", "cli"}, (mod, sorted(targets))
        if stage(mod) == "formats":
            assert {t for t in targets if stage(t) != "formats"} <= FORMATS_USE, (mod, sorted(targets))
        if mod in FORMATS_USE - {"irhandeye", "irhandeye.calib"}:
            assert targets <= FORMATS_USE, (mod, sorted(targets))
        if stage(mod) in ("vision", "robot"):
            assert "cli" not in top, (mod, sorted(targets))
        if mod.startswith("irhandeye.robot.") and mod != "irhandeye.robot.sources":
            assert "irhandeye.robot.sources" not in targets, (mod, sorted(targets))


def test_calib_imports_numpy_and_scipy_only():
    """Outside the standard library, the algorithm package imports numpy, scipy and itself: no file
    format, no YAML, no OpenCV."""
    allowed = {"numpy", "scipy", "irhandeye"} | set(sys.stdlib_module_names)
    for mod, path in _modules().items():
        if stage(mod) != "calib":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            for name in names:
                assert name.split(".")[0] in allowed, (mod, name)


def test_each_module_imports_on_its_own_in_a_fresh_interpreter():
    """Every module of robot/ and handeye/ imports first, alone (the project's modules are dropped
    from ``sys.modules`` before each one, so none rides on another's import order)."""
    names = [m for m in sorted(_modules()) if m.rpartition(".")[0] in FRESH and m not in NOT_IMPORTED]
    assert "irhandeye.robot.base" in names and "irhandeye.capture" in names
    script = (
        "import importlib, sys\n"
        "pkgs = ('irhandeye',)\n"
        "bad = []\n"
        "for name in sys.argv[1:]:\n"
        "    for m in [m for m in sys.modules if m.split('.')[0] in pkgs]:\n"
        "        del sys.modules[m]\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except Exception as exc:\n"
        "        bad.append(f'{name}: {type(exc).__name__}: {exc}')\n"
        "print('\\n'.join(bad))\n"
        "sys.exit(1 if bad else 0)\n"
    )
    p = subprocess.run([sys.executable, "-c", script, *names], capture_output=True, text=True, timeout=120,
                       cwd=ROOT)
    assert p.returncode == 0, p.stdout + p.stderr


@pytest.mark.parametrize("mod", ["irhandeye.robot.ur", "irhandeye.robot.serial_source", "irhandeye.robot.sim_source"])
def test_each_source_imports_only_the_base_of_robot(mod):
    graph = project_graph()
    assert {t for t in graph[mod] if t.startswith("irhandeye.robot.")} <= {"irhandeye.robot.base", "irhandeye.robot.replay", "irhandeye.robot.track"}



def test_the_install_takes_no_generic_top_level_name(tmp_path):
    """Installed, the stages are ``irhandeye.vision``, ``.robot`` and ``.calib``: outside the source
    tree none of ``robot`` (Robot Framework's name), ``vision``, ``calib`` or ``handeye`` resolves to a
    file of this project, and the stages import under ``irhandeye``."""
    script = (
        "import importlib.util\n"
        "import irhandeye.calib.fused, irhandeye.vision.rig, irhandeye.robot.track\n"
        "for n in ('robot', 'vision', 'calib', 'handeye'):\n"
        "    spec = importlib.util.find_spec(n)\n"
        "    print(n, spec.origin if spec else None)\n"
    )
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    origins = dict(line.split(" ", 1) for line in p.stdout.strip().splitlines())
    assert set(origins) == {"robot", "vision", "calib", "handeye"}
    for name, origin in origins.items():  # another package of that name may be installed: never ours
        assert origin == "None" or str(ROOT) not in origin, (name, origin)


def test_the_installed_command_runs_the_package(tmp_path):
    """The ``handeye`` console script of this environment runs ``irhandeye.cli:main``."""
    exe = Path(sys.executable).with_name("handeye")
    if not exe.is_file():
        pytest.skip("no console script beside this interpreter (not installed with pip)")
    p = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert p.returncode == 0 and p.stdout.startswith("handeye "), p.stdout + p.stderr
