"""The package layout: imports run one way (frames -> tracker -> dense -> front end -> mapping -> evaluation), with no
import circle and no nerfstudio below the mapping stage. Every import counts: module level, inside functions, and
under `TYPE_CHECKING`."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("dataparsers", "tracker", "nerfvo_method", "native")

# Stage rank of a module, by its dotted name's longest listed prefix; an import may only go to an equal or lower rank.
RANKS = {
    "native.extension": 0,
    "dataparsers": 1,
    "tracker": 2,
    "nerfvo_method.dense": 3,
    "nerfvo_method.frontend": 4,
    "nerfvo_method.hashgrid": 4,
    "nerfvo_method": 5,
    "nerfvo_method.eval": 6,
    "native": 7,  # native.build compiles every stage's extension
}
# Stages that must run without nerfstudio (the tracker and the frame streams are plain libraries).
NO_NERFSTUDIO = ("dataparsers", "tracker", "nerfvo_method.dense")


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def rank(module: str) -> int:
    best = max((prefix for prefix in RANKS if module == prefix or module.startswith(prefix + ".")), key=len)
    return RANKS[best]


def imports_of(path: Path, root: Path = ROOT) -> set[str]:
    """Every module `path` imports (absolute names), wherever the import statement stands."""
    tree = ast.parse(path.read_text(), str(path))
    name = module_name(path, root)
    package = name.rsplit(".", 1)[0] if path.name != "__init__.py" else name
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            found.add(stem)
            found.update(f"{stem}.{alias.name}" for alias in node.names)
    return found


def project_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """module -> the project modules it imports (a `from package import name` counts as the module `name` where
    there is one, else as the package)."""
    files = [p for package in PACKAGES for p in (root / package).rglob("*.py")]
    modules = {module_name(p, root): p for p in files}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets = set()
        for imported in imports_of(path, root):
            if imported in modules and imported != name:
                targets.add(imported)
        # drop a package when one of its modules is the import's target (`from a.b import c` names a.b and a.b.c)
        graph[name] = {t for t in targets if not any(o.startswith(t + ".") for o in targets)} - {name}
    return graph


def back_arrows(graph: dict[str, set[str]]) -> list[str]:
    return sorted(f"{src} -> {dst}" for src, dsts in graph.items() for dst in dsts if rank(dst) > rank(src))


def circles_of(graph: dict[str, set[str]]) -> list[list[str]]:
    state: dict[str, int] = {}
    circles: list[list[str]] = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                circles.append(path[path.index(nxt):] + [nxt] if nxt in path else [node, nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for start in sorted(graph):
        if start not in state:
            visit(start, [start])
    return circles


def test_no_import_runs_back_up_the_stages():
    wrong = back_arrows(project_graph())
    assert not wrong, "imports against the stages' order:\n" + "\n".join(wrong)


def test_no_import_circle():
    circles = circles_of(project_graph())
    assert not circles, "import circles:\n" + "\n".join(" -> ".join(c) for c in circles)


@pytest.mark.parametrize("stage", NO_NERFSTUDIO)
def test_lower_stages_do_not_import_nerfstudio(stage):
    root = ROOT.joinpath(*stage.split("."))
    wrong = [f"{module_name(p)} imports {m}" for p in root.rglob("*.py") for m in sorted(imports_of(p))
             if m == "nerfstudio" or m.startswith("nerfstudio.")]
    assert not wrong, "\n".join(wrong)


def test_the_checker_sees_a_back_arrow_and_a_circle(tmp_path):
    """On a small tree: a function-local import up the stages, a `TYPE_CHECKING` import and a relative import."""
    files = {
        "tracker/__init__.py": "",
        "tracker/a.py": "def f():\n    from nerfvo_method import model\n",
        "nerfvo_method/__init__.py": "",
        "nerfvo_method/model.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .pipeline import P\n",
        "nerfvo_method/pipeline.py": "from nerfvo_method.model import M\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    graph = project_graph(tmp_path)
    assert graph["tracker.a"] == {"nerfvo_method.model"}
    assert back_arrows(graph) == ["tracker.a -> nerfvo_method.model"]
    assert circles_of(graph) == [["nerfvo_method.model", "nerfvo_method.pipeline", "nerfvo_method.model"]]


@pytest.mark.parametrize("package", ["dataparsers", "tracker", "nerfvo_method"])
def test_no_source_file_over_400_lines(package):
    long = [f"{p.relative_to(ROOT)}: {n} lines" for p in sorted((ROOT / package).rglob("*"))
            if p.suffix in (".py", ".cpp") and (n := len(p.read_text().splitlines())) > 400]
    assert not long, "\n".join(long)
