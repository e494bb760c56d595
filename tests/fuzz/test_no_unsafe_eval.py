"""Nothing from a file is unpickled or evaluated: the product packages use no pickle/marshal/shelve, no eval/exec,
no unsafe YAML loader and no ``allow_pickle=True``; and a log whose stored message definitions carry code does not
run it."""

from __future__ import annotations

import ast
from pathlib import Path

from palletrone_logs import PalletroneError, load

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("palletrone_logs", "replay", "ident", "dashboards")

BANNED_MODULES = {"pickle", "cPickle", "_pickle", "dill", "cloudpickle", "marshal", "shelve", "jsonpickle"}
BANNED_CALLS = {"eval", "exec", "compile", "__import__", "read_pickle", "to_pickle", "unsafe_load", "full_load",
                "load_all", "unsafe_load_all", "full_load_all"}


def _problems(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out = []
    for node in ast.walk(tree):
        where = f"{path.relative_to(ROOT)}:{getattr(node, 'lineno', '?')}"
        if isinstance(node, ast.Import):
            out += [f"{where}: import {a.name}" for a in node.names if a.name.split(".")[0] in BANNED_MODULES]
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in BANNED_MODULES:
            out.append(f"{where}: from {node.module} import …")
        elif isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            owner = f.value.id if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) else ""
            kw = {k.arg: k.value for k in node.keywords}
            if name in BANNED_CALLS:
                out.append(f"{where}: call to {name}()")
            elif name == "load" and owner == "yaml" and not any(
                    (isinstance(v, ast.Attribute) and v.attr in ("SafeLoader", "CSafeLoader"))
                    or (isinstance(v, ast.Name) and v.id in ("SafeLoader", "CSafeLoader"))
                    for v in [*node.args[1:], *kw.values()]):
                out.append(f"{where}: yaml.load without SafeLoader")
            elif name == "load" and owner in ("np", "numpy") and isinstance(kw.get("allow_pickle"), ast.Constant) \
                    and kw["allow_pickle"].value is True:
                out.append(f"{where}: np.load(allow_pickle=True)")
            elif name == "YAML" and any(isinstance(v, ast.Constant) and v.value == "unsafe" for v in kw.values()):
                out.append(f"{where}: ruamel YAML(typ='unsafe')")
    return out


def test_scanner_finds_each_pattern(tmp_path: Path) -> None:
    """The scan itself: every banned use in a sample source is reported (so an empty result means something)."""
    src = ("import pickle\nfrom marshal import loads\nimport yaml\nimport numpy as np\nimport pandas as pd\n"
           "eval('1')\nexec('x = 1')\nyaml.load(s)\nyaml.load(s, Loader=yaml.SafeLoader)\n"
           "np.load(f, allow_pickle=True)\nnp.load(f)\npd.read_pickle(f)\nyaml.safe_load(s)\n")
    f = ROOT / "tests" / "fuzz" / f"_scan_sample_{tmp_path.name}.py"
    try:
        f.write_text(src)
        found = _problems(f)
    finally:
        f.unlink()
    kinds = [p.split(": ", 1)[1] for p in found]
    assert kinds == ["import pickle", "from marshal import …", "call to eval()", "call to exec()",
                     "yaml.load without SafeLoader", "np.load(allow_pickle=True)", "call to read_pickle()"]


def test_product_packages_never_unpickle_or_evaluate() -> None:
    files = [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]
    assert len(files) > 30
    problems = [p for f in files for p in _problems(f)]
    assert problems == []


def test_code_in_a_stored_definition_is_not_run(tmp_path: Path) -> None:
    """A ROS 2 MCAP whose stored definition has a string constant holding Python, and one whose field name tries to
    break out of the generated code: the first loads (the constant stays a string), the second is refused by the
    definition parser, and neither runs anything."""
    from mcap.writer import Writer

    marker = tmp_path / "pwned"
    payload = f"__import__('pathlib').Path({str(marker)!r}).write_text('x')"
    defs = {
        "constant": f'string EVIL="{payload}"\nfloat64 voltage\n',
        "field name": f"float64 voltage\nfloat64 a=1;{payload};b\n",
    }
    for what, text in defs.items():
        f = tmp_path / f"{what.replace(' ', '_')}.mcap"
        with f.open("wb") as fh:
            w = Writer(fh)
            w.start("ros2", "test")
            sid = w.register_schema("evil_msgs/msg/Battery", "ros2msg", text.encode())
            cid = w.register_channel("/battery", "cdr", sid)
            w.add_message(cid, log_time=1, publish_time=1, data=b"\x00\x01\x00\x00" + bytes(8))
            w.finish()
        m = tmp_path / "map.toml"
        m.write_text('[streams.battery]\ntopic = "/battery"\nfields = {voltage = "voltage"}\n')
        try:
            log = load(f, m)
        except PalletroneError:
            assert what == "field name"
        else:
            assert what == "constant" and len(log["battery"]) == 1
        assert not marker.exists(), what
