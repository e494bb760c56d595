"""The layers import one way — palletrone_logs <- replay <- ident <- dashboards — and no files import each other.

What counts as an import of a file (:func:`imports_in`): every ``import`` / ``from … import`` statement anywhere in it
(at the top, in a function, lazy or not; relative ones resolved), every call of ``importlib.import_module`` /
``import_module`` / ``__import__`` with a literal module name, and the entry points of ``pyproject.toml``
(:func:`entry_point_problems`): a console script ``palletrone-<layer>`` must run code of its own layer or below, and
an entry-point group must not name code above the layer that loads it (the module holding the group's name).

Two rules (:func:`problems`):

* no import runs up a layer (an ``if TYPE_CHECKING:`` import too: the annotation still depends on the upper layer);
* no file-level import circle inside a layer: no chain of imports leads from a file back to itself (imports under
  ``if TYPE_CHECKING:`` never run and do not count here; neither does the implicit import of a package's
  ``__init__`` by ``import pkg.mod``).
"""

from __future__ import annotations

import ast
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("palletrone_logs", "replay", "ident", "dashboards")
SCRIPT_LAYERS = {"palletrone-logs": "palletrone_logs", "palletrone-replay": "replay", "palletrone-ident": "ident",
                 "palletrone-review": "dashboards"}
"""The layer each ``palletrone-*`` console script belongs to (another console script belongs to none)."""
IMPORT_CALLS = {"import_module", "__import__"}

KNOWN_PROBLEMS = {
    "import circle: ident.inertia <-> ident.mass":
        "inertia imports mass's signals and segments, mass lazily imports inertia for its report: the shared "
        "vocabulary (FlightSignals, Segment, about_com ...) to a module of its own (ident/mass.py is being edited)",
}
"""Problems known today, each with the work that removes it. The test fails on any other problem, and on an entry
here that no longer occurs (so that it is removed with the arrow it excused)."""


@dataclass(frozen=True)
class Found:
    """One import of a file: the module it names (absolute), the line, and how (``import``, ``importlib`` or
    ``type-only`` for an import under ``if TYPE_CHECKING:``)."""

    target: str
    line: int
    how: str


def layer_of(module: str) -> str | None:
    top = module.split(".")[0]
    return top if top in LAYERS else None


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _resolve(module: str | None, level: int, here: str, is_package: bool) -> str:
    """The absolute name of ``from <level dots><module> import …`` written in module ``here``."""
    if level == 0:
        return module or ""
    parts = here.split(".") if is_package else here.split(".")[:-1]
    base = parts[: len(parts) - (level - 1)] if level > 1 else parts
    return ".".join([*base, module] if module else base)


