"""The capture on Basler's own SDK: pypylon's emulated cameras (PYLON_CAMEMU=4, set in conftest)
software-triggered together, frames played from image folders, failed buffers and a removal
forced through the emulator's own features.

The emulator plays a folder's images in order, one per frame it delivers: image n is that
camera's n-th frame. A trigger a camera was not ready for shifts its images against the other
cameras' (a real camera would simply show the world at its next exposure), so these tests run
the cameras at a rate the emulator keeps up with on this host (30 Hz from BMP files) and say
where the host missed triggers."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from ttbot.bus.messages import BallObservation
from ttbot.errors import DeviceError
from ttbot.perception.camera import Camera, PylonConfig
from ttbot.perception.pylon import PylonCamera, devices, summarise
from ttbot.perception.render import Renderer
from ttbot.perception.rig import CameraRig
from ttbot.physics.model import BallState
from ttbot.physics.trajectory import Stop, fly
from ttbot.services.capture import CaptureNode
from ttbot.tools.cli import main

pytest.importorskip("pypylon", reason="pypylon is not installed: make test installs it (the [pylon] extra)")

NAMES = ("ca", "cb", "cc", "cd")
SERIALS = ("0815-0000", "0815-0001", "0815-0002", "0815-0003")
RATE_HZ = 30.0
FLIGHT_HZ = 200.0


def pylon_cameras(cfg, folders: dict[str, Path] | None = None, rate_hz: float = RATE_HZ):
    """The config's four cameras as the four emulated ones (serials 0815-0000..3), BGR frames."""
    cams = {
        n: replace(
            cfg.cameras[n],
            source="pylon",
            fps=rate_hz,
            device=PylonConfig(
                serial=f"0815-000{i}", pixel_format="BGR8Packed", image_folder=str(folders[n]) if folders else ""
            ),
        )
        for i, n in enumerate(NAMES)
    }
    rig = replace(cfg.capture.rig, set_timeout_s=4.0 / rate_hz)  # frames come a period after their trigger
    return replace(cfg, cameras={**cfg.cameras, **cams}, capture=replace(cfg.capture, rig=rig))


def run_ticks(tick, n: int, rate_hz: float = RATE_HZ) -> list:
    """n ticks on a grid of the period; a slot a slow tick ran over is skipped, as the service's timer does."""
    out, due = [], time.monotonic()
    for _ in range(n):
        out += tick(time.monotonic())
        due = max(due + 1.0 / rate_hz, time.monotonic())
        time.sleep(max(0.0, due - time.monotonic()))
    return out


@pytest.fixture(scope="module")
def flight(cfg, tmp_path_factory):
    """A flight of the physics model rendered by each camera, one BMP per frame (200 Hz of flight)."""
    root = tmp_path_factory.mktemp("frames")
    truth = []
    state = BallState.of(0.0, [0.2, 1.3, 0.3], [-0.3, -6.0, 1.0], [60.0, -20.0, 30.0])
    for k in range(60):
        state = fly(state, cfg.physics, Stop(bounces_allowed=1, until_t=(k + 1) / FLIGHT_HZ)).state
        truth.append(state)
    folders = {}
    for name in NAMES:
        c = cfg.cameras[name]
        renderer = Renderer(Camera.of(name, c), cfg.sim.render, cfg.physics.ball.radius_m, c.exposure_s)
        folders[name] = root / name
        folders[name].mkdir()
        for k, s in enumerate(truth):
            cv2.imwrite(str(folders[name] / f"{k:05d}.bmp"), renderer.render(s.p, s.v))
    return folders, np.array([s.p for s in truth])


def test_the_sdk_lists_the_four_emulated_cameras_with_their_format_and_rate():
    found = [summarise(d) for d in devices()]
    emulated = sorted(d.serial for d in found if d.interface == "BaslerCamEmu")
    assert emulated == ["0815-0000", "0815-0001", "0815-0002", "0815-0003"]
    first = next(d for d in found if d.serial == "0815-0000")
    assert first.vendor == "Basler" and first.max_rate_hz is not None and first.max_rate_hz > 0


