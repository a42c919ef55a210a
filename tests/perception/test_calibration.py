"""`ttbot calibrate` on rendered chessboards with known ground truth, and on a real stereo rig's
images against OpenCV's own calibration of them."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ttbot.perception.camera import Camera, read_calibration
from ttbot.perception.chessboard import board_in_world, board_points, find_corners, render_board
from ttbot.tools.cli import main

INNER = (9, 6)
TURNED_SQUARE_M = 0.1
# the board's OpenCV frame facing cameras ca and cb: rows along x, columns down, z away from them
FACING = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
TURNED = (  # the poses of real sets: turn in its plane, then tilt about the world's x and z [deg]; centre [m]
    (0, 0, 0, (0.0, -0.4, 0.7)),
    (90, 10, 15, (0.1, -0.3, 0.8)),
    (-90, -10, -20, (-0.1, -0.5, 0.6)),
    (180, 15, 0, (0.0, -0.2, 0.9)),
    (150, -5, -10, (0.2, -0.4, 0.7)),
    (-120, 20, -10, (-0.2, -0.3, 0.8)),
    (70, 30, 0, (0.0, -0.3, 0.5)),  # its face turned down to the cameras: seen from below
    (-150, 25, 5, (0.05, -0.2, 0.45)),
)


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


def turned_pose(turn: float, tilt_x: float, tilt_z: float, centre: tuple[float, float, float]):
    """world_from_board of a board turned in its plane, then tilted, centred on `centre`."""
    R = Rotation.from_euler("xz", [tilt_x, tilt_z], degrees=True).as_matrix() @ FACING
    R = R @ Rotation.from_euler("z", turn, degrees=True).as_matrix()
    return R, np.asarray(centre) - R @ np.array([4 * TURNED_SQUARE_M, 2.5 * TURNED_SQUARE_M, 0.0])


@pytest.fixture(scope="module")
def turned(boards):
    """Both cameras' views of a board in each TURNED pose: (pose, {camera: image})."""
    folder, cams = boards
    views = []
    for k, pose in enumerate(TURNED):
        images = {n: render_board(cam, *turned_pose(*pose), INNER, TURNED_SQUARE_M, 2) for n, cam in cams.items()}
        for name, image in images.items():
            cv2.imwrite(str(folder / f"{name}_turned_{k}.png"), image)
        views.append((pose, images))
    return views


def calibrate_pair(folder, out, stereo: str, stereo_square: float) -> None:
    """`ttbot calibrate` over the near boards (intrinsics) and the `stereo` views of both cameras."""
    argv = ["calibrate", "--camera", "ca", "--images", str(folder / "ca_near_*.png"), "--pair", "cb"]
    argv += ["--pair-images", str(folder / "cb_near_*.png"), "--stereo-images"]
    argv += [str(folder / f"ca_{stereo}_*.png"), str(folder / f"cb_{stereo}_*.png")]
    argv += ["--square", "0.05", "--stereo-square", str(stereo_square), "--out", str(out)]
    assert main(argv) == 0


@pytest.fixture(scope="module")
def calibrated(boards, tmp_path_factory):
    """`ttbot calibrate` once over the rendered boards: intrinsics of both cameras and their pose."""
    out = tmp_path_factory.mktemp("calib")
    calibrate_pair(boards[0], out, "pair", 0.12)
    return out


def stereo_error(cams: dict[str, Camera], folder) -> tuple[float, float]:
    """The angle [deg] and the relative distance between the stereo pose written and the truth."""
    fs = cv2.FileStorage(str(folder / "ca-cb.yaml"), cv2.FILE_STORAGE_READ)
    R, T = fs.getNode("R").mat(), fs.getNode("T").mat().reshape(-1)
    fs.release()
    R_true = cams["cb"].R @ cams["ca"].R.T
    T_true = cams["cb"].t - R_true @ cams["ca"].t
    angle = np.degrees(np.arccos(np.clip((np.trace(R.T @ R_true) - 1) / 2, -1, 1)))
    return angle, np.linalg.norm(T - T_true) / np.linalg.norm(T_true)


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
    angle, distance = stereo_error(boards[1], calibrated)
    assert angle < 0.5 and distance < 0.05


def test_a_board_turned_tilted_or_seen_from_below_is_numbered_from_the_same_physical_corner(boards, turned):
    found = 0
    for pose, images in turned:
        R, t = turned_pose(*pose)
        for name, image in images.items():
            corners = find_corners(image, INNER)
            if corners is not None:
                truth = boards[1][name].project(board_points(INNER, TURNED_SQUARE_M) @ R.T + t)
                assert np.abs(corners.reshape(-1, 2) - truth).max() < 1.0, (pose, name)  # px
                found += 1
    assert found >= 14  # of 16 views


