"""Typed configuration: the schema (schema.py) and the layered TOML loader (loader.py).

`Config` is imported on first use: a tool that reads only the bus table (`load_bus`) does not
import the domain modules behind the whole schema.
"""

from typing import Any

from ttbot.config.loader import config_dir, load_bus, load_config

__all__ = ["Config", "config_dir", "load_bus", "load_config"]


def __getattr__(name: str) -> Any:
    if name == "Config":
        from ttbot.config.sections import Config

        return Config
    raise AttributeError(f"module 'ttbot.config' has no attribute {name!r}")
