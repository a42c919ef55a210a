"""`ttbot calibrate` on bad input: one error line naming what is wrong, exit status 2, nothing written."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ttbot.tools.cli import main

SIZE = (640, 480)
K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
TILTS_DEG = ((-25.0, 10.0, 5.0), (20.0, -20.0, -5.0), (10.0, 25.0, 10.0))  # a board seen from three sides


def board_image(tilt_deg: tuple[float, float, float]) -> np.ndarray:
    """A 9x6 board (10x7 squares of 30 px, 1 mm each, on a white margin) 0.7 m in front of a
    pinhole camera K, turned by tilt_deg about its x, y, z: a homography of the flat board."""
    squares = np.kron((np.add.outer(np.arange(7), np.arange(10)) % 2) * 205 + 25, np.ones((30, 30)))
    flat = np.pad(squares, 30, constant_values=230).astype(np.uint8)
    h, w = flat.shape
    R = Rotation.from_euler("xyz", tilt_deg, degrees=True).as_matrix()
    t = np.array([0.0, 0.0, 0.7]) - R @ np.array([w / 2000, h / 2000, 0.0])
    H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ np.diag([1e-3, 1e-3, 1.0])  # flat px -> image px
    return cv2.warpPerspective(flat, H, SIZE, flags=cv2.INTER_AREA, borderValue=120)


@pytest.fixture
def boards(tmp_path):
    """Three views of a board for each of two cameras, a and b."""
    for name in ("a", "b"):
        for k, tilt in enumerate(TILTS_DEG):
            cv2.imwrite(str(tmp_path / f"{name}{k + 1}.png"), board_image(tilt))
    return tmp_path


def calibrate(folder, *extra: str) -> list[str]:
    args = ["calibrate", "--camera", "ca", "--images", str(folder / "a*.png"), "--square", "0.03"]
    return [*args, "--out", str(folder / "out"), *extra]


def one_error(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ttbot: error: "), captured.err
    return lines[0]


def test_three_views_of_the_board_calibrate(boards, capsys):
    assert main(calibrate(boards)) == 0
    assert (boards / "out" / "ca.yaml").is_file() and "ca: 3 of 3 views, RMS" in capsys.readouterr().out


def test_a_pattern_that_matches_no_file_is_one_error(boards, capsys):
    assert main([*calibrate(boards)[:4], str(boards / "none*.png"), *calibrate(boards)[5:]]) == 2
    assert "--images: expected image files matching the pattern, found no files" in one_error(capsys)


def test_no_images_option_is_one_error(boards, capsys):
    assert main(["calibrate", "--camera", "ca", "--square", "0.03", "--out", str(boards)]) == 2
    assert "found 'no --images'" in one_error(capsys)


def test_an_unreadable_image_is_named(boards, capsys):
    (boards / "a4.png").write_bytes(b"not a png")
    assert main(calibrate(boards)) == 2
    assert f"expected readable images, found {boards / 'a4.png'} unreadable (1 of 4)" in one_error(capsys)
    assert not (boards / "out").exists()


def test_a_board_found_in_fewer_than_three_views_is_one_error(boards, capsys):
    cv2.imwrite(str(boards / "a3.png"), np.full(SIZE[::-1], 120, np.uint8))
    assert main(calibrate(boards)) == 2
    assert "expected the 9x6 board found whole in 3 images or more, found 2 of 3" in one_error(capsys)


@pytest.mark.parametrize("pattern", ["0x0", "9", "9x", "nine by six", "9x6x2", "2x6", "6x6"])
def test_a_malformed_pattern_is_one_error(boards, capsys, pattern):
    assert main(calibrate(boards, "--pattern", pattern)) == 2
    assert "--pattern: expected COLSxROWS inner corners, 3 or more each" in one_error(capsys)


@pytest.mark.parametrize("square", ["-1", "0", "nan"])
def test_a_square_size_not_above_zero_is_named(boards, capsys, square):
    argv = calibrate(boards)
    argv[argv.index("--square") + 1] = square
    assert main(argv) == 2
    assert "--square: expected a square size above 0 and below 10 m" in one_error(capsys)


def test_stereo_images_of_unequal_numbers_are_one_error(boards, capsys):
    (boards / "b3.png").unlink()
    stereo = ["--pair", "cb", "--pair-images", str(boards / "a*.png")]
    stereo += ["--stereo-images", str(boards / "a*.png"), str(boards / "b*.png")]
    assert main(calibrate(boards, *stereo)) == 2
    line = one_error(capsys)
    assert "expected as many images of the second camera as of the first" in line and line.endswith("found 3 and 2")


def test_a_calibration_above_its_rms_bound_is_refused_and_nothing_written(boards, capsys):
    assert main(calibrate(boards, "--set", "calibration.max_intrinsic_rms_px=0.0001")) == 2
    line = one_error(capsys)
    assert "calibration.max_intrinsic_rms_px: expected a reprojection RMS of at most 0.0001 px" in line
    assert not (boards / "out").exists()


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--board-origin", "0,0", "--board-origin: expected three numbers"),
        ("--board-rpy", "0,0,x", "--board-rpy: expected three numbers"),
        ("--camera", "cz", "--camera: expected a camera of [cameras]"),
        ("--world-image", "missing.png", "--world-image: expected a readable image"),
        ("--pattern", "8x6", "--pattern: expected an even and an odd number of inner corners"),
    ],
)
def test_bad_world_pose_input_is_one_error(boards, capsys, option, value, message):
    argv = ["calibrate", "--camera", "ca", "--world-image", str(boards / "a1.png"), "--square", "0.03"]
    argv += ["--board-origin", "0,0,0", option, value]
    assert main(argv) == 2
    assert message in one_error(capsys)
