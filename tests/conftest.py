"""Shared fixtures: scenarios and one reference run of the paper per session."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis.configuration import set_hypothesis_home_dir

from ppcnet.reference import simulate
from ppcnet.scenario import load

#: pytester runs pytest on a user's test file (tests/api/test_testing.py)
pytest_plugins = ["pytester"]

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"

# hypothesis keeps its example database in a temporary folder, not in .hypothesis/
# of the checkout (set before any test asks for it; removed at exit)
_HYPOTHESIS_HOME = tempfile.mkdtemp(prefix="ppcnet-hypothesis-")
set_hypothesis_home_dir(_HYPOTHESIS_HOME)
atexit.register(shutil.rmtree, _HYPOTHESIS_HOME, ignore_errors=True)


@pytest.fixture(scope="session")
def paper():
    return load(CONFIGS / "paper.yaml")


@pytest.fixture(scope="session")
def paper_trace(paper):
    return simulate(paper)


#: what a test session may write into the checkout: the bootstrap's venv, byte code and
#: the build (pytest's cache is off: -p no:cacheprovider in pyproject.toml; ruff's is
#: off in test_lint)
_MAY_WRITE = {".git", ".venv", "__pycache__", "build"}


def _checkout_files() -> dict[str, tuple[int, int]]:
    """Every file of the checkout but caches and the build, with its size and mtime."""
    out = {}
    for folder, dirs, files in os.walk(ROOT):
        dirs[:] = [d for d in dirs if d not in _MAY_WRITE and not d.endswith(".egg-info")]
        for name in files:
            path = os.path.join(folder, name)
            try:
                st = os.lstat(path)
            except OSError:
                continue
            out[os.path.relpath(path, ROOT)] = (st.st_size, st.st_mtime_ns)
    return out


@pytest.fixture(scope="session", autouse=True)
def nothing_written_into_the_checkout():
    """Tests write only into tmp_path: a file that a test session adds to the
    checkout (a runs/ folder, an output in the working directory...) or a
    data file it changes (a scenario...) fails the session here, at its end."""
    before = _checkout_files()
    yield
    after = _checkout_files()
    new = sorted(set(after) - set(before))
    # (a source file edited meanwhile is somebody at work, not a test)
    changed = sorted(p for p in set(after) & set(before)
                     if after[p] != before[p] and not p.endswith(".py"))
    assert not new and not changed, (f"tests wrote into the checkout {ROOT}: new {new[:10]}, "
                                     f"changed {changed[:10]}")
