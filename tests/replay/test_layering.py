"""Layer rule: palletrone_logs <- replay <- ident <- dashboards. replay imports neither ident nor dashboards."""

from __future__ import annotations

import ast
from pathlib import Path

import replay

FORBIDDEN = {"ident", "dashboards"}


def test_replay_does_not_import_upper_layers() -> None:
    root = Path(replay.__file__).parent
    offenders = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    assert not offenders


def test_profiles_ship_inside_the_package() -> None:
    root = Path(replay.__file__).parent / "profiles"
    assert {"paper.toml", "lab-2024-01.toml"} <= {p.name for p in root.iterdir()}
