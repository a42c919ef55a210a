"""`ttbot calibrate` on rendered chessboards with known ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ttbot.perception.camera import Camera, read_calibration
from ttbot.perception.chessboard import render_board
from ttbot.tools.cli import main

INNER = (9, 6)


def near_pose(cam: Camera, rng, square: float):
    """A board about 1.2 m in front of the camera, tilted up to 30 degrees (world_from_board)."""
    R_cb = Rotation.from_euler("xyz", rng.uniform(-30, 30, 3) * [1, 1, 0.3], degrees=True).as_matrix()
    centre = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(1.0, 1.4)])
    t_cb = centre - R_cb @ np.array([4 * square, 2.5 * square, 0.0])
    return cam.R.T @ R_cb, cam.R.T @ (t_cb - cam.t)


@pytest.fixture(scope="module")
def boards(cfg, tmp_path_factory):
    folder = tmp_path_factory.mktemp("boards")
    cams = {n: Camera.of(n, cfg.cameras[n]) for n in ("ca", "cb")}
    rng = np.random.default_rng(0)
    for name, cam in cams.items():
        for k in range(8):
            cv2.imwrite(
                str(folder / f"{name}_near_{k}.png"), render_board(cam, *near_pose(cam, rng, 0.05), INNER, 0.05, 3)
            )
    for k in range(5):  # one large board seen by both cameras at once, near the table
        R = Rotation.from_euler(
            "xyz", [90 + rng.uniform(-20, 20), rng.uniform(-15, 15), rng.uniform(-15, 15)], degrees=True
        ).as_matrix()
        t = np.array([rng.uniform(-0.6, -0.2), rng.uniform(-0.2, 0.4), rng.uniform(0.1, 0.3)])
        for name, cam in cams.items():
            cv2.imwrite(str(folder / f"{name}_pair_{k}.png"), render_board(cam, R, t, INNER, 0.12, 3))
    return folder, cams


@pytest.fixture(scope="module")
def calibrated(boards, tmp_path_factory):
    """`ttbot calibrate` once over the rendered boards: intrinsics of both cameras and their pose."""
    folder, _ = boards
    out = tmp_path_factory.mktemp("calib")
    code = main(
        [
            "calibrate",
            "--camera",
            "ca",
            "--images",
            str(folder / "ca_near_*.png"),
            "--pair",
            "cb",
            "--pair-images",
            str(folder / "cb_near_*.png"),
            "--stereo-images",
            str(folder / "ca_pair_*.png"),
            str(folder / "cb_pair_*.png"),
            "--square",
            "0.05",
            "--stereo-square",
            "0.12",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    return out


@pytest.mark.parametrize("name", ["ca", "cb"])
def test_intrinsics_are_recovered_from_rendered_chessboards(boards, calibrated, name):
    K, dist = read_calibration(calibrated / f"{name}.yaml")
    truth = boards[1][name]
    assert K[0, 0] == pytest.approx(truth.K[0, 0], rel=0.005) and K[1, 1] == pytest.approx(truth.K[1, 1], rel=0.005)
    assert K[0, 2] == pytest.approx(truth.K[0, 2], abs=3.0) and K[1, 2] == pytest.approx(truth.K[1, 2], abs=3.0)
    # k1 and k2 trade against each other; what matters is where the model puts pixels
    grid = np.stack(np.meshgrid(np.linspace(-0.4, 0.4, 9), np.linspace(-0.3, 0.3, 7), [1.0]), axis=-1).reshape(-1, 3)
    zero = np.zeros(3)
    fitted = cv2.projectPoints(grid, zero, zero, K, dist)[0].reshape(-1, 2)
    true = cv2.projectPoints(grid, zero, zero, truth.K, truth.dist)[0].reshape(-1, 2)
    # relative to the principal point (checked above), the fitted lens bends rays like the true one
    shape_error = (fitted - K[:2, 2]) - (true - truth.K[:2, 2])
    assert np.abs(shape_error).max() < 2.0  # px, over the field of view


def test_the_stereo_pose_is_recovered_from_simultaneous_views(boards, calibrated):
    cams = boards[1]
    fs = cv2.FileStorage(str(calibrated / "ca-cb.yaml"), cv2.FILE_STORAGE_READ)
    R, T = fs.getNode("R").mat(), fs.getNode("T").mat().reshape(-1)
    fs.release()
    R_true = cams["cb"].R @ cams["ca"].R.T
    T_true = cams["cb"].t - R_true @ cams["ca"].t
    angle = np.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1)))
    assert angle < 0.5 and np.linalg.norm(T - T_true) < 0.05 * np.linalg.norm(T_true)


def test_calibrate_with_no_images_is_one_clear_error(tmp_path, capsys):
    assert (
        main(
            [
                "calibrate",
                "--camera",
                "ca",
                "--images",
                str(tmp_path / "*.png"),
                "--square",
                "0.05",
                "--out",
                str(tmp_path),
            ]
        )
        == 2
    )
    assert "expected readable images, found 'no files'" in capsys.readouterr().err
