"""The configuration schema: one frozen dataclass per TOML table, documented in default.toml."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

from ttbot.arm.fault import SafetyConfig
from ttbot.arm.kinematics import ArmConfig
from ttbot.arm.posture import PostureConfig
from ttbot.arm.servo_correction import ServoCorrectionConfig
from ttbot.arm.servo_link import CanConfig
from ttbot.bus.meaning import EdgeLimits
from ttbot.clock import Clock
from ttbot.config.bus import BusConfig
from ttbot.errors import SchemaError
from ttbot.frames import Transform
from ttbot.fsm.machine import FsmConfig
from ttbot.perception.camera import CameraConfig
from ttbot.perception.detect import DetectorConfig
from ttbot.perception.render import RenderConfig
from ttbot.physics.model import PhysicsParams
from ttbot.schema import param
from ttbot.sim.stub import OpponentConfig, RallyConfig
from ttbot.sim.world import ExperimentConfig, WorldConfig
from ttbot.strategy.planner import StrategyConfig
from ttbot.tracking.filter import TrackerConfig
from ttbot.viz.config import ViewerConfig

Mode = Literal["cooperative", "competitive"]
# the slowest rates and shortest times of other tables that mean something: a 1e-9 s servo period
# asks for 10^8 knots a second, a 1e-9 Hz camera never takes a frame (key: (lowest, why))
TIMINGS: dict[str, tuple[float, str]] = {
    "can.servo_rate_hz": (50.0, "a servo loop"),
    "can.bringup_timeout_s": (0.01, "a drive's bring-up"),
    "fsm.servo_period_s": (0.001, "the knot spacing of a stroke"),
    "fsm.lost_timeout_s": (0.001, "a timeout"),
    "fsm.plan_timeout_s": (0.001, "a timeout"),
    "tracker.max_gap_s": (0.001, "a gap between observations"),
    "sim.rally.frame_rate_hz": (10.0, "a camera"),
    "world.observation_rate_hz": (10.0, "a camera"),
    "physics.integration.dt_s": (1e-4, "an integration step"),
}


@dataclass(frozen=True)
class FramesConfig:
    """Frames as transforms world_from_frame."""

    shoulder: Transform  # the robot's shoulder frame Os
    landing: Transform  # the paper's landing frame Ow2: points [X height, Y along, Z across]


@dataclass(frozen=True)
class ModeConfig:
    """Cooperative or competitive play, and how a return's free degree of freedom is chosen."""

    name: Mode
    return_free_dof: Literal["flight_time", "net_clearance"]
    flight_time_s: float = param(gt=0.1, le=2.0)  # return flight time to the table [s]
    net_clearance_m: float = param(ge=0.0, le=1.0)  # margin of the ball over the tape [m]


@dataclass(frozen=True)
class HittingConfig:
    """Where the robot strikes: the hitting plane y = plane_y_m (the paper's P_rein lies there)."""

    plane_y_m: float = param(ge=-3.0, le=0.0)
    bounces_allowed: int = param(ge=0, le=1)  # incoming table bounces before the plane


@dataclass(frozen=True)
class PathsConfig:
    """Folders. Relative paths are taken from the working directory (the repo, or the unit's)."""

    data_dir: str  # sessions, recordings, the learning memory
    shared_data_dir: str  # data from elsewhere (env TTBOT_SHARED_DATA overrides)


@dataclass(frozen=True)
class SimConfig:
    """The built-in physics stub."""

    seed: int = param(ge=0)
    ball_states: str  # JSON of real ball states, relative to paths.shared_data_dir
    incoming_only: bool  # keep only states flying towards the robot (v_y < 0)
    rally: RallyConfig
    opponent: OpponentConfig
    time_scale: float = param(1.0, gt=0.0, le=1.0)  # simulated seconds per wall second (app/clock.py)
    clock_epoch_s: float = param(0.0, ge=0.0)  # wall time [s] where simulated time starts slowing

    @property
    def clock(self) -> Clock:
        return Clock(self.time_scale, self.clock_epoch_s)


@dataclass(frozen=True)
class CaptureConfig:
    """The capture process."""

    cameras: tuple[str, ...] = param(min_length=2)  # cameras it reads (names in [cameras])
    min_cameras: int = param(ge=2, le=16)  # a ball seen by fewer is not triangulated
    lost_search_every: int = param(ge=1, le=10)  # no camera has the ball: full-frame search on every Nth trigger
    view_horizon_s: float = param(ge=0.0, le=1.0)  # a camera that lost the ball looks where others see it [s]
    incoming_cameras: tuple[str, ...]  # read first while the ball flies towards the robot (empty: all)
    return_cameras: tuple[str, ...]  # read first while it flies away, after the robot's hit (empty: all)