def test_a_flight_played_by_four_emulated_cameras_is_triangulated_within_a_millimetre(cfg, flight):
    """The real capture node, the real detector on whole frames, the rig's sets: every observation
    lies on the rendered flight, and every trigger's set is complete."""
    folders, truth = flight
    node = CaptureNode(pylon_cameras(cfg, folders))
    try:
        node.start(time.monotonic())
        out = run_ticks(node.on_tick, len(truth))
        counts = node.counters()
    finally:
        node.close()
    observations = [m for m in out if isinstance(m, BallObservation)]
    missed = sum(v for k, v in counts.items() if k.startswith("missed_triggers"))
    assert missed == 0, f"the host missed {missed} triggers (the emulator could not keep up): {counts}"
    errors = [np.min(np.linalg.norm(truth - np.array(o.p), axis=1)) for o in observations]
    assert len(observations) >= len(truth) - 4  # the first sets come a period after the first trigger
    assert max(errors) < 0.001, f"max {max(errors) * 1000:.2f} mm"
    assert counts.get("sets_incomplete", 0) == 0 and counts["cameras_open"] == 4
    times = [o.t for o in observations]
    assert np.allclose(np.diff(times), 1.0 / RATE_HZ, atol=0.5 / RATE_HZ)  # exposure times on the trigger grid


def test_failed_buffers_are_counted_and_their_sets_go_on_with_the_other_cameras(cfg):
    rig = CameraRig({n: c for n, c in pylon_cameras(cfg).cameras.items() if n in NAMES}, pylon_cameras(cfg).capture.rig)
    assert rig.start(time.monotonic()) == []
    try:
        run_ticks(lambda now: rig.step(now)[0], 5)
        emulated = rig.members["cb"].camera.camera
        emulated.ForceFailedBufferCount.Value = 3
        emulated.ForceFailedBuffer.Execute()
        incomplete = []
        run_ticks(lambda now: incomplete.extend(rig.step(now)[1]) or [], 12)
    finally:
        rig.close()
    counts = rig.counters()
    assert counts["failed_cb"] == 3
    assert [s.missing for s in incomplete] == [("cb",)] * 3
    assert all(len(s.frames) == 3 for s in incomplete)  # triangulated from the three others


def test_a_removed_camera_is_seen_at_the_next_trigger_and_reopened_without_a_restart(cfg):
    setup = pylon_cameras(cfg)
    rig = CameraRig({n: setup.cameras[n] for n in NAMES}, setup.capture.rig)
    rig.start(time.monotonic())
    try:
        run_ticks(lambda now: rig.step(now)[0], 4)
        emulated = rig.members["cc"].camera.camera
        emulated.FirePnPCallbackValue.Value = 0
        emulated.FirePnPCallback.Execute()
        removed_at = time.monotonic()
        seen_at = None
        while seen_at is None and time.monotonic() - removed_at < 1.0:
            rig.step(time.monotonic())
            if "cc" not in rig.open_cameras:
                seen_at = time.monotonic()
            time.sleep(1.0 / RATE_HZ)
        assert seen_at is not None and seen_at - removed_at < 0.1
        assert rig.absent() == {"cc": "camera cc: removed"}
        complete = run_ticks(lambda now: rig.step(now)[0], int(RATE_HZ * 1.5))
        counts = rig.counters()
    finally:
        rig.close()
    assert counts["removed"] == 1 and counts["reopened"] == 1 and counts["cameras_open"] == 4
    assert any(set(s.frames) == set(NAMES) for s in complete[-5:])  # whole sets again
    assert any(s.missing == ("cc",) and s.complete for s in complete)  # sets without it while it was away


def test_a_camera_with_an_unknown_serial_is_one_error_naming_it(cfg):
    setup = pylon_cameras(cfg)
    missing = replace(setup.cameras["ca"], device=replace(setup.cameras["ca"].device, serial="4242-0000"))
    with pytest.raises(DeviceError, match="camera ca: no pylon camera with serial '4242-0000'"):
        PylonCamera("ca", missing).open()


