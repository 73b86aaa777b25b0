"""The scenario file: its YAML read strictly, ``--set`` overrides, and the
one error format of every scenario problem.

Every problem is reported as one ``ScenarioError`` whose text is
``FILE: path.to.field: message (got VALUE)``. The loader reads ``1e6`` as a
number, refuses a key given twice, bounds the nesting of flow collections
and integers too long to convert; ``apply_override`` applies
``a.b[2].c=value`` to the raw document before validation (scenario.py).
It is the only code that reads YAML.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import yaml


class ScenarioError(ValueError):
    """A bad scenario: ``FILE: path: message (got VALUE)``."""

    def __init__(self, file: str, path: str, message: str, *values: Any):
        self.file, self.path, self.message = file, path, message
        text = f"{file}: {path}: {message}" if path else f"{file}: {message}"
        if values:
            text += f" (got {_show(values[0])})"
        super().__init__(text)


#: a shown value longer than this is cut (a 1000-character trajectory, a huge integer)
SHOW_MAX = 120


class _Full(Exception):
    pass


def _show(value: Any) -> str:
    parts: list[str] = []
    size = 0

    def put(text: str) -> None:
        nonlocal size
        parts.append(text)
        size += len(text)
        if size > SHOW_MAX:        # stop early: YAML aliases can nest a billion elements
            raise _Full

    def show(v: Any) -> None:
        if isinstance(v, str):
            put(repr(v))
        elif isinstance(v, float) and math.isfinite(v) and v == int(v) and abs(v) < 1e15:
            put(repr(v))
        elif isinstance(v, (list, tuple)):
            put("[")
            for k, item in enumerate(v):
                put(", " if k else "")
                show(item)
            put("]")
        elif isinstance(v, dict):
            put("{")
            for k, (key, item) in enumerate(v.items()):
                put(f"{', ' if k else ''}{key}: ")
                show(item)
            put("}")
        else:
            put(str(v))

    try:
        show(value)
    except _Full:
        pass
    except (RecursionError, ValueError):      # nested too deep; an int too long for str()
        return "..."
    text = "".join(parts)
    return text if len(text) <= SHOW_MAX else text[:SHOW_MAX - 3] + "..."


class DuplicateKeyError(yaml.YAMLError):
    """A mapping names one key twice (YAML would keep the last silently)."""

    def __init__(self, path: str, mark, first):
        super().__init__(f"{path}: duplicate key")
        self.path, self.mark, self.first = path, mark, first

    def describe(self) -> str:
        return (f"duplicate key at line {self.mark.line + 1}, column {self.mark.column + 1} "
                f"(first at line {self.first.line + 1})")


_MERGE = "tag:yaml.org,2002:merge"


MAX_FLOW_NESTING = 100


class _Strict:
    """YAML's safe loader, reading ``1e6`` and ``2E-3`` as numbers: PyYAML
    follows YAML 1.1, where a float needs a dot, so ``horizon: 1e6`` would
    otherwise arrive as the string '1e6'. A key given twice in one mapping
    is an error (``DuplicateKeyError``, naming the field), and an integer
    too long to convert is a YAML error at its line."""

    def construct_document(self, node):
        self._check_duplicates(node)
        return super().construct_document(node)

    def _check_duplicates(self, root) -> None:
        # iterative (a deep document cannot exhaust the stack here) and
        # visiting each node once (anchors may share or nest nodes)
        todo = [(root, "")]
        done: set[int] = set()
        found: list[DuplicateKeyError] = []
        while todo:
            node, path = todo.pop()
            if id(node) in done:
                continue
            done.add(id(node))
            if isinstance(node, yaml.MappingNode):
                first: dict = {}
                for key_node, value_node in node.value:
                    if key_node.tag == _MERGE:         # << merges are meant to be overridden
                        todo.append((value_node, path))
                        continue
                    sub = f"{path}.?" if path else "?"
                    if isinstance(key_node, yaml.ScalarNode):
                        key = self.construct_object(key_node)
                        sub = f"{path}.{key}" if path else str(key)
                        try:
                            seen = key in first
                        except TypeError:              # unhashable: construction says so
                            seen = False
                        if seen:
                            found.append(DuplicateKeyError(sub, key_node.start_mark, first[key]))
                        elif key.__hash__ is not None:
                            first[key] = key_node.start_mark
                    todo.append((value_node, sub))
            elif isinstance(node, yaml.SequenceNode):
                todo.extend((item, f"{path}[{k}]") for k, item in enumerate(node.value))
        if found:                                   # the first in the file
            raise min(found, key=lambda exc: exc.mark.index)

    def construct_yaml_int(self, node):
        try:
            return super().construct_yaml_int(node)
        except ValueError:                 # more digits than int() converts (4300)
            raise yaml.constructor.ConstructorError(
                None, None, "an integer with too many digits", node.start_mark) from None


class _Loader(_Strict, yaml.SafeLoader):
    """_Strict over PyYAML's own scanner and parser: the messages of every
    YAML error (and a bound on the flow nesting)."""

    def fetch_flow_collection_start(self, TokenClass):
        # PyYAML's scanner is quadratic in the flow nesting ('[' * 10000 takes
        # 16 s before its recursion fails)
        if self.flow_level >= MAX_FLOW_NESTING:
            raise yaml.scanner.ScannerError(
                None, None, f"[ and {{ nested more than {MAX_FLOW_NESTING} deep", self.get_mark())
        super().fetch_flow_collection_start(TokenClass)


class _Deeper(yaml.YAMLError):
    """Flow collections nested deeper than _Loader reads them."""


def _flow_depth(root) -> int:
    """The deepest nesting of flow collections ([ and {) in the document,
    as _Loader's scanner counts it: each node where the document has it
    (preorder, in document order, meets an anchored node before its aliases)."""
    deepest = 0
    todo = [(root, 0)]
    seen: set[int] = set()
    while todo:
        node, depth = todo.pop()
        if id(node) in seen or not isinstance(node, yaml.CollectionNode):
            continue
        seen.add(id(node))
        depth = depth + 1 if node.flow_style else 0
        deepest = max(deepest, depth)
        children = [x for pair in node.value for x in pair] \
            if isinstance(node, yaml.MappingNode) else node.value
        todo.extend((child, depth) for child in reversed(children))
    return deepest


if yaml.__with_libyaml__:
    class _FastLoader(_Strict, yaml.CSafeLoader):
        """_Strict over libyaml's scanner and parser (5x faster on a 1000-follower
        file): a document it reads is the one _Loader reads, and it refuses the
        flow nesting _Loader refuses (tests/unit/test_scenario_yaml.py); a
        document it refuses is read again by _Loader, whose error is reported."""

        def construct_document(self, node):
            if _flow_depth(node) > MAX_FLOW_NESTING:
                raise _Deeper(f"[ and {{ nested more than {MAX_FLOW_NESTING} deep")
            return super().construct_document(node)
else:                                   # PyYAML built without libyaml: _Loader alone
    _FastLoader = None


_EXPONENT_FLOAT = re.compile(r"""^[-+]?(?:
      [0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+
    | \.[0-9_]+[eE][-+]?[0-9]+)$""", re.X)

for _cls in filter(None, (_Loader, _FastLoader)):
    _cls.add_constructor("tag:yaml.org,2002:int", _cls.construct_yaml_int)
    _cls.add_implicit_resolver("tag:yaml.org,2002:float", _EXPONENT_FLOAT, list("-+0123456789."))


#: what libyaml reads otherwise than PyYAML, or accepts where PyYAML refuses (fuzzed: tabs,
#: tags, directives, block scalars, '?' in flow collections, any character but printable
#: ASCII): _Loader's alone
_PYYAML_ONLY = re.compile(r"[^\n -~]|[!%|>?]")


def _load(text: str) -> Any:
    """The document ``text``: libyaml's reading where it reads it, else _Loader's (and its error)."""
    if _FastLoader is not None and not _PYYAML_ONLY.search(text):
        try:
            return yaml.load(text, Loader=_FastLoader)
        except (yaml.YAMLError, RecursionError, MemoryError):
            pass
    return yaml.load(text, Loader=_Loader)


_PATH_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def _split_path(path: str) -> list[str | int] | None:
    parts: list[str | int] = []
    pos = 0
    while pos < len(path):
        if parts and path[pos] == ".":
            pos += 1
        m = _PATH_TOKEN.match(path, pos)
        if not m:
            return None
        parts.append(m.group(1) if m.group(1) else int(m.group(2)))
        pos = m.end()
    return parts or None


def apply_override(file: str, raw: Any, item: str) -> Any:
    """Apply ``a.b[2].c=value`` (value parsed as YAML) to the raw mapping."""
    key, sep, value_text = item.partition("=")
    parts = _split_path(key.strip()) if sep else None
    if not parts:
        raise ScenarioError(file, "--set", "must be PATH=VALUE, e.g. followers[0].gain=2", item)
    try:
        value = yaml.load(value_text, Loader=_Loader)
    except DuplicateKeyError as exc:
        raise ScenarioError(file, f"--set {key.strip()}", f"duplicate key '{exc.path}' in the value",
                            item) from None
    except (RecursionError, MemoryError):
        raise ScenarioError(file, f"--set {key.strip()}", "value nested too deeply", item) from None
    except yaml.YAMLError:
        value = value_text
    node = raw
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        where = key.strip()
        if isinstance(part, int):
            if not isinstance(node, list) or part >= len(node):
                raise ScenarioError(file, f"--set {where}", "no such list element", item)
        elif not isinstance(node, dict):
            raise ScenarioError(file, f"--set {where}", "no such field", item)
        if last:
            node[part] = value
        else:
            if isinstance(part, str) and part not in node:
                node[part] = {}
            node = node[part]
    return raw


def read_raw(path: str | Path) -> Any:
    """The YAML document of a scenario file, read strictly (ScenarioError otherwise)."""
    name = str(path)
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise ScenarioError(name, "", "no such file") from None
    except IsADirectoryError:
        raise ScenarioError(name, "", "is a directory, not a scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(name, "", f"cannot read: {exc}") from None
    return parse_raw(text, name)


def parse_raw(text: str, name: str) -> Any:
    """The YAML document ``text`` (of the file ``name``), read strictly."""
    try:
        raw = _load(text)
    except DuplicateKeyError as exc:
        raise ScenarioError(name, exc.path, exc.describe()) from None
    except (RecursionError, MemoryError):
        raise ScenarioError(name, "", "YAML nested too deeply") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ScenarioError(name, where, f"YAML syntax error: {problem}") from None
    return raw