@dataclass(frozen=True)
class RecorderConfig:
    """The session recorder (MCAP)."""

    folder: str  # recordings, under paths.data_dir
    file: str  # record to this file instead ("" = folder/session-<date>-<time>.mcap)
    chunk_size_bytes: int = param(ge=1024, le=64 << 20)  # a SIGKILL loses at most the chunk being written
    services: tuple[str, ...] = param(min_length=1)  # publishers it records (every topic of each)
    drain_period_s: float = param(ge=0.0, le=0.5)  # takes what came in batches this often (0: at each arrival)


@dataclass(frozen=True)
class PerceptionConfig:
    """Detection, triangulation and the synthetic renderer."""

    detector: DetectorConfig
    render: RenderConfig
    max_residual_px: float = param(gt=0.0)  # reprojection error above which a point is rejected
    pair_tolerance_s: float = param(gt=0.0, le=0.1)  # frames of a stereo pair further apart are not paired


@dataclass(frozen=True)
class Config:
    """Root of the configuration."""

    mode: ModeConfig
    frames: FramesConfig
    physics: PhysicsParams
    hitting: HittingConfig
    cameras: dict[str, CameraConfig]
    perception: PerceptionConfig
    tracker: TrackerConfig
    arm: ArmConfig
    posture: PostureConfig
    can: CanConfig
    safety: SafetyConfig
    servo_correction: ServoCorrectionConfig
    strategy: StrategyConfig
    world: WorldConfig
    experiment: ExperimentConfig
    bus: BusConfig
    limits: EdgeLimits
    paths: PathsConfig
    sim: SimConfig
    fsm: FsmConfig
    capture: CaptureConfig
    recorder: RecorderConfig
    viewer: ViewerConfig

    def __post_init__(self) -> None:
        for key, (lowest, what) in TIMINGS.items():
            value = functools.reduce(getattr, key.split("."), self)
            if value < lowest:
                raise SchemaError(key, f"a number >= {lowest:g} (for {what})", value)
        for name, camera in self.cameras.items():
            if camera.fps < 10.0:
                raise SchemaError(f"cameras.{name}.fps", "a number >= 10 (for a camera)", camera.fps)
        if self.can.heartbeat_timeout_s < 2e-3 * self.can.heartbeat_ms:
            raise SchemaError(
                "can.heartbeat_timeout_s", f"at least two heartbeats ({2e-3 * self.can.heartbeat_ms:g} s)",
                self.can.heartbeat_timeout_s,
            )  # fmt: skip
        unknown = [c for c in self.capture.cameras if c not in self.cameras]
        if unknown:
            raise SchemaError("capture.cameras", f"names of [cameras] tables ({', '.join(self.cameras)})", unknown)
        if self.capture.min_cameras > len(self.capture.cameras):
            raise SchemaError(
                "capture.min_cameras", f"at most the {len(self.capture.cameras)} cameras", self.capture.min_cameras
            )
        for key in ("incoming_cameras", "return_cameras"):
            pair = getattr(self.capture, key)
            outside = [c for c in pair if c not in self.capture.cameras]
            if outside:
                raise SchemaError(
                    f"capture.{key}", f"names of capture.cameras ({', '.join(self.capture.cameras)})", outside
                )
            if pair and len(set(pair)) < self.capture.min_cameras:
                raise SchemaError(
                    f"capture.{key}",
                    f"empty or at least capture.min_cameras ({self.capture.min_cameras}) cameras",
                    pair,
                )
        live = [c for c in self.capture.cameras if self.cameras[c].source != "sim"]
        if self.sim.time_scale != 1.0 and (live or not self.can.simulated):
            hardware = f"the live cameras {', '.join(live)}" if live else "real drives (can.simulated false)"
            raise SchemaError(
                "sim.time_scale", f"1 with {hardware}: only a simulation can run slowed", self.sim.time_scale
            )
        missing = [s for s in self.recorder.services if s not in self.bus.endpoints]
        if missing:
            raise SchemaError("recorder.services", f"names of bus.endpoints ({', '.join(self.bus.endpoints)})", missing)
