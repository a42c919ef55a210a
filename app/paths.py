"""Where the robot keeps its data and finds data from elsewhere."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PathsConfig:
    """Folders. Relative paths are taken from the working directory (the repo, or the unit's)."""

    data_dir: str  # sessions, recordings, the learning memory
    shared_data_dir: str  # data from elsewhere (env TTBOT_SHARED_DATA overrides)
