"""Benchmark cases of perception: one stereo pair at 640 x 480, detected in the ROI, triangulated;
and the capture's own work on sets of 4 frames from the SDK's emulated cameras (pypylon)."""

from __future__ import annotations

import itertools
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from ttbot.errors import DeviceError
from ttbot.perception.camera import Camera, PylonConfig
from ttbot.perception.detect import BallDetector
from ttbot.perception.frame_sets import FrameSet, FrameSets
from ttbot.perception.pylon import devices
from ttbot.perception.render import Renderer
from ttbot.perception.rig import CameraRig
from ttbot.perception.triangulate import triangulate
from ttbot.settings import Config
from ttbot.tools.bench_case import Case


def _stereo_roi(cfg: Config) -> Callable[[], object]:
    cams = [Camera.of(n, cfg.cameras[n]) for n in ("ca", "cb")]
    p, v = np.array([0.1, 0.3, 0.3]), np.array([0.0, -6.0, 1.0])
    frames = [Renderer(c, cfg.sim.render, cfg.physics.ball.radius_m, 0.001).render(p, v) for c in cams]
    predicted = [c.project(p[None])[0] + 2.0 for c in cams]  # the tracker's prediction, a little off
    det = BallDetector(cfg.perception.detector)

    def one() -> object:
        found = [det.detect(f, q) for f, q in zip(frames, predicted, strict=True)]
        return triangulate(cams, [d.px for d in found], cfg.perception.max_residual_px)

    return one


CASES = [Case("perception.stereo_roi_640", _stereo_roi, target_s=1e-3)]


def _pylon_sets(cfg: Config, count: int = 8) -> tuple[CameraRig, list[FrameSet], dict[str, Camera]]:
    """Sets of 4 frames from the SDK's emulated cameras (BGR8: the emulator plays image files in colour formats
    only), the ball rendered in them."""
    folder = Path(tempfile.mkdtemp(prefix="ttbot-bench-pylon-"))
    p, v = np.array([0.1, 0.3, 0.3]), np.array([0.0, -6.0, 1.0])
    cams, configs = {}, {}
    for i, name in enumerate(("ca", "cb", "cc", "cd")):
        c = cfg.cameras[name]
        cams[name] = Camera.of(name, c)
        (folder / name).mkdir()
        cv2.imwrite(str(folder / name / "0.bmp"), Renderer(cams[name], cfg.sim.render, 0.02, 0.001).render(p, v))
        device = PylonConfig(serial=f"0815-000{i}", pixel_format="BGR8Packed", image_folder=str(folder / name))
        configs[name] = replace(c, source="pylon", fps=30.0, device=device)
    devices(4)
    rig = CameraRig(configs, replace(cfg.capture.rig, set_timeout_s=0.2))
    problems = rig.start(time.monotonic())
    if problems:
        raise DeviceError("; ".join(problems))
    sets: list[FrameSet] = []
    due = time.monotonic()
    while len(sets) < count and time.monotonic() - due < 10.0:
        sets += rig.step(time.monotonic())[0]
        time.sleep(1.0 / 30.0)
    return rig, sets, cams


def _capture_pylon(cfg: Config, tracked: bool) -> Callable[[], object]:
    """One set of 4 SDK frames through the capture's own work: the frames grouped, detected (whole
    frames while searching, the window while tracking) and triangulated."""
    rig, sets, cams = _pylon_sets(cfg)
    rig.close()
    det = BallDetector(cfg.perception.detector)
    p = np.array([0.1, 0.3, 0.3])
    predicted = {n: (c.project(p[None])[0] + 2.0 if tracked else None) for n, c in cams.items()}
    grouping = FrameSets(tuple(cams), 1 / 200.0, 0.002, 0.02, software_trigger=True)
    frames = sets[-1].frames
    k = itertools.count()

    def one() -> object:
        trigger = next(k)
        grouping.trigger(trigger, trigger / 200.0)
        for f in frames.values():
            grouping.add(replace(f, t_exposure_s=trigger / 200.0, trigger_id=trigger), trigger / 200.0 + 0.001)
        found = [det.detect(frames[n].image, predicted[n], whole_on_miss=not tracked) for n in cams]
        return triangulate(list(cams.values()), [d.px for d in found], cfg.perception.max_residual_px)

    return one


