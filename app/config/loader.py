"""Layered TOML configuration: default.toml, then overlays (later wins), then --set pairs.

Every key keeps the name of the layer that set it, so a validation error names the file,
the key path, what was expected and what was found, in one line.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

from ttbot.config.report import source_of
from ttbot.errors import ConfigError, Described, SchemaError
from ttbot.schema import build

T = TypeVar("T")
SET_SOURCE = "--set"
_ABSENT = object()
# keys that moved: a layer that still sets one gets one line naming the new key
RENAMED = {
    "sim.time_scale": "clock.scale",
    "sim.clock_epoch_s": "clock.epoch_s",
    "world": "sim.world",
    "experiment": "sim.experiment",
    "perception.render": "sim.render",
}


def config_dir() -> Path:
    """The project's config folder ($TTBOT_CONFIG_DIR, else config/ beside the package)."""
    env = os.environ.get("TTBOT_CONFIG_DIR")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "config"


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file as a dict; one ConfigError if it is missing or not TOML."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(str(path), "", "an existing TOML file", "no such file") from None
    except IsADirectoryError:
        raise ConfigError(str(path), "", "a TOML file", Described("a folder")) from None
    except OSError as err:
        raise ConfigError(str(path), "", "a readable TOML file", Described(err.strerror or str(err))) from None
    except UnicodeDecodeError as err:
        raise ConfigError(
            str(path), "", "TOML text (UTF-8)", Described(f"a byte 0x{err.object[err.start]:02x} at {err.start}")
        ) from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(str(path), "", "valid TOML", str(err)) from None


def parse_set(pair: str) -> dict[str, Any]:
    """'a.b.c=value' -> {'a': {'b': {'c': value}}}; value is TOML, or a bare string."""
    key, sep, raw = pair.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(parts):
        raise ConfigError(SET_SOURCE, key, "dotted.key=value", pair)
    try:
        value: Any = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    out: dict[str, Any] = {parts[-1]: value}
    for part in reversed(parts[:-1]):
        out = {part: out}
    return out


def merge_layers(layers: Sequence[tuple[str, dict[str, Any]]]) -> tuple[dict[str, Any], dict[str, str]]:
    """Deep-merge (source, table) layers; returns the merged table and key path -> source."""
    merged: dict[str, Any] = {}
    origin: dict[str, str] = {}

    def merge(dst: dict[str, Any], src: dict[str, Any], prefix: str, source: str) -> None:
        for key, value in src.items():
            path = f"{prefix}.{key}" if prefix else key
            if isinstance(value, dict) and isinstance(dst.get(key), dict):
                merge(dst[key], value, path, source)
            else:
                dst[key] = value
                for stale in [p for p in origin if p.startswith(path + ".")]:
                    del origin[stale]
                if isinstance(value, dict):
                    mark(value, path, source)
            if isinstance(value, dict):
                origin.setdefault(path, source)
            else:
                origin[path] = source

    def mark(table: dict[str, Any], prefix: str, source: str) -> None:
        for key, value in table.items():
            path = f"{prefix}.{key}"
            origin[path] = source
            if isinstance(value, dict):
                mark(value, path, source)

    for source, table in layers:
        merge(merged, table, "", source)
    return merged, origin


def load_layers(files: Sequence[str | Path] = (), sets: Sequence[str] = ()) -> list[tuple[str, dict[str, Any]]]:
    base = config_dir() / "default.toml"
    layers = [(str(base), read_toml(base))]
    layers += [(str(f), read_toml(Path(f))) for f in files]
    layers += [(SET_SOURCE, parse_set(s)) for s in sets]
    return layers


def load_table(cls: type[T], files: Sequence[str | Path] = (), sets: Sequence[str] = (), key: str = "") -> T:
    """The layers merged and validated into dataclass `cls` (the whole tree, or only its table `key`);
    a key a layer sets under its old name, or any bad value, is one ConfigError naming the layer."""
    layers = load_layers(files, sets)
    check_renamed(layers)
    merged, origin = merge_layers(layers)
    data = merged.get(key, {}) if key else merged
    try:
        return build(cls, data)
    except SchemaError as err:
        path = f"{key}.{err.path}" if key and err.path else (err.path or key)
        raise ConfigError(source_of(path, origin, layers[0][0]), path, err.expected, err.found) from None


def check_renamed(layers: Sequence[tuple[str, dict[str, Any]]]) -> None:
    """One ConfigError for the first key a layer sets under a name it no longer has (RENAMED)."""
    for source, table in layers:
        for old, new in RENAMED.items():
            node: Any = table
            for part in old.split("."):
                node = node.get(part, _ABSENT) if isinstance(node, dict) else _ABSENT
            if node is not _ABSENT:
                raise ConfigError(source, old, f"the key {new} (its new name)", node)
