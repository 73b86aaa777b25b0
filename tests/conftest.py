"""Shared fixtures: scenarios and one reference run of the paper per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from ppcnet.reference import simulate
from ppcnet.scenario import load

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"


@pytest.fixture(scope="session")
def paper():
    return load(CONFIGS / "paper.yaml")


@pytest.fixture(scope="session")
def paper_trace(paper):
    return simulate(paper)
