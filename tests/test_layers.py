"""The layers import one way: palletrone_logs <- replay <- ident <- dashboards."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ["palletrone_logs", "replay", "ident", "dashboards"]


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def upward_imports() -> list[str]:
    bad = []
    for i, layer in enumerate(LAYERS):
        above = set(LAYERS[i + 1:])
        for f in sorted((ROOT / layer).rglob("*.py")):
            for mod in imports_of(f) & above:
                bad.append(f"{f.relative_to(ROOT)} imports {mod}")
    return bad


def test_no_upward_imports() -> None:
    assert upward_imports() == []


def test_checker_catches_an_upward_import(tmp_path: Path) -> None:
    f = tmp_path / "x.py"
    f.write_text("import ident.mass\nfrom dashboards import review\nfrom . import local\n")
    assert imports_of(f) == {"ident", "dashboards"}
