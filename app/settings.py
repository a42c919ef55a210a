"""The configuration's root: the tables every domain owns, composed and cross-checked.

Three roots a user sees at a glance: the robot's tables (mode, frames, physics, cameras,
calibration, perception, tracker, arm, can, safety, strategy, bus, limits, paths, fsm, capture,
recorder),
[sim] (the physics stub, its world, opponent and rendering, and the experiment harness) and
[viewer] (the Foxglove views); [clock] is the time every process reads. Each domain's dataclass
holds its keys, their defaults and one comment each; config/default.toml holds what a user sets
on a robot, and `ttbot config show` prints every effective key with its comment and source.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ttbot.arm.fault import SafetyConfig
from ttbot.arm.kinematics import ArmConfig, ArmModel
from ttbot.arm.motion import MotionConfig
from ttbot.arm.posture import PostureConfig
from ttbot.arm.servo_correction import ServoCorrectionConfig
from ttbot.arm.servo_link import CanConfig, check_eds
from ttbot.bus.config import BusConfig
from ttbot.bus.meaning import EdgeLimits, JointRanges, MeaningCheck
from ttbot.clock import Clock
from ttbot.config import config_dir, load_layers, load_table, merge_layers, source_of
from ttbot.errors import ConfigError, Described, SchemaError
from ttbot.frames import FramesConfig
from ttbot.fsm.machine import FsmConfig
from ttbot.paths import PathsConfig
from ttbot.perception.calibration_config import CalibrationConfig
from ttbot.perception.camera import CameraConfig
from ttbot.perception.config import CaptureConfig, PerceptionConfig
from ttbot.physics.model import PhysicsParams
from ttbot.record.config import RecorderConfig
from ttbot.sim.config import SimConfig
from ttbot.strategy.mode import ModeConfig
from ttbot.strategy.planner import StrategyConfig
from ttbot.tracking.filter import TrackerConfig
from ttbot.tracking.hitting import HittingConfig
from ttbot.viz.config import ViewerConfig

# the slowest rates and shortest times of other tables that mean something: a 1e-9 s servo period
# asks for 10^8 knots a second, a 1e-9 Hz camera never takes a frame (key: (lowest, why))
TIMINGS: dict[str, tuple[float, str]] = {
    "can.servo_rate_hz": (50.0, "a servo loop"),
    "can.bringup_timeout_s": (0.01, "a drive's bring-up"),
    "fsm.lost_timeout_s": (0.001, "a timeout"),
    "fsm.plan_timeout_s": (0.001, "a timeout"),
    "tracker.max_gap_s": (0.001, "a gap between observations"),
    "sim.rally.frame_rate_hz": (10.0, "a camera"),
    "sim.world.observation_rate_hz": (10.0, "a camera"),
    "physics.integration.dt_s": (1e-4, "an integration step"),
}


@dataclass(frozen=True, kw_only=True)
class Config:
    """Root of the configuration: the robot's tables, [sim] (the simulator's root), [viewer] (the
    viewer's root) and [clock] (the time every process reads)."""

    mode: ModeConfig
    frames: FramesConfig
    physics: PhysicsParams = field(default_factory=PhysicsParams)
    hitting: HittingConfig = field(default_factory=HittingConfig)
    cameras: dict[str, CameraConfig]
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    arm: ArmConfig
    posture: PostureConfig = field(default_factory=PostureConfig)
    can: CanConfig
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    servo_correction: ServoCorrectionConfig = field(default_factory=ServoCorrectionConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    strategy: StrategyConfig = field(default_factory=StrategyConfig)
    bus: BusConfig
    limits: EdgeLimits = field(default_factory=EdgeLimits)
    paths: PathsConfig
    sim: SimConfig = field(default_factory=SimConfig)
    clock: Clock = field(default_factory=Clock)
    fsm: FsmConfig = field(default_factory=FsmConfig)
    capture: CaptureConfig
    recorder: RecorderConfig = field(default_factory=RecorderConfig)
    viewer: ViewerConfig = field(default_factory=ViewerConfig)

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
        if self.clock.scale != 1.0 and (live or not self.can.simulated):
            hardware = f"the live cameras {', '.join(live)}" if live else "real drives (can.simulated false)"
            raise SchemaError("clock.scale", f"1 with {hardware}: only a simulation can run slowed", self.clock.scale)
        missing = [s for s in self.recorder.services if s not in self.bus.endpoints]
        if missing:
            raise SchemaError("recorder.services", f"names of bus.endpoints ({', '.join(self.bus.endpoints)})", missing)


def load_config(files: Sequence[str | Path] = (), sets: Sequence[str] = ()) -> Config:
    """config/default.toml, the overlay files in order, then the --set pairs, validated into Config,
    with every file it names (the URDF, the EDS, calibration files) there to be read and the EDS
    one canopen reads with every object the drives need."""
    cfg = load_table(Config, files, sets)

    def source(key: str) -> str:
        layers = load_layers(files, sets)
        return source_of(key, merge_layers(layers)[1], layers[0][0])

    for key, path in referenced_files(cfg):
        if not path.is_file():
            found = Described(f"{path} (a folder)" if path.is_dir() else f"{path} (no such file)")
            raise ConfigError(source(key), key, "an existing file", found)
    eds = config_dir() / cfg.can.eds
    try:
        check_eds(eds, cfg.can.node_ids[0])
    except ValueError as err:
        raise ConfigError(source("can.eds"), "can.eds", "an EDS canopen reads", Described(f"{eds}: {err}")) from None
    return cfg


def referenced_files(cfg: Config) -> list[tuple[str, Path]]:
    """(key, path) of every file the config names, relative to the config folder."""
    files = [("arm.urdf", cfg.arm.urdf), ("can.eds", cfg.can.eds)]
    files += [
        (f"cameras.{n}.calibration_file", c.calibration_file) for n, c in cfg.cameras.items() if c.calibration_file
    ]
    return [(key, config_dir() / name) for key, name in files]


ARM_TOPICS = frozenset({"arm.command", "arm.state"})


def edge_check(cfg: Config, topics: Iterable[str]) -> MeaningCheck:
    """The meaning check (ttbot.bus.meaning) for a receiver of `topics`: the [limits] table, and the
    joint ranges of the arm's URDF when it takes arm.command or arm.state."""
    joints = None
    if ARM_TOPICS.intersection(topics):
        arm = ArmModel(cfg.arm, cfg.frames.shoulder, config_dir())
        joints = JointRanges(tuple(map(float, arm.q_min)), tuple(map(float, arm.q_max)), tuple(map(float, arm.dq_max)))
    return MeaningCheck(cfg.limits, joints)