def _pylon_sdk_figures(cfg: Config) -> dict:
    """What the SDK side costs the capture per frame (trigger, ready check, retrieval),
    as the capture thread's CPU over 3 s of 4 emulated cameras at 30 Hz."""
    rig, _, _ = _pylon_sets(cfg, count=1)
    try:
        frames_before = sum(v for k, v in rig.counters().items() if k.startswith("frames_"))
        cpu, due = time.thread_time(), time.monotonic()
        end = due + 3.0
        while time.monotonic() < end:
            rig.step(time.monotonic())
            due = max(due + 1.0 / 30.0, time.monotonic())
            time.sleep(max(0.0, due - time.monotonic()))
        cpu = time.thread_time() - cpu
        frames = sum(v for k, v in rig.counters().items() if k.startswith("frames_")) - frames_before
    finally:
        rig.close()
    per_frame_ms = 1e3 * cpu / max(frames, 1)
    return {"sdk_ms_per_frame": round(per_frame_ms, 3), "frames": frames}


CASES += [
    Case("capture.pylon", lambda cfg: _capture_pylon(cfg, tracked=False)),
    Case("capture.pylon_tracked", lambda cfg: _capture_pylon(cfg, tracked=True), figures=_pylon_sdk_figures),
]


def _pylon_soak_figures(cfg: Config, seconds: float = 60.0, rate_hz: float = 40.0) -> dict:
    """The real capture node on 4 emulated cameras for `seconds` at `rate_hz` (a rendered ball
    played from BMP files): frames delivered and processed, sets complete, forced failed buffers
    (3 every 10 s on one camera) all counted, and a removal of one camera (after half the run)
    seen and reopened; times are the host's."""
    from ttbot.services.capture import CaptureNode  # the service's node itself, run in this process

    folder = Path(tempfile.mkdtemp(prefix="ttbot-bench-soak-"))
    p, v = np.array([0.1, 0.3, 0.3]), np.array([0.0, -6.0, 1.0])
    configs = {}
    for i, name in enumerate(("ca", "cb", "cc", "cd")):
        c = cfg.cameras[name]
        (folder / name).mkdir()
        cv2.imwrite(
            str(folder / name / "0.bmp"), Renderer(Camera.of(name, c), cfg.sim.render, 0.02, 0.001).render(p, v)
        )
        device = PylonConfig(serial=f"0815-000{i}", pixel_format="BGR8Packed", image_folder=str(folder / name))
        configs[name] = replace(c, source="pylon", fps=rate_hz, device=device)
    devices(4)
    rig_cfg = replace(cfg.capture.rig, set_timeout_s=4.0 / rate_hz)
    node = CaptureNode(replace(cfg, cameras={**cfg.cameras, **configs}, capture=replace(cfg.capture, rig=rig_cfg)))
    node.start(time.monotonic())
    rig = node.rig
    forced, removed_at, seen_at, back_at = 0, None, None, None
    start = due = time.monotonic()
    try:
        while (now := time.monotonic()) - start < seconds:
            node.on_tick(now)
            elapsed = now - start
            if int(elapsed / 10.0) > forced // 3 and "cb" in rig.open_cameras:
                emulated = rig.members["cb"].camera.camera
                emulated.ForceFailedBufferCount.Value = 3
                emulated.ForceFailedBuffer.Execute()
                forced += 3
            if removed_at is None and elapsed >= seconds / 2:
                emulated = rig.members["cc"].camera.camera
                emulated.FirePnPCallbackValue.Value = 0
                emulated.FirePnPCallback.Execute()
                removed_at = now
            if removed_at is not None and seen_at is None and "cc" not in rig.open_cameras:
                seen_at = now
            if seen_at is not None and back_at is None and "cc" in rig.open_cameras:
                back_at = now
            due = max(due + 1.0 / rate_hz, time.monotonic())
            time.sleep(max(0.0, due - time.monotonic()))
        counts = node.counters()
        in_sets = sum(v for k, v in rig.sets.counts.items() if k.startswith("delivered:"))
    finally:
        node.close()
    delivered = sum(v for k, v in counts.items() if k.startswith("frames_"))
    failed = sum(v for k, v in counts.items() if k.startswith("failed_"))
    sets = counts.get("sets_complete", 0) + counts.get("sets_incomplete", 0)
    return {
        "rate_hz": rate_hz,
        "seconds": seconds,
        "frames_delivered": delivered,
        "frames_failed": failed,
        "forced_failures": forced,
        "frames_detected": counts["frames"],
        "sets": sets,
        "sets_complete_share": round(counts.get("sets_complete", 0) / max(sets, 1), 4),
        "frames_into_sets_share": round(in_sets / max(delivered - failed, 1), 4),
        "sets_superseded": counts["sets_superseded"],
        "missed_triggers": sum(v for k, v in counts.items() if k.startswith("missed_triggers")),
        "removal_seen_after_s": None if seen_at is None else round(seen_at - removed_at, 3),
        "reopened_after_s": None if back_at is None else round(back_at - seen_at, 3),
        "observations": counts["observations"],
    }


CASES += [Case("capture.pylon_soak", None, figures=_pylon_soak_figures)]
