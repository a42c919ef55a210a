"""Layered TOML configuration: default.toml, then overlays (later wins), then --set pairs.

Every key keeps the name of the layer that set it, so a validation error names the file,
the key path, what was expected and what was found, in one line.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ttbot.config.bus import BusConfig
from ttbot.errors import ConfigError, Described, SchemaError
from ttbot.schema import build

if TYPE_CHECKING:
    from ttbot.config.sections import Config

SET_SOURCE = "--set"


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
                origin.setdefault(path, source)
            else:
                origin[path] = source

    for source, table in layers:
        merge(merged, table, "", source)
    return merged, origin


def _source_of(path: str, origin: dict[str, str], default: str) -> str:
    key = path.split("[", 1)[0]
    while key:
        if key in origin:
            return origin[key]
        key = key.rpartition(".")[0]
    return default


def load_layers(files: Sequence[str | Path] = (), sets: Sequence[str] = ()) -> list[tuple[str, dict[str, Any]]]:
    base = config_dir() / "default.toml"
    layers = [(str(base), read_toml(base))]
    layers += [(str(f), read_toml(Path(f))) for f in files]
    layers += [(SET_SOURCE, parse_set(s)) for s in sets]
    return layers


def load_config(files: Sequence[str | Path] = (), sets: Sequence[str] = ()) -> Config:
    """default.toml, the overlay files in order, then the --set pairs, validated into Config,
    with every file it names (the URDF, the EDS, calibration files) there to be read."""
    from ttbot.config.sections import Config  # the whole schema imports the domain modules: only when asked

    layers = load_layers(files, sets)
    merged, origin = merge_layers(layers)
    try:
        cfg = build(Config, merged)
    except SchemaError as err:
        raise ConfigError(_source_of(err.path, origin, layers[0][0]), err.path, err.expected, err.found) from None
    for key, path in referenced_files(cfg):
        if not path.is_file():
            found = Described(f"{path} (a folder)" if path.is_dir() else f"{path} (no such file)")
            raise ConfigError(_source_of(key, origin, layers[0][0]), key, "an existing file", found)
    return cfg


def referenced_files(cfg: Config) -> list[tuple[str, Path]]:
    """(key, path) of every file the config names, relative to the config folder."""
    files = [("arm.urdf", cfg.arm.urdf), ("can.eds", cfg.can.eds)]
    files += [
        (f"cameras.{n}.calibration_file", c.calibration_file) for n, c in cfg.cameras.items() if c.calibration_file
    ]
    return [(key, config_dir() / name) for key, name in files]


def load_bus(files: Sequence[str | Path] = (), sets: Sequence[str] = ()) -> BusConfig:
    """Only the [bus] table of the same layers, validated (fast: for operator tools such as ttbot status)."""
    layers = load_layers(files, sets)
    merged, origin = merge_layers(layers)
    try:
        return build(BusConfig, merged.get("bus", {}))
    except SchemaError as err:
        path = f"bus.{err.path}" if err.path else "bus"
        raise ConfigError(_source_of(path, origin, layers[0][0]), path, err.expected, err.found) from None
