"""The README's test command sets up what its tests need on a fresh machine, the browser included (issue 12, item 12).

``make test`` used to rely on ``.ci/run`` to install Debian's chromium, so on a fresh machine without it the screenshot
test failed. Now ``make test`` runs ``scripts/ensure_browser.sh``; these tests run that script against a stub
``apt-get`` on a PATH without chromium, so no package is installed by the suite itself.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "ensure_browser.sh"


def _stub_bin(tmp_path: Path) -> tuple[Path, Path]:
    """A bin directory holding only ``id``, ``chmod`` and a stub ``apt-get`` that records its arguments and, on
    ``install``, puts an executable ``chromium`` into the same directory (as Debian's package puts one on PATH)."""
    bindir = tmp_path / "bin"
    bindir.mkdir()
    calls = tmp_path / "apt-calls.txt"
    for tool in ("id", "chmod"):
        found = shutil.which(tool)
        assert found is not None
        (bindir / tool).symlink_to(found)
    stub = bindir / "apt-get"
    stub.write_text(f'#!{shutil.which("bash")}\necho "$*" >> {calls}\n'
                    f'if [ "$1" = install ]; then printf "#!/bin/sh\\n" > {bindir}/chromium; '
                    f'chmod +x {bindir}/chromium; fi\n', encoding="utf-8")
    stub.chmod(0o755)
    return bindir, calls


def _run(bindir: Path, tmp_path: Path) -> subprocess.CompletedProcess[str]:
    env = {"PATH": str(bindir), "HOME": str(tmp_path), "CHROMIUM_PATH": str(tmp_path / "no-such-chromium")}
    bash = shutil.which("bash")
    assert bash is not None
    return subprocess.run([bash, str(SCRIPT)], env=env, capture_output=True, text=True, timeout=60, check=False)


def test_make_test_sets_up_the_browser() -> None:
    """``make test`` itself (not only .ci/run) runs the browser set-up before the suite."""
    out = subprocess.run(["make", "-n", "test"], cwd=ROOT, capture_output=True, text=True, timeout=60, check=True,
                         env={**os.environ, "VENV": ".venv"}).stdout
    lines = out.splitlines()
    setup = [i for i, line in enumerate(lines) if "ensure_browser.sh" in line]
    suite = [i for i, line in enumerate(lines) if "pytest" in line]
    assert setup and suite and setup[0] < suite[0], out
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert "make test" in ci


def test_browser_missing_is_installed(tmp_path: Path) -> None:
    bindir, calls = _stub_bin(tmp_path)
    res = _run(bindir, tmp_path)
    assert res.returncode == 0, res.stderr
    if os.geteuid() == 0:  # CI and the developers' machines run as root: apt-get installs it
        assert calls.read_text(encoding="utf-8").splitlines() == ["update -qq", "install -y -qq chromium"]
        assert os.access(bindir / "chromium", os.X_OK)
    else:  # elsewhere it says plainly what is missing and how to get it
        assert not calls.exists()
        assert "needs root" in res.stderr and "chromium" in res.stderr


def test_browser_present_installs_nothing(tmp_path: Path) -> None:
    bindir, calls = _stub_bin(tmp_path)
    (bindir / "chromium").write_text("#!/bin/sh\n", encoding="utf-8")
    (bindir / "chromium").chmod(0o755)
    res = _run(bindir, tmp_path)
    assert res.returncode == 0, res.stderr
    assert not calls.exists()
    assert res.stderr == ""


def test_no_apt_get_is_a_warning_not_a_failure(tmp_path: Path) -> None:
    bindir, _calls = _stub_bin(tmp_path)
    (bindir / "apt-get").unlink()
    res = _run(bindir, tmp_path)
    assert res.returncode == 0
    assert "no apt-get" in res.stderr and "screenshot test will fail" in res.stderr
