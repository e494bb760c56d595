"""The README's benchmark tables are written by their scripts (issue 14, item 5).

Each benchmark script names its README block (``README_BLOCK``) and the product packages it exercises
(``PACKAGES``); ``--readme`` replaces exactly that block through ``benchmarks._common``. Checked here without running
a benchmark: the markers, the rewriting (on a copy of the README), that every block carries a provenance line, and the
code fingerprint's behaviour. The fingerprint in a block is not compared with today's code (every product change would
fail this test); a stale one says so in the README itself.
"""

from __future__ import annotations

import ast
import functools
import re
import shutil
from pathlib import Path

import pytest

from benchmarks._common import (
    LAYERS,
    Provenance,
    command_line,
    fingerprint,
    markers,
    replace_block,
    source_files,
    write_readme,
)

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BENCH = ROOT / "benchmarks"
# every script whose table is in the README; a new one joins this list
SCRIPTS = ("bench_load", "bench_replay", "bench_ident", "bench_compare", "bench_ukf", "bench_review", "fuzz_readers",
           "bench_accuracy")


@functools.cache
def _module_constants(path: Path) -> dict[str, object]:
    """The module-level ``NAME = <literal or name>`` assignments of a script, without importing it (the benchmarks
    import numba, rerun ...)."""
    out: dict[str, object] = {}
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            v = node.value
            out[node.targets[0].id] = v.id if isinstance(v, ast.Name) else (
                ast.literal_eval(v) if isinstance(v, ast.Constant | ast.Tuple) else None)
    return out


@functools.cache
def _blocks() -> dict[str, str]:
    return {s: str(_module_constants(BENCH / f"{s}.py")["README_BLOCK"]) for s in SCRIPTS}


def test_every_script_names_its_block_and_packages_and_rewrites_it() -> None:
    blocks = _blocks()
    assert len(set(blocks.values())) == len(blocks), f"two scripts share a block: {blocks}"
    for script in SCRIPTS:
        consts = _module_constants(BENCH / f"{script}.py")
        packages = LAYERS if consts.get("PACKAGES") == "LAYERS" else consts.get("PACKAGES")
        assert isinstance(packages, tuple) and packages and set(packages) <= set(LAYERS), (script, packages)
        src = (BENCH / f"{script}.py").read_text(encoding="utf-8")
        assert "add_readme_option(ap)" in src or "output_options(ap" in src, script
        writes = r"write_readme\(args\.readme, README_BLOCK, |write_table\(\w+, args, README_BLOCK\)"  # or _common's
        assert re.search(writes, src), script
        assert "Provenance.start(__file__, argv, PACKAGES" in src and "prov.finish()" in src, script


def test_each_block_is_in_the_readme_exactly_once() -> None:
    doc = README.read_text(encoding="utf-8")
    for script, block in {**_blocks(), "scripts/compare_table.py": "compare-table",
                          "scripts/postflight_table.py": "postflight-table"}.items():
        start, end = markers(block)
        assert doc.count(start) == 1 and doc.count(end) == 1, (script, block)
        assert doc.index(start) < doc.index(end), block
    # and no block in the README that no script writes
    named = set(re.findall(r"<!-- ([\w-]+):start -->", doc))
    assert named == {*_blocks().values(), "compare-table", "postflight-table"}


def test_each_block_says_when_what_and_which_code() -> None:
    doc = README.read_text(encoding="utf-8")
    for script, block in _blocks().items():
        start, end = markers(block)
        body = doc.split(start, 1)[1].split(end, 1)[0]
        assert body.lstrip().startswith("#### "), f"{block}: no generated title"
        m = re.search(rf"Run \d{{4}}-\d\d-\d\d \d\d:\d\d UTC: `(benchmarks/{script}\.py[^`]*)`\. Code fingerprint "
                      r"`[0-9a-f]{12}` \(sha256 of ", body)
        assert m, f"{block}: no provenance line from {script}.py"
        assert "--readme" not in m[1] and "--markdown" not in m[1], block  # the command, without the output options


