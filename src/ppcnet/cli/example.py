"""``ppcnet example``: the bundled scenarios, listed or copied out of the package."""

from __future__ import annotations

import sys
from pathlib import Path

from .args import UsageError
from .commands import _write


def _examples() -> dict:
    """The bundled scenarios (package data ppcnet/configs/*.yaml) by name."""
    from importlib.resources import files
    folder = files("ppcnet") / "configs"
    return {f.name[:-5]: f for f in sorted(folder.iterdir(), key=lambda f: f.name)
            if f.name.endswith(".yaml")}


def _first_sentence(text: str, width: int = 88) -> str:
    """The opening comment of a scenario file, up to its first sentence."""
    words = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        words += line.lstrip("#").split()
    out = ""
    for w in words:
        if len(out) + len(w) + 1 > width:
            return out + " ..."
        out = f"{out} {w}".strip()
        if w.endswith((".", ";")) and w not in ("Fig.", "e.g.", "i.e."):
            return out.rstrip(".;")
    return out


def cmd_example(args) -> int:
    examples = _examples()
    name = args.name[:-5] if args.name and args.name.endswith(".yaml") else args.name
    if name is None:
        print("bundled scenarios ('ppcnet example NAME' writes NAME.yaml here):")
        for n, f in examples.items():
            print(f"  {n:<16} {_first_sentence(f.read_text())}")
        return 0
    if name not in examples:
        raise UsageError(f"ppcnet example: no example {name!r}; the examples are "
                         f"{', '.join(examples)}")
    text = examples[name].read_text()
    if args.out == "-":
        sys.stdout.write(text)
        return 0
    out = Path(args.out) if args.out else Path(f"{name}.yaml")
    if out.is_dir():
        out = out / f"{name}.yaml"
    if out.exists() or out.is_symlink():
        raise UsageError(f"ppcnet example: {out}: already exists; not overwritten "
                         "(remove it or choose another --out)")
    _write(str(out), text, exclusive=True)
    print(f"wrote {out} (scenario '{name}'); next: ppcnet validate {out}")
    return 0
