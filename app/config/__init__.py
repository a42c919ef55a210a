"""Configuration machinery: layered TOML (loader.py) validated into the dataclasses each domain owns.

This package loads, merges, validates and reports; it imports no domain. The root that composes
the domains' tables is `ttbot.settings.Config`.
"""

from ttbot.config.loader import config_dir, load_layers, load_table, merge_layers, source_of

__all__ = ["config_dir", "load_layers", "load_table", "merge_layers", "source_of"]