def test_the_stereo_pose_is_recovered_from_turned_boards(boards, turned, tmp_path, capsys):
    calibrate_pair(boards[0], tmp_path, "turned", TURNED_SQUARE_M)
    out = capsys.readouterr().out
    assert re.search(r"^cb in ca's frame: \|T\| [.\d]+ m, \d+ of 8 pairs, RMS 0\.\d+ px$", out, re.M), out
    assert re.search(r"^ca: \d of 8 views, RMS 0\.\d+ px", out, re.M) and re.search(r"^cb: \d of 8 views", out, re.M)
    angle, distance = stereo_error(boards[1], tmp_path)
    assert angle < 0.5 and distance < 0.01


WORLD_SQUARE_M = 0.1
ON_TABLE = ((-0.3, -0.35, 0.0), (0.0, 0.0, 10.0))  # the board laid face up: corner 0 [m], roll, pitch, yaw [deg]


def world_argv(name: str, image, *extra: str) -> list[str]:
    origin, rpy = (",".join(map(str, v)) for v in ON_TABLE)
    argv = ["calibrate", "--camera", name, "--world-image", str(image), "--square", str(WORLD_SQUARE_M)]
    return [*argv, f"--board-origin={origin}", f"--board-rpy={rpy}", *extra]  # "=": a value may start with "-"


def overlay_pose(out: str) -> tuple[np.ndarray, np.ndarray]:
    """position_m and look_at_m of the printed overlay."""
    lines = dict(line.split(" = ") for line in out.splitlines() if " = [" in line)
    return tuple(np.array([float(v) for v in lines[k].strip("[]").split(",")]) for k in ("position_m", "look_at_m"))


@pytest.mark.parametrize("name", ["ca", "cb", "cc", "cd"])
def test_a_board_on_the_table_places_each_camera_in_the_world(cfg, tmp_path, capsys, name):
    cam = Camera.of(name, cfg.cameras[name])
    T = board_in_world(*ON_TABLE)
    cv2.imwrite(str(tmp_path / "table.png"), render_board(cam, T[:3, :3], T[:3, 3], INNER, WORLD_SQUARE_M, 2))
    assert main(world_argv(name, tmp_path / "table.png")) == 0
    out = capsys.readouterr().out
    assert re.search(rf"^{name}: pose from the board in table.png, RMS 0\.\d+ px", out, re.M), out
    position, look_at = overlay_pose(out)
    truth = cfg.cameras[name]
    axis, true_axis = look_at - position, np.asarray(truth.look_at_m) - truth.position_m
    angle = np.degrees(np.arccos(axis @ true_axis / np.linalg.norm(axis) / np.linalg.norm(true_axis)))
    assert np.linalg.norm(position - truth.position_m) < 0.01 and angle < 0.1  # m, deg


def test_a_rolled_camera_the_config_cannot_hold_is_refused(cfg, tmp_path, capsys):
    upright = Camera.of("ca", cfg.cameras["ca"])
    roll = Rotation.from_euler("z", 2.0, degrees=True).as_matrix()  # about the optical axis
    rolled = Camera("ca", upright.K, upright.dist, roll @ upright.R, roll @ upright.t, upright.size)
    T = board_in_world(*ON_TABLE)
    cv2.imwrite(str(tmp_path / "table.png"), render_board(rolled, T[:3, :3], T[:3, 3], INNER, WORLD_SQUARE_M, 2))
    assert main(world_argv("ca", tmp_path / "table.png")) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "calibration.max_world_rms_px: expected a reprojection RMS" in err
    assert float(re.search(r"rolled ([-+.\d]+) deg", err)[1]) == pytest.approx(-2.0, abs=0.1)


STEREO_SET_SQUARE_M = 0.025  # not published: the same on both sides of the comparison


def numbered_pairs(folder) -> list[tuple]:
    """(left1.jpg, right1.jpg), (left2.jpg, right2.jpg), ...: the pairs are matched by their number."""
    return [(folder / f"left{k}.jpg", folder / f"right{k}.jpg") for k in range(1, 17)]


