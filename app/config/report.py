"""The effective configuration as a reader sees it: every key, its value, its one comment (from the
dataclass that owns it, the only place a key is documented) and the layer its value came from."""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import io
import json
import textwrap
import tokenize
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from ttbot.schema import to_plain

DEFAULT_SOURCE = "default"


@dataclass(frozen=True)
class Key:
    """One effective key: its table's dotted path and its name (a name may hold dots: a topic),
    its plain value, its comment, and where the value came from."""

    table: str
    name: str
    value: Any
    comment: str
    source: str

    @property
    def path(self) -> str:
        return f"{self.table}.{self.name}" if self.table else self.name


@functools.cache
def field_comments(cls: type) -> dict[str, str]:
    """Field name -> its comment in the class's source: the comment lines just above the field and
    the comments on its own lines, joined."""
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    comments: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    lines = source.split("\n")
    body = next(n for n in ast.parse(source).body if isinstance(n, ast.ClassDef)).body
    out: dict[str, str] = {}
    for node in body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        above = []
        line = node.lineno - 1
        while line >= 1 and lines[line - 1].strip().startswith("#"):
            above.insert(0, comments[line])
            line -= 1
        own = [comments[n] for n in range(node.lineno, node.end_lineno + 1) if n in comments]
        text = " ".join(c for c in [*above, *own] if c and c != "fmt: skip")
        if text:
            out[node.target.id] = text
    return out


def source_of(path: str, origin: dict[str, str], default: str) -> str:
    """The layer that set `path` (or the nearest table above it), else `default`."""
    key = path.split("[", 1)[0]
    while key:
        if key in origin:
            return origin[key]
        key = key.rpartition(".")[0]
    return default


def effective_keys(cfg: Any, origin: dict[str, str]) -> Iterator[Key]:
    """Every leaf key of the dataclass tree `cfg`, in declaration order; its source is the layer that
    set that very key (a layer that sets other keys of its table does not count)."""
    yield from _walk(cfg, "", origin)


def _walk(node: Any, prefix: str, origin: dict[str, str]) -> Iterator[Key]:
    """The table's own keys first, then its sub-tables (the order TOML needs)."""
    comments = field_comments(type(node))
    tables: list[tuple[str, Any, str]] = []
    for f in dataclasses.fields(node):
        if not f.init:
            continue
        value = getattr(node, f.name)
        path = f"{prefix}.{f.name}" if prefix else f.name
        if dataclasses.is_dataclass(value) or (isinstance(value, dict) and value):
            tables.append((path, value, comments.get(f.name, "")))
        else:
            yield Key(prefix, f.name, to_plain(value), comments.get(f.name, ""), origin.get(path, DEFAULT_SOURCE))
    for path, value, comment in tables:
        if dataclasses.is_dataclass(value):
            yield from _walk(value, path, origin)
        elif all(dataclasses.is_dataclass(v) for v in value.values()):
            for name, item in value.items():
                yield from _walk(item, f"{path}.{name}", origin)
        else:
            for name, item in value.items():
                yield Key(path, name, to_plain(item), comment, origin.get(f"{path}.{name}", DEFAULT_SOURCE))


def toml_key(name: str) -> str:
    """A key as TOML writes it: bare when it can be, else quoted (a topic's dots)."""
    return name if name.replace("_", "").replace("-", "").isalnum() else json.dumps(name)


def toml_value(value: Any) -> str:
    """A plain value as inline TOML (one line: arrays and tables inline)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{toml_key(str(k))} = {toml_value(v)}" for k, v in value.items()) + " }"
    return repr(value)
