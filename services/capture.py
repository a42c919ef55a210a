"""`ttbot service capture`: frames of every configured camera -> detection -> triangulation -> ball.observation.

While a ball is tracked, a trigger reads the pair of cameras of its direction of flight (the
paper's CA/CB for the incoming ball, CC/CD for the return: app/perception/search.py
`PairOfFlight`), and the others only when that pair sees the ball in fewer than
`capture.min_cameras` of its frames; while no camera has the ball, every camera is searched.
In simulation (camera source "sim") each sim.truth is a camera trigger: each camera read renders
the true ball (app/perception/render.py; a camera not read renders nothing) and the real detector
runs on the frame; its capture time (`t_capture`, the start of the latency measured to the arm's
setpoint) is the trigger's.
A capture that falls behind skips to the newest trigger (`latest_only`, counted as superseded),
as a camera with a one-frame buffer drops frames: the pipeline never works on old frames.
Machine-vision cameras (source "pylon": app/perception/rig.py) are triggered together by the
timer at their rate; each trigger's frames come out as one set, and the newest set (complete, or
past its timeout with at least `capture.min_cameras` frames) is observed with its exposure time
on the host clock as `t` and `t_capture`; a removed camera is reopened when it is back, and the
capture goes on with the others. Other live cameras (OpenCV's VideoCapture) are read by the timer
at their frame rate; `t_capture` is when a frame is handed over.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ttbot.bus.meaning import MeaningCheck
from ttbot.bus.messages import BallObservation, Message, SimTruth
from ttbot.config import config_dir
from ttbot.errors import DeviceError
from ttbot.perception.camera import Camera
from ttbot.perception.detect import BallDetector
from ttbot.perception.playback import Playback
from ttbot.perception.render import Renderer
from ttbot.perception.rig import CameraRig
from ttbot.perception.search import BallInView, LostSearch, PairOfFlight, PixelTrack
from ttbot.perception.sources import FrameSource, SyntheticSource, open_source
from ttbot.perception.triangulate import pair_by_time, triangulate
from ttbot.services.runtime import Node
from ttbot.settings import Config

log = logging.getLogger("ttbot.capture")
OUT_OF_SIGHT_M = np.array([0.0, 0.0, -10.0])  # where an empty scene's ball is drawn: below every camera's view


class CaptureNode(Node):
    name = "capture"

    def __init__(self, cfg: Config) -> None:
        self.cfg = cfg
        names = list(cfg.capture.cameras)
        self.cameras = {n: Camera.of(n, cfg.cameras[n], config_dir()) for n in names}
        self.simulated = all(cfg.cameras[n].source == "sim" for n in names)
        pylon = [n for n in names if cfg.cameras[n].source == "pylon"]
        if pylon and len(pylon) != len(names):
            raise DeviceError("capture: pylon cameras and other sources cannot be mixed in one capture process")
        self.rig = CameraRig({n: cfg.cameras[n] for n in names}, cfg.capture.rig) if pylon else None
        self.playback = self._playback(cfg, names) if pylon and cfg.capture.rig.play_sim else None
        self.sources: dict[str, FrameSource] = {}
        for n in names if self.rig is None else ():
            cam_cfg = cfg.cameras[n]
            renderer = (
                Renderer(self.cameras[n], cfg.sim.render, cfg.physics.ball.radius_m, cam_cfg.exposure_s)
                if cam_cfg.source == "sim"
                else None
            )
            self.sources[n] = open_source(n, cam_cfg, renderer, config_dir())
        if not self.simulated and any(isinstance(s, SyntheticSource) for s in self.sources.values()):
            raise DeviceError("capture: rendered ('sim') and live cameras cannot be mixed in one capture process")
        self.tick_period_s = None if self.simulated else 1.0 / max(cfg.cameras[n].fps for n in names)
        if self.rig is not None:
            self.tick_period_s = self.rig.step_period_s
        if self.playback is not None:
            self.latest_only = frozenset()  # sim.truth is the ball's state here, not a trigger: none is skipped
        self.detector = BallDetector(cfg.perception.detector)
        self.pixels = {n: PixelTrack() for n in names}
        self.count = {
            "frames": 0,
            "detections": 0,
            "observations": 0,
            "rejected": 0,
            "missing_frames": 0,
            "search_skipped": 0,
            "out_of_view": 0,
            "pair_fallbacks": 0,
            "sets_superseded": 0,
        }
        self.search = LostSearch(cfg.capture.lost_search_every)
        self.in_view = BallInView(cfg.capture.view_horizon_s, cfg.perception.detector.roi_half_px)
        self.pair = PairOfFlight(tuple(names), cfg.capture.incoming_cameras, cfg.capture.return_cameras)
        self.check = MeaningCheck(cfg.limits)
        self.render_cpu_s = 0.0  # CPU of the synthetic cameras' rendering [s]
        self._now = 0.0  # the trigger's time the playback draws the ball at [s]

    latest_only = frozenset({"sim.truth"})

    def _playback(self, cfg: Config, names: list[str]) -> Playback:
        """The emulator's playback of the stub: each camera's image folder and renderer."""
        missing = [n for n in names if not cfg.cameras[n].device.image_folder]
        if missing:
            raise DeviceError(f"capture.rig.play_sim: cameras {', '.join(missing)} have no device.image_folder")
        renderers = {
            n: Renderer(self.cameras[n], cfg.sim.render, cfg.physics.ball.radius_m, cfg.cameras[n].exposure_s)
            for n in names
        }
        playback = Playback(renderers, {n: Path(cfg.cameras[n].device.image_folder) for n in names})

        def render(name: str, frame_index: int) -> None:
            rendering = time.thread_time()
            playback.render(name, frame_index, self._now, OUT_OF_SIGHT_M)
            self.render_cpu_s += time.thread_time() - rendering

        self.rig.before_trigger(render)
        return playback

    def inputs(self) -> tuple[str, ...]:
        return ("sim.truth",) if self.simulated or self.playback is not None else ()

    def on_message(self, msg: Message, now: float) -> list[Message]:
        if not isinstance(msg, SimTruth):
            return []
        if self.playback is not None:  # the emulated cameras show it at their next trigger
            self.playback.show(msg.t, np.array(msg.p) if msg.ball_id else OUT_OF_SIGHT_M, np.array(msg.v))
            return []
        if not self._searching():
            return []  # the stand-in renders only frames the detector reads
        p = np.array(msg.p) if msg.ball_id else OUT_OF_SIGHT_M  # ball 0: an empty scene
        v = np.array(msg.v)

        def rendered(name: str):
            rendering = time.thread_time()
            source = self.sources[name]
            source.show(msg.t, p, v)
            frame = source.read()
            # the camera stand-in's share, apart from what the robot's own capture costs (ttbot sim's CPU line)
            self.render_cpu_s += time.thread_time() - rendering
            return frame

        return self._observe(msg.t, tuple(self.sources), rendered, msg.t)

    def start(self, now: float) -> list[Message]:
        if self.rig is not None:
            for problem in self.rig.start(now):
                log.warning("camera not open", extra={"fields": {"problem": problem}})
        return []

    def health(self) -> str:
        if self.rig is not None and len(self.rig.open_cameras) < self.cfg.capture.min_cameras:
            return "fault"
        return "running"

    def health_reason(self) -> str:
        if self.rig is None:
            return ""
        absent = self.rig.absent()
        if len(self.rig.open_cameras) < self.cfg.capture.min_cameras:
            return f"fewer than {self.cfg.capture.min_cameras} cameras open: " + "; ".join(absent.values())
        return "; ".join(absent.values())

    def on_tick(self, now: float) -> list[Message]:
        if self.rig is not None:
            return self._on_trigger(now)
        frames = {}
        for name, source in self.sources.items():
            got = source.read()
            if got is None:
                self.count["missing_frames"] += 1
                continue
            frames[name] = got
        if not self._searching():
            return []
        stamps = {n: [t] for n, (t, _) in frames.items()}
        groups = pair_by_time(stamps, self.cfg.perception.pair_tolerance_s)
        if not groups:
            return []
        group = groups[0]
        t = float(np.mean([frames[n][0] for n in group]))
        return self._observe(t, tuple(group), frames.__getitem__, time.time())

    def _on_trigger(self, now: float) -> list[Message]:
        """One trigger period of the rig: the newest set with enough cameras is observed."""
        self._now = now
        complete, incomplete = self.rig.step(now)
        usable = complete + [s for s in incomplete if len(s.frames) >= self.cfg.capture.min_cameras]
        if not usable:
            return []
        newest = max(usable, key=lambda s: s.t_s)
        self.count["sets_superseded"] += len(usable) - 1
        if not self._searching():
            return []
        frames = {n: (f.t_exposure_s, f.image) for n, f in newest.frames.items()}
        return self._observe(newest.t_s, tuple(frames), frames.__getitem__, newest.t_s)

    def _searching(self) -> bool:
        searched = self.search.searched(any(track.last is not None for track in self.pixels.values()))
        if not searched:
            self.count["search_skipped"] += 1
        return searched

    def _observe(
        self, t: float, available: tuple[str, ...], frame_of: Callable[[str], tuple], t_capture: float
    ) -> list[Message]:
        """The trigger's observation from the frames of the `available` cameras (frame_of(name): the
        camera's (time, frame), read only for the cameras searched)."""
        if self.in_view.recent(t):  # where the ball is is known: its pair of cameras first
            read = tuple(n for n in self.pair.first() if n in available)
            rest = tuple(n for n in self.pair.others() if n in available)
        else:  # the lost search, or a ball not triangulated lately: every camera
            self.pair.lost()
            read, rest = available, ()
        seen, pixels = self._look(read, t, frame_of)
        if len(seen) < self.cfg.capture.min_cameras and rest:  # the pair lost it: the others, where it is
            self.count["pair_fallbacks"] += 1
            more, more_px = self._look(rest, t, frame_of)
            seen, pixels, read = seen + more, pixels + more_px, read + rest
        for name, track in self.pixels.items():
            if name not in read:
                track.seen(None)  # a camera not read has no window to keep
        if len(seen) < self.cfg.capture.min_cameras:
            return []
        point = triangulate([self.cameras[n] for n in seen], pixels, self.cfg.perception.max_residual_px)
        if point is None:
            self.count["rejected"] += 1
            return []
        p = point.p
        obs = BallObservation(
            t=t,
            p=(float(p[0]), float(p[1]), float(p[2])),
            cameras=point.cameras,
            residual_px=float(point.residual_px),
            t_capture=t_capture,
        )
        meaningless = self.check(obs)  # the receivers' own limits: a point triangulated outside the room is no ball
        if meaningless is not None:
            self.count[meaningless[0]] = self.count.get(meaningless[0], 0) + 1
            return []
        self.in_view.seen(t, p)
        self.pair.heading(float(self.in_view.v[1]))
        self.count["observations"] += 1
        return [obs]

    def _look(self, names: tuple[str, ...], t: float, frame_of: Callable[[str], tuple]) -> tuple[list, list]:
        """Search these cameras' frames: (the cameras that see the ball, its pixels there)."""
        seen, pixels = [], []
        for name in names:
            predicted, guided = self.pixels[name].predicted(), False
            if predicted is None:  # this camera lost it: where the others see it, if they do
                searched, predicted = self.in_view.pixel(self.cameras[name], t)
                if not searched:
                    self.count["out_of_view"] += 1
                    continue
                guided = predicted is not None
            self.count["frames"] += 1
            det = self.detector.detect(frame_of(name)[1], predicted, whole_on_miss=not guided)
            self.pixels[name].seen(None if det is None else det.px)
            if det is not None:
                self.count["detections"] += 1
                seen.append(name)
                pixels.append(det.px)
        return seen, pixels

    def counters(self) -> dict[str, int]:
        rig = {} if self.rig is None else self.rig.counters()
        return {**self.count, **rig, "render_cpu_ms": int(1000 * self.render_cpu_s)}

    def close(self) -> None:
        for source in self.sources.values():
            source.close()
        if self.rig is not None:
            self.rig.close()