def test_replace_block_changes_only_the_block(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    shutil.copyfile(README, readme)
    doc = readme.read_text(encoding="utf-8")
    for block in _blocks().values():
        start, end = markers(block)
        old = doc.split(start, 1)[1].split(end, 1)[0]
        new = replace_block(doc, block, "#### new table\n\n| a |\n|---|\n| 1 |\n")
        assert new.split(start, 1)[0] == doc.split(start, 1)[0]
        assert new.split(end, 1)[1] == doc.split(end, 1)[1]
        assert new.split(start, 1)[1].split(end, 1)[0] == "\n#### new table\n\n| a |\n|---|\n| 1 |\n"
        assert replace_block(new, block, old) == doc  # round trip
    block = _blocks()["bench_load"]
    write_readme(readme, block, "#### x\n")
    text = readme.read_text(encoding="utf-8")
    assert text == replace_block(doc, block, "#### x")
    assert [p.name for p in tmp_path.iterdir()] == ["README.md"]  # no temporary file left


def test_replace_block_refuses_missing_repeated_or_reversed_markers() -> None:
    start, end = markers("bench-x")
    for doc in ("no markers", f"{start}\n{end}\n{start}\n{end}\n", f"{end}\n{start}\n", f"{start} only"):
        with pytest.raises(ValueError):
            replace_block(doc, "bench-x", "body")
    assert replace_block(f"a\n{start}\nold\n{end}\nb", "bench-x", "\nnew\n\n") == f"a\n{start}\nnew\n{end}\nb"


def _package(root: Path) -> Path:
    (root / "pkg" / "sub").mkdir(parents=True)
    (root / "pkg" / "__init__.py").write_text("x = 1\n")
    (root / "pkg" / "sub" / "mod.py").write_text("def f():\n    return 2\n")
    (root / "pkg" / "sub" / "profile.toml").write_text("[a]\nb = 3\n")
    (root / "other").mkdir()
    (root / "other" / "o.py").write_text("y = 4\n")
    return root


def test_fingerprint_is_deterministic_and_follows_the_sources(tmp_path: Path) -> None:
    a = _package(tmp_path / "a")
    fp = fingerprint(["pkg"], a)
    assert re.fullmatch(r"[0-9a-f]{12}", fp)
    assert fingerprint(["pkg"], a) == fp
    assert fingerprint(["pkg"], _package(tmp_path / "b")) == fp  # the same code elsewhere
    assert fingerprint(["pkg", "other"], a) == fingerprint(["other", "pkg"], a) != fp

    (a / "pkg" / "__pycache__").mkdir()
    (a / "pkg" / "__pycache__" / "mod.cpython-311.pyc").write_bytes(b"\0cache")
    (a / "pkg" / "sub" / "mod.nbi").write_bytes(b"numba index")
    assert fingerprint(["pkg"], a) == fp  # caches are not sources
    assert [f.name for f in source_files(["pkg"], a)] == ["__init__.py", "mod.py", "profile.toml"]

    mod = a / "pkg" / "sub" / "mod.py"
    mod.write_text("def f():\n    return 3\n")
    changed = fingerprint(["pkg"], a)
    assert changed != fp
    mod.write_text("def f():\n    return 2\n")
    assert fingerprint(["pkg"], a) == fp
    (a / "pkg" / "sub" / "profile.toml").write_text("[a]\nb = 4\n")  # a parameter profile counts too
    assert fingerprint(["pkg"], a) not in (fp, changed)
    (a / "pkg" / "sub" / "profile.toml").write_text("[a]\nb = 3\n")
    mod.rename(a / "pkg" / "sub" / "mod2.py")
    assert fingerprint(["pkg"], a) != fp  # a renamed file
    (a / "pkg" / "sub" / "mod2.py").rename(mod)
    (a / "pkg" / "new.py").write_text("")
    assert fingerprint(["pkg"], a) != fp  # a new, even empty, file
    with pytest.raises(FileNotFoundError):
        fingerprint(["nope"], a)


def test_provenance_line_from_the_arguments_and_a_change_during_the_run(tmp_path: Path) -> None:
    root = _package(tmp_path)
    argv = ["--repeat", "3", "--readme", "--markdown", "out.md", "--baseline-tree", "/tmp/x"]
    script = "benchmarks/bench_x.py"
    assert command_line(script, argv) == "benchmarks/bench_x.py --repeat 3 --baseline-tree /tmp/x"
    assert command_line(script, ["--readme", "R.md", "--minutes", "1"]) == "benchmarks/bench_x.py --minutes 1"
    assert command_line(script, ["--readme=R.md", "--markdown=o.md"]) == "benchmarks/bench_x.py"
    assert command_line(script, ["--only", "a b"]) == "benchmarks/bench_x.py --only 'a b'"

    prov = Provenance.start(root / script, argv, ["pkg"], root=root)
    prov.finish()
    line = prov.line()
    assert re.match(r"Run \d{4}-\d\d-\d\d \d\d:\d\d UTC: `benchmarks/bench_x.py --repeat 3 --baseline-tree /tmp/x`\. "
                    rf"Code fingerprint `{fingerprint(['pkg'], root)}` \(sha256 of pkg/; not a git checkout\)\.$", line)
    assert not prov.changed

    assert Provenance.start("/elsewhere/bench_y.py", [], ["pkg"], root=root).script == "bench_y.py"
    prov = Provenance.start(root / script, [], ["pkg"], root=root)
    (root / "pkg" / "__init__.py").write_text("x = 2\n")  # edited while the benchmark runs
    prov.finish()
    assert prov.changed and "WARNING: the code changed while this ran" in prov.line()
