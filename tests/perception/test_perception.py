"""Detection and triangulation on rendered frames: the accuracy target and the bad cases."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from ttbot.perception.camera import Camera, read_calibration, write_calibration
from ttbot.perception.detect import BallDetector
from ttbot.perception.render import Renderer
from ttbot.perception.triangulate import pair_by_time, triangulate
from ttbot.physics.model import BallState
from ttbot.physics.trajectory import Stop, fly

RATE_HZ = 200.0


def stereo(cfg, hd: bool):
    cams = {}
    for name in ("ca", "cb"):
        c = cfg.cameras[name]
        if hd:  # 1280 x 1024, same field of view
            c = replace(c, width=1280, height=1024, fx=2 * c.fx, fy=2 * c.fy, cx=639.5, cy=511.5)
        cams[name] = Camera.of(name, c)
    renderers = {n: Renderer(cams[n], cfg.sim.render, cfg.physics.ball.radius_m, 0.001) for n in cams}
    return cams, renderers


def flight(cfg, n: int):
    s = BallState.of(0.0, [0.2, 1.3, 0.3], [-0.3, -6.0, 1.0], [60.0, -20.0, 30.0])
    for k in range(n):
        s = fly(s, cfg.physics, Stop(bounces_allowed=1, until_t=(k + 1) / RATE_HZ)).state
        yield s


@pytest.mark.parametrize("hd", [False, True], ids=["640x480", "1280x1024"])
def test_a_whole_flight_is_triangulated_within_3_mm_rms(cfg, hd):
    cams, renderers = stereo(cfg, hd)
    det = BallDetector(replace(cfg.perception.detector, roi_half_px=80 if hd else 40))
    predicted = dict.fromkeys(cams)
    errors = []
    for truth in flight(cfg, 90):  # 0.45 s, across the net and through the bounce
        pixels = []
        for name in cams:
            found = det.detect(renderers[name].render(truth.p, truth.v), predicted[name])
            assert found is not None
            predicted[name] = found.px
            pixels.append(found.px)
        tri = triangulate(list(cams.values()), pixels, cfg.perception.max_residual_px)
        assert tri is not None and tri.cameras == ("ca", "cb")
        errors.append(np.linalg.norm(tri.p - truth.p))
    assert np.sqrt(np.mean(np.square(errors))) <= 0.003


def test_the_live_path_draws_the_ball_the_full_frame_renderer_draws_and_restores_the_background(cfg):
    """render_live (the capture's stand-in at camera rates) draws the same ball as render: the
    detected centres of a flight agree to a twentieth of a pixel (only the noise draws differ),
    the patch's noise has the configured spread, and the last ball's patch is background again."""
    cams, renderers = stereo(cfg, False)
    det = BallDetector(cfg.perception.detector)
    live = Renderer(cams["ca"], cfg.sim.render, cfg.physics.ball.radius_m, 0.001)
    gaps = []
    for truth in flight(cfg, 60):
        full = det.detect(renderers["ca"].render(truth.p, truth.v))
        fast = det.detect(live.render_live(truth.p, truth.v))
        assert full is not None and fast is not None
        gaps.append(np.linalg.norm(full.px - fast.px))
    assert np.median(gaps) < 0.05 and max(gaps) < 0.15
    x0, y0, x1, y1 = live._drawn
    drawn = live._live[y0:y1, x0:x1].copy()
    frame = live.render_live(np.array([0.0, -10.0, 5.0]), np.zeros(3))  # behind the camera: no ball
    assert np.array_equal(frame, live._live_background) and not np.array_equal(drawn, frame[y0:y1, x0:x1])
    noise = np.concatenate([live._live_noise(20, 20).ravel() for _ in range(200)])
    assert abs(noise.std() - cfg.sim.render.noise_sigma) < 0.05 * cfg.sim.render.noise_sigma
    assert abs(noise.mean()) < 0.1


def test_the_region_of_interest_ignores_a_distractor_that_full_frame_search_could_take(cfg):
    cams, _ = stereo(cfg, False)
    render_cfg = replace(cfg.sim.render, distractors=4, seed=9)
    r = Renderer(cams["ca"], render_cfg, cfg.physics.ball.radius_m, 0.001)
    p = np.array([0.1, 0.4, 0.3])
    truth_px = cams["ca"].project(p[None])[0]
    found = BallDetector(cfg.perception.detector).detect(r.render(p, np.zeros(3)), truth_px + 3.0)
    assert np.linalg.norm(found.px - truth_px) < 0.5


def test_a_ball_outside_the_roi_is_found_by_the_full_frame_search(cfg):
    cams, renderers = stereo(cfg, False)
    p = np.array([0.1, 0.4, 0.3])
    truth_px = cams["ca"].project(p[None])[0]
    found = BallDetector(cfg.perception.detector).detect(renderers["ca"].render(p, np.zeros(3)), truth_px + 200.0)
    assert np.linalg.norm(found.px - truth_px) < 0.5


def test_no_ball_no_detection(cfg):
    _, renderers = stereo(cfg, False)
    frame = renderers["ca"].render(np.array([0.0, -10.0, 5.0]), np.zeros(3))  # behind the camera
    assert BallDetector(cfg.perception.detector).detect(frame) is None


def test_views_that_disagree_are_rejected_or_dropped(cfg):
    cams = [Camera.of(n, cfg.cameras[n]) for n in ("ca", "cb", "cc")]
    p = np.array([0.0, 0.3, 0.3])
    pixels = [c.project(p[None])[0] for c in cams]
    good = triangulate(cams, pixels, 2.0)
    assert np.linalg.norm(good.p - p) < 1e-6 and good.residual_px < 1e-6
    wrong = [pixels[0], pixels[1], pixels[2] + np.array([25.0, 0.0])]
    kept = triangulate(cams, wrong, 2.0)
    assert kept.cameras == ("ca", "cb") and np.linalg.norm(kept.p - p) < 1e-6
    assert triangulate(cams[:2], [pixels[0], pixels[1] + np.array([0.0, 30.0])], 2.0) is None


def test_frames_are_paired_by_timestamp_within_the_tolerance():
    groups = pair_by_time({"ca": [0.0, 0.005, 0.010], "cb": [0.0002, 0.0071, 0.0101]}, 0.001)
    assert groups == [{"ca": 0, "cb": 0}, {"ca": 2, "cb": 2}]


def test_projection_and_normalisation_are_inverse_through_the_distortion(cfg):
    cam = Camera.of("ca", cfg.cameras["ca"])
    points = np.array([[0.5, 0.8, 0.2], [-0.6, 0.0, 0.4], [0.0, -0.8, 0.1]])
    normalised = cam.normalise(cam.project(points))
    cam_frame = points @ cam.R.T + cam.t
    assert normalised == pytest.approx(cam_frame[:, :2] / cam_frame[:, 2:], abs=1e-6)


def test_an_opencv_calibration_file_overrides_the_intrinsics(cfg, tmp_path):
    K = np.array([[710.0, 0.0, 321.0], [0.0, 705.0, 238.0], [0.0, 0.0, 1.0]])
    dist = np.array([-0.1, 0.03, 0.001, 0.0, 0.0])
    write_calibration(tmp_path / "ca.yaml", K, dist, (640, 480), 0.2)
    assert read_calibration(tmp_path / "ca.yaml")[0] == pytest.approx(K)
    cam = Camera.of("ca", replace(cfg.cameras["ca"], calibration_file="ca.yaml"), tmp_path)
    assert np.allclose(cam.K, K) and np.allclose(cam.dist, dist)


def test_frame_sources_replay_a_video_file_and_render_the_simulated_ball(cfg, tmp_path):
    from ttbot.errors import DeviceError
    from ttbot.perception.sources import SyntheticSource, open_source

    cam = Camera.of("ca", cfg.cameras["ca"])
    renderer = Renderer(cam, cfg.sim.render, 0.02, 0.001)
    video = tmp_path / "ca.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 200.0, cam.size)
    for p in ([0.1, 0.5, 0.3], [0.1, 0.45, 0.3], [0.1, 0.4, 0.3]):
        writer.write(renderer.render(np.array(p), np.zeros(3)))
    writer.release()
    source = open_source("ca", replace(cfg.cameras["ca"], source=str(video)), None)
    frames = [source.read() for _ in range(4)]
    source.close()
    assert [f[0] for f in frames[:3]] == pytest.approx([0.0, 0.005, 0.01]) and frames[3] is None
    found = BallDetector(cfg.perception.detector).detect(frames[2][1])
    assert np.linalg.norm(found.px - cam.project(np.array([[0.1, 0.4, 0.3]]))[0]) < 1.0  # through MJPEG
    sim = open_source("ca", cfg.cameras["ca"], renderer)
    assert isinstance(sim, SyntheticSource) and sim.read() is None
    sim.show(1.5, np.array([0.1, 0.4, 0.3]), np.zeros(3))
    assert sim.read()[0] == 1.5
    with pytest.raises(DeviceError, match=r"camera ca: video file .* does not exist"):
        open_source("ca", replace(cfg.cameras["ca"], source="missing.avi"), None, tmp_path)
    with pytest.raises(DeviceError, match="camera ca: cannot open source '7'"):
        open_source("ca", replace(cfg.cameras["ca"], source="7"), None)
