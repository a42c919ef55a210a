"""Real ball states just after a hit (DeepMind competitive table tennis data set, CC-BY 4.0).

`../shared/data/deepmind-ball-states/*.json`: a list of {pos_x, pos_y, pos_z, vel_x, vel_y,
vel_z, w_vel_x, w_vel_y, w_vel_z, id} in the world frame (m, m/s, rad/s).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ttbot.errors import ConfigError
from ttbot.paths import PathsConfig
from ttbot.physics.model import BallState

SHARED_DATA_ENV = "TTBOT_SHARED_DATA"


def shared_data_dir(paths: PathsConfig) -> Path:
    """Folder of data from elsewhere: $TTBOT_SHARED_DATA, else paths.shared_data_dir."""
    return Path(os.environ.get(SHARED_DATA_ENV) or paths.shared_data_dir)


@dataclass(frozen=True)
class BallStates:
    """N ball states: p, v, w arrays of shape (N, 3), and the data set's ids."""

    p: np.ndarray
    v: np.ndarray
    w: np.ndarray
    ids: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    def state(self, i: int, t: float = 0.0) -> BallState:
        return BallState.of(t, self.p[i], self.v[i], self.w[i])

    def towards_robot(self) -> BallStates:
        """Only the balls flying towards the robot's end (v_y < 0) from the opponent's half."""
        keep = (self.v[:, 1] < 0.0) & (self.p[:, 1] > 0.0)
        return BallStates(self.p[keep], self.v[keep], self.w[keep], self.ids[keep])


def load_ball_states(path: Path) -> BallStates:
    """Read a ball-state JSON file; one ConfigError if it is missing or not that format."""
    try:
        rows = json.loads(Path(path).read_text())
        table = np.array(
            [
                [
                    r[k]
                    for k in (
                        "pos_x",
                        "pos_y",
                        "pos_z",
                        "vel_x",
                        "vel_y",
                        "vel_z",
                        "w_vel_x",
                        "w_vel_y",
                        "w_vel_z",
                    )
                ]
                for r in rows
            ],
            float,
        )
        ids = np.array([int(r["id"]) for r in rows])
    except FileNotFoundError:
        raise ConfigError(str(path), "sim.ball_states", "an existing ball-state file", "no such file") from None
    except (ValueError, KeyError, TypeError) as err:
        raise ConfigError(str(path), "sim.ball_states", "a JSON list of ball states", str(err)) from None
    if table.ndim != 2 or len(table) == 0 or not np.isfinite(table).all():
        raise ConfigError(str(path), "sim.ball_states", "finite ball states", f"{len(table)} rows")
    return BallStates(table[:, 0:3], table[:, 3:6], table[:, 6:9], ids)
