"""The README's layout section names every module of the package."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def layout() -> str:
    text = (ROOT / "README.md").read_text()
    return text.split("## Layout\n", 1)[1].split("\n```\n", 2)[1]


def test_every_module_is_in_the_readme_layout():
    named = set(re.findall(r"[A-Za-z_]+\.(?:py|c)\b", layout()))
    src = ROOT / "src" / "ppcnet"
    modules = {p.name for p in src.rglob("*") if p.suffix in (".py", ".c")
               and "__pycache__" not in p.parts and p.name not in ("__init__.py", "__main__.py")}
    assert modules - named == set(), "modules missing from the README's layout"
    assert named - modules == set(), "the README's layout names modules that do not exist"


def test_no_module_is_over_400_lines_without_saying_why():
    src = ROOT / "src" / "ppcnet"
    long = [p.relative_to(src) for p in src.rglob("*.py")
            if len(p.read_text().splitlines()) > 400 and "longer than 400 lines" not in p.read_text()]
    assert long == []
