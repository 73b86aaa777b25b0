"""tools/_bootstrap: refuses an old Python with one clear line, and replaces a
.venv made by another interpreter. Run on a copy of the script in a temporary
folder, with stand-in interpreters (no venv is really built)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

FAKE = """#!/usr/bin/env bash
# a stand-in interpreter reporting Python {version}
case "$*" in
    *sys.exit*) exit {old};;
    *version_info*) echo {version};;
    "-m venv "*) mkdir -p "$3/bin"; cp "$0" "$3/bin/python"; exit 0;;
    *"pip install"*) exit 1;;
esac
"""


def fake_python(path: Path, version: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    old = 1 if tuple(map(int, version.split(".")[:2])) < (3, 11) else 0
    path.write_text(FAKE.format(version=version, old=old))
    path.chmod(0o755)
    return path


def bootstrap(repo: Path, python: Path | str) -> subprocess.CompletedProcess:
    (repo / "tools").mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "tools" / "_bootstrap", repo / "tools" / "_bootstrap")
    for name in ("pyproject.toml", "setup.py"):
        (repo / name).write_text("")
    (repo / "src" / "ppcnet").mkdir(parents=True, exist_ok=True)
    (repo / "src" / "ppcnet" / "k.c").write_text("")
    env = {**os.environ, "PPCNET_PYTHON": str(python)}
    # under tools/run's `set -euo pipefail` (tools/test sets -uo only): a failing
    # command anywhere in the bootstrap ends the script there, silently
    return subprocess.run(["bash", "-c", 'set -euo pipefail; source tools/_bootstrap && '
                           'bootstrap ""'], cwd=repo, env=env, capture_output=True, text=True,
                          timeout=60)


def test_an_old_python_is_refused_before_anything_is_made(tmp_path):
    py = fake_python(tmp_path / "bin" / "python3.10", "3.10.13")
    proc = bootstrap(tmp_path / "repo", py)
    assert proc.returncode == 1
    assert proc.stderr.strip() == (f"tools: ppcnet needs Python >= 3.11, but '{py}' is Python "
                                   "3.10.13 (set PPCNET_PYTHON to a newer one)")
    assert not (tmp_path / "repo" / ".venv").exists()


def test_a_missing_interpreter_is_one_line(tmp_path):
    proc = bootstrap(tmp_path / "repo", tmp_path / "no-such-python")
    assert proc.returncode == 1
    assert proc.stderr.strip().startswith("tools: '")
    assert "does not run; ppcnet needs Python >= 3.11" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_venv_made_by_another_interpreter_is_replaced(tmp_path):
    repo = tmp_path / "repo"
    fake_python(repo / ".venv" / "bin" / "python", "3.10.13")
    (repo / ".venv" / "made-by-3.10").write_text("")
    proc = bootstrap(repo, fake_python(tmp_path / "bin" / "python3", "3.11.7"))
    assert f"tools: replacing {repo}/.venv (made by Python 3.10.13, not 3.11.7)" in proc.stderr
    assert not (repo / ".venv" / "made-by-3.10").exists()
    out = subprocess.run([repo / ".venv" / "bin" / "python", "-c", "import sys; sys.version_info"],
                         capture_output=True, text=True).stdout
    assert out.strip() == "3.11.7"
    # the stand-in's pip fails: the failure is reported, not hidden
    assert proc.returncode == 1 and "tools: pip install failed" in proc.stderr


def test_a_real_python_310_is_refused(tmp_path):
    candidates = [shutil.which("python3.10"), *map(str, Path("/root/.pyenv/versions").glob("3.10*/bin/python3.10"))]
    runs = [c for c in candidates if c and subprocess.run([c, "-V"], capture_output=True).returncode == 0]
    if not runs:
        pytest.skip("no working python3.10 on this machine")
    py = runs[0]
    proc = bootstrap(tmp_path / "repo", py)
    assert proc.returncode == 1
    assert "ppcnet needs Python >= 3.11, but" in proc.stderr and "is Python 3.10." in proc.stderr
    assert not (tmp_path / "repo" / ".venv").exists()


def test_a_fresh_checkout_gets_to_the_install(tmp_path):
    """No .venv yet (a fresh clone): made, then installed into, under set -e
    as tools/run runs it (a missing install stamp once ended it silently
    with exit 1 before the install)."""
    repo = tmp_path / "repo"
    proc = bootstrap(repo, fake_python(tmp_path / "bin" / "python3", "3.11.7"))
    assert f"tools: creating {repo}/.venv with Python 3.11.7" in proc.stderr
    assert "tools: installing ppcnet into" in proc.stderr
    assert proc.returncode == 1 and "tools: pip install failed" in proc.stderr