def test_a_pixel_format_the_detector_cannot_read_is_refused_before_opening(cfg):
    setup = pylon_cameras(cfg)
    odd = replace(setup.cameras["ca"], device=replace(setup.cameras["ca"].device, pixel_format="Mono12"))
    with pytest.raises(DeviceError, match="pixel format 'Mono12' is not one of"):
        PylonCamera("ca", odd)


def test_a_capture_with_a_camera_missing_runs_on_the_others_and_says_which(cfg):
    setup = pylon_cameras(cfg)
    gone = replace(setup.cameras["cd"], device=replace(setup.cameras["cd"].device, serial="4242-0001"))
    node = CaptureNode(replace(setup, cameras={**setup.cameras, "cd": gone}))
    try:
        node.start(time.monotonic())
        run_ticks(node.on_tick, 8)
        health, reason, counts = node.health(), node.health_reason(), node.counters()
    finally:
        node.close()
    assert health == "running" and "4242-0001" in reason
    assert counts["cameras_open"] == 3 and counts["sets_complete"] >= 5


def overlay(tmp_path: Path, serials: tuple[str, ...], rate_hz: float = RATE_HZ) -> Path:
    path = tmp_path / "pylon.toml"
    path.write_text(
        "".join(
            f'[cameras.{n}]\nsource = "pylon"\nfps = {rate_hz}\n'
            f'device = {{ serial = "{s}", pixel_format = "BGR8Packed" }}\n'
            for n, s in zip(NAMES, serials, strict=True)
        )
    )
    return path


def test_cameras_list_shows_every_emulated_camera(capsys):
    assert main(["cameras", "list"]) == 0
    out = capsys.readouterr().out
    assert all(f"0815-000{i}" in out for i in range(4)) and "BaslerCamEmu" in out


def test_cameras_check_prints_rates_and_sets_and_exits_1_when_a_camera_is_missing(tmp_path, capsys):
    assert main(["cameras", "check", "--frames", "20", "--config", str(overlay(tmp_path, SERIALS))]) == 0
    out = capsys.readouterr().out
    assert "ca (0815-0000): " in out and "sets: " in out and "complete" in out
    missing = overlay(tmp_path, (*SERIALS[:3], "4242-0000"))
    assert main(["cameras", "check", "--frames", "10", "--config", str(missing)]) == 1
    assert "MISSING: camera cd: no pylon camera with serial '4242-0000'" in capsys.readouterr().out


def test_the_bench_times_the_captures_own_work_on_sdk_frames(capsys):
    assert main(["bench", "--case", "capture.pylon_tracked", "--runs", "3", "--budget", "0", "--json"]) == 0
    case = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["cases"]["capture.pylon_tracked"]
    assert case["runs"] >= 3 and case["median_s"] > 0 and case["figures"]["frames"] > 0


def test_the_whole_robot_plays_through_the_emulated_cameras(tmp_path):
    """`ttbot sim --cameras pylon`: the stub's ball rendered into the emulator's image files before
    each trigger, grabbed through the SDK by the real capture process, and returned."""
    run = subprocess.run(
        [sys.executable, "-m", "ttbot.tools.cli", "sim", "--cameras", "pylon", "--rallies", "1", "--max-rally", "2",
         "--json", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary["returned"] >= 1, summary


def test_a_camera_another_process_holds_is_one_line_naming_it(cfg, monkeypatch):
    """pylon refuses to open a camera another application controls (the emulator never does: it
    opens one device twice): that refusal is one DeviceError naming the camera and the holder."""
    from pypylon import genicam, pylon

    class Held(pylon.InstantCamera):
        def Open(self):
            raise genicam.RuntimeException(
                "Device is exclusively opened by another client. The device is controlled by another application."
            )

    monkeypatch.setattr(pylon, "InstantCamera", Held)
    setup = pylon_cameras(cfg)
    with pytest.raises(DeviceError, match=r"^camera ca: pylon camera 0815-0000 held by another process$"):
        PylonCamera("ca", setup.cameras["ca"]).open()
