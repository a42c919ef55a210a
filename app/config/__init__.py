"""Typed configuration: the schema (schema.py) and the layered TOML loader (loader.py)."""

from app.config.loader import config_dir, load_config
from app.config.sections import Config

__all__ = ["Config", "config_dir", "load_config"]