def opencv_reference(pairs: list[tuple]) -> dict:
    """OpenCV's own calibration of the pairs, as its samples do it: findChessboardCorners with its
    default flags, cornerSubPix 11x11, calibrateCamera per camera, stereoCalibrate with the
    intrinsics fixed; and each pair's worse per-view RMS of the two cameras [px]."""
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001)
    obj = np.zeros((INNER[0] * INNER[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0 : INNER[0], 0 : INNER[1]].T.reshape(-1, 2) * STEREO_SET_SQUARE_M
    corners, fits, per_view = [], [], []
    for side in (0, 1):
        images = [cv2.imread(str(pair[side]), cv2.IMREAD_GRAYSCALE) for pair in pairs]
        found = [cv2.findChessboardCorners(im, INNER, None) for im in images]
        assert all(ok for ok, _ in found)
        corners.append(
            [cv2.cornerSubPix(im, c, (11, 11), (-1, -1), criteria) for im, (_, c) in zip(images, found, strict=True)]
        )
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
            [obj] * len(pairs), corners[side], images[0].shape[::-1], None, None
        )
        fits.append((rms, K, dist))
        projected = [cv2.projectPoints(obj, r, t, K, dist)[0] for r, t in zip(rvecs, tvecs, strict=True)]
        per_view.append(
            [
                np.sqrt(np.mean(np.sum((p - c.reshape(-1, 1, 2)) ** 2, axis=-1)))
                for p, c in zip(projected, corners[side], strict=True)
            ]
        )
    (rms_l, K_l, d_l), (rms_r, K_r, d_r) = fits
    stereo = cv2.stereoCalibrate(
        [obj] * len(pairs), corners[0], corners[1], K_l, d_l, K_r, d_r, (0, 0), flags=cv2.CALIB_FIX_INTRINSIC
    )
    figures = {"ca": rms_l, "cb": rms_r, "stereo": stereo[0], "baseline_m": float(np.linalg.norm(stereo[6]))}
    return figures | {"per_pair_px": np.maximum(*per_view)}


def calibrate_stereo_set(folder, out, *extra: str) -> int:
    left, right = str(folder / "left*.jpg"), str(folder / "right*.jpg")
    argv = ["calibrate", "--camera", "ca", "--images", left, "--pair", "cb", "--pair-images", right]
    argv += ["--stereo-images", left, right, "--square", str(STEREO_SET_SQUARE_M), "--out", str(out)]
    return main([*argv, *extra])


def ttbot_figures(pairs: list[tuple], folder) -> dict[str, float]:
    """`ttbot calibrate` over the pairs (linked into `folder`), its RMS and baseline as written."""
    (folder / "images").mkdir(parents=True)
    for k, (left, right) in enumerate(pairs, 1):
        (folder / "images" / f"left{k}.jpg").symlink_to(left.resolve())
        (folder / "images" / f"right{k}.jpg").symlink_to(right.resolve())
    # the set's pairs are not quite simultaneous: about 5 px of stereo RMS for OpenCV too
    assert calibrate_stereo_set(folder / "images", folder, "--set", "calibration.max_stereo_rms_px=8") == 0
    fs = cv2.FileStorage(str(folder / "ca-cb.yaml"), cv2.FILE_STORAGE_READ)
    figures = {"stereo": fs.getNode("rms").real(), "baseline_m": float(np.linalg.norm(fs.getNode("T").mat()))}
    fs.release()
    for name in ("ca", "cb"):
        fs = cv2.FileStorage(str(folder / f"{name}.yaml"), cv2.FILE_STORAGE_READ)
        figures[name] = fs.getNode("avg_reprojection_error").real()
        fs.release()
    return figures


def test_a_real_stereo_rig_calibrates_as_opencvs_own_calibration_does(shared_data, tmp_path):
    pairs = numbered_pairs(shared_data / "stereo-chessboard")
    reference, ours = opencv_reference(pairs), ttbot_figures(pairs, tmp_path / "all")
    figures = f"ttbot {ours}, OpenCV {reference}"
    assert all(ours[k] <= 1.25 * reference[k] for k in ("ca", "cb", "stereo")), figures
    # OpenCV's 23 px window (11x11) takes in neighbouring corners where the squares are smaller
    # (left15.jpg: 11 px), and its corners there move its baseline: the baselines are compared
    # without the pairs it fits worse than 3 times its median
    per_pair = reference["per_pair_px"]
    sound = [pair for pair, rms in zip(pairs, per_pair, strict=True) if rms <= 3 * np.median(per_pair)]
    assert len(sound) >= 14, figures
    reference, ours = opencv_reference(sound), ttbot_figures(sound, tmp_path / "sound")
    figures = f"ttbot {ours}, OpenCV {reference}"
    assert ours["baseline_m"] == pytest.approx(reference["baseline_m"], rel=0.01), figures
    assert all(ours[k] <= 1.25 * reference[k] for k in ("ca", "cb", "stereo")), figures


def test_a_stereo_rms_above_the_bound_is_refused_and_nothing_written(shared_data, tmp_path, capsys):
    assert calibrate_stereo_set(shared_data / "stereo-chessboard", tmp_path / "out") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "calibration.max_stereo_rms_px: expected a stereo reprojection RMS" in err
    assert not (tmp_path / "out").exists()