def imports_in(source: str, module: str, *, is_package: bool = False,
               known: Iterable[str] = ()) -> list[Found]:
    """Every import of ``source`` (the text of module ``module``; ``is_package``: it is a package's ``__init__``).
    ``from pkg import name`` names ``pkg.name`` where that is one of the ``known`` modules, else ``pkg``."""
    known = set(known)
    tree = ast.parse(source)
    type_only: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            type_only.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    out: list[Found] = []
    for node in ast.walk(tree):
        how = "type-only" if id(node) in type_only else "import"
        if isinstance(node, ast.Import):
            out += [Found(a.name, node.lineno, how) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(node.module, node.level, module, is_package)
            for a in node.names:
                sub = f"{base}.{a.name}" if base else a.name
                out.append(Found(sub if sub in known else base, node.lineno, how))
        elif isinstance(node, ast.Call) and node.args:
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else None
            arg = node.args[0]
            if name in IMPORT_CALLS and isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                target = arg.value
                if target.startswith("."):  # import_module(".x", __package__)
                    level = len(target) - len(target.lstrip("."))
                    target = _resolve(target.lstrip(".") or None, level, module, is_package)
                out.append(Found(target, node.lineno, "importlib"))
    return out


def _strings_in(source: str) -> set[str]:
    return {n.value for n in ast.walk(ast.parse(source)) if isinstance(n, ast.Constant) and isinstance(n.value, str)}


def _known_target(target: str, known: set[str]) -> str | None:
    """``target`` or its longest prefix that is one of the ``known`` modules (``a.b.C`` -> ``a.b``)."""
    parts = target.split(".")
    for n in range(len(parts), 0, -1):
        if ".".join(parts[:n]) in known:
            return ".".join(parts[:n])
    return None


def entry_point_problems(pyproject: str, sources: Mapping[str, tuple[str, bool]]) -> list[str]:
    """The entry points of ``pyproject`` (its text) that run up a layer: a ``palletrone-<layer>`` console script whose
    code is above its layer (:data:`SCRIPT_LAYERS`), or an entry point whose code is above the layer that loads its
    group (every module of ``sources`` holding the group's name as a string)."""
    project = tomllib.loads(pyproject).get("project", {})
    bad: list[str] = []
    for table in ("scripts", "gui-scripts"):
        for name, ref in project.get(table, {}).items():
            target = ref.split(":")[0].strip()
            owner = SCRIPT_LAYERS.get(name)
            if name.startswith("palletrone-") and owner is None:
                bad.append(f"console script {name} -> {target}: not in SCRIPT_LAYERS (which layer is it?)")
            elif owner is not None and _above(target, owner):
                bad.append(f"console script {name} -> {target} (layer {owner})")
    for group, eps in project.get("entry-points", {}).items():
        loaders = sorted(m for m, (src, _) in sources.items() if layer_of(m) and group in _strings_in(src))
        for name, ref in eps.items():
            target = ref.split(":")[0].strip()
            for m in loaders:
                owner = layer_of(m)
                assert owner is not None
                if _above(target, owner):
                    bad.append(f"entry point {group}:{name} -> {target} (group loaded by {m}, layer {owner})")
    return bad


def _above(target: str, layer: str) -> bool:
    t = layer_of(target)
    return t is not None and LAYERS.index(t) > LAYERS.index(layer)


def circles(edges: Mapping[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module of the import graph ``edges`` (Tarjan), each
    sorted; a self-import is no circle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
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
    return sorted(out)


def problems(sources: Mapping[str, tuple[str, bool]], pyproject: str | None = None) -> list[str]:
    """Every upward import, file-level circle and upward entry point of ``sources`` (module name -> (its text, is it
    a package's ``__init__``)) and ``pyproject`` (its text)."""
    known = set(sources)
    bad: list[str] = []
    edges: dict[str, set[str]] = {m: set() for m in sources}
    for module, (src, is_package) in sorted(sources.items()):
        layer = layer_of(module)
        if layer is None:
            continue
        for imp in imports_in(src, module, is_package=is_package, known=known):
            if _above(imp.target, layer):
                bad.append(f"{module}:{imp.line} imports {imp.target} ({imp.how}; layer {layer})")
            target = _known_target(imp.target, known)
            if imp.how != "type-only" and target and target != module and layer_of(target) == layer:
                edges[module].add(target)
    bad += [f"import circle: {' <-> '.join(c)}" for c in circles(edges)]
    if pyproject is not None:
        bad += entry_point_problems(pyproject, sources)
    return bad


def tree_sources(root: Path = ROOT) -> dict[str, tuple[str, bool]]:
    """The modules of the four layers under ``root``: name -> (text, is a package's ``__init__``)."""
    out: dict[str, tuple[str, bool]] = {}
    for layer in LAYERS:
        for f in sorted((root / layer).rglob("*.py")):
            parts = list(f.relative_to(root).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            name = ".".join(parts[:-1] if is_package else parts)
            out[name] = (f.read_text(encoding="utf-8"), is_package)
    return out


def test_the_layers_import_one_way_without_circles() -> None:
    found = problems(tree_sources(), (ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    unknown = [p for p in found if p not in KNOWN_PROBLEMS]
    stale = [p for p in KNOWN_PROBLEMS if p not in found]
    assert not unknown, "\n".join(unknown)
    assert not stale, "no longer found, remove from KNOWN_PROBLEMS:\n" + "\n".join(stale)


# -- the checker catches what it is for: synthetic sources, never the real files --------------------------------------

def _tree(files: Mapping[str, str], tmp_path: Path) -> dict[str, tuple[str, bool]]:
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text, encoding="utf-8")
    return tree_sources(tmp_path)


BASE = {"palletrone_logs/__init__.py": "", "palletrone_logs/model.py": "import numpy\n",
        "replay/__init__.py": "", "replay/sim.py": "from palletrone_logs.model import x\n",
        "ident/__init__.py": "", "ident/regress.py": "from replay import sim\n",
        "dashboards/__init__.py": "", "dashboards/review.py": "import ident.regress\n"}


def test_a_clean_tree_passes(tmp_path: Path) -> None:
    assert problems(_tree(BASE, tmp_path)) == []


def test_it_catches_an_upward_import_statement(tmp_path: Path) -> None:
    sim = "def f():\n    from ident.regress import main\n    from dashboards import review\n"
    src = _tree({**BASE, "replay/sim.py": sim}, tmp_path)
    assert problems(src) == ["replay.sim:2 imports ident.regress (import; layer replay)",
                             "replay.sim:3 imports dashboards.review (import; layer replay)"]


def test_it_catches_a_planted_upward_importlib_import(tmp_path: Path) -> None:
    src = _tree({**BASE, "palletrone_logs/model.py": (
        "import importlib\nfrom importlib import import_module\n"
        "def f():\n    importlib.import_module('replay.sim')\n    import_module('ident.regress')\n"
        "    __import__('dashboards')\n    importlib.import_module('.model', __package__)\n")}, tmp_path)
    assert problems(src) == ["palletrone_logs.model:4 imports replay.sim (importlib; layer palletrone_logs)",
                             "palletrone_logs.model:5 imports ident.regress (importlib; layer palletrone_logs)",
                             "palletrone_logs.model:6 imports dashboards (importlib; layer palletrone_logs)"]


def test_a_type_checking_import_is_a_dependency_but_no_circle(tmp_path: Path) -> None:
    src = _tree({**BASE, "replay/sim.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                          "    from ident.regress import X\n    from replay.plant import P\n",
                 "replay/plant.py": "from replay.sim import simulate\n"}, tmp_path)
    assert problems(src) == ["replay.sim:3 imports ident.regress (type-only; layer replay)"]


def test_it_catches_a_file_level_circle(tmp_path: Path) -> None:
    # record imports scene lazily, scene imports record at the top: still a circle; and a longer one, relative
    src = _tree({**BASE,
                 "dashboards/record.py": "def log_review():\n    from .scene import log_scene\n",
                 "dashboards/scene.py": "from .record import Clock\n",
                 "replay/a.py": "from . import b\n", "replay/b.py": "import replay.c\n",
                 "replay/c.py": "from replay.a import x\n"}, tmp_path)
    assert problems(src) == ["import circle: dashboards.record <-> dashboards.scene",
                             "import circle: replay.a <-> replay.b <-> replay.c"]


def test_it_catches_a_planted_upward_entry_point(tmp_path: Path) -> None:
    src = _tree({**BASE, "replay/cli.py": "GROUP = 'palletrone.replay_commands'\n"}, tmp_path)
    pyproject = """
[project]
name = "x"
[project.scripts]
palletrone-replay = "replay.cli:main"
palletrone-logs = "ident.regress:main"
palletrone-extra = "replay.cli:main"
rerun-importer-palletrone = "dashboards.review:main"
[project.entry-points."palletrone.replay_commands"]
regress = "ident.regress:main"
simulate = "replay.sim:main"
[project.entry-points.pytest11]
palletrone = "ident.regress"
"""
    assert problems(src, pyproject) == [
        "console script palletrone-logs -> ident.regress (layer palletrone_logs)",
        "console script palletrone-extra -> replay.cli: not in SCRIPT_LAYERS (which layer is it?)",
        "entry point palletrone.replay_commands:regress -> ident.regress (group loaded by replay.cli, layer replay)"]


def test_arrows_planted_in_a_copy_of_the_real_tree_are_caught() -> None:
    # the real modules and pyproject.toml, read into memory, plus one upward importlib call, one upward entry point
    # (its group loaded from the replay layer) and one circle; nothing on disk changes
    real = tree_sources()
    pyproject = (ROOT / "pyproject.toml").read_text(encoding="utf-8")
    before = set(problems(real, pyproject))
    planted = {**real,
               "palletrone_logs.planted": ("import importlib\nimportlib.import_module('replay.sim')\n", False),
               "replay.planted": ("GROUP = 'palletrone.planted'\nimport replay.planted_too\n", False),
               "replay.planted_too": ("from . import planted\n", False)}
    pyproject += '\n[project.entry-points."palletrone.planted"]\nx = "dashboards.review:main"\n'
    assert set(problems(planted, pyproject)) - before == {
        "palletrone_logs.planted:2 imports replay.sim (importlib; layer palletrone_logs)",
        "import circle: replay.planted <-> replay.planted_too",
        "entry point palletrone.planted:x -> dashboards.review (group loaded by replay.planted, layer replay)"}
