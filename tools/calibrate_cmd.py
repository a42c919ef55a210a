"""`ttbot calibrate`: a set-up's cameras, table and flight model, each printed as a config overlay.

- `ttbot calibrate --camera C --images GLOB --square M --out DIR [--pair C2 --pair-images GLOB
  --stereo-images GLOB_A GLOB_B]`: intrinsics (and a stereo pair's pose) from chessboard images,
  each camera's and the pair's RMS printed; one above its bound (calibration.max_*_rms_px) is one
  error and nothing is written. Images sort by their numbers (left2 before left10).
- `ttbot calibrate --camera C --world-image IMG --square M --board-origin X,Y,Z [--board-rpy R,P,Y]
  [--calibration-file YAML]`: the camera's pose in the world (table) frame from one image of a
  board laid at a known pose, printed as position_m and look_at_m; CameraConfig holds no roll,
  so the roll dropped and the RMS without it are printed, and refused above the bound.
- `ttbot calibrate table FILE...`: the table's surface plane, restitution and net from recorded
  flights' bounces (app/tracking/table_fit.py).
- `ttbot calibrate flight FILE... [--spins CSV] [--fit KEYS]`: the flight model's constants
  fitted to recorded flights (app/tracking/flight_fit.py), with the table of the config.
- `ttbot calibrate tracker FILE... [--plane-y M]`: the tracker's spin prior for the set-up's
  balls (app/tracking/spin_prior.py), with the table and flight model of the config (give it
  the overlays of the two above with --config).

Chessboard input that cannot calibrate (no or unreadable images, the board in fewer than three
views, a bad --pattern or --square, stereo sets of unequal numbers) is one error line and exit
status 2. Recorded files are CSV t,x,y,z (recorded.py); bad rows are skipped and counted on
stderr, a file with too few usable rows is skipped and named, and no usable file at all is one
error line and exit status 2.
"""

from __future__ import annotations

import argparse
import glob
import itertools
import re
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ttbot.config import config_dir
from ttbot.errors import ConfigError, Described
from ttbot.perception.camera import Camera, read_calibration, write_calibration
from ttbot.perception.chessboard import (
    MIN_VIEWS,
    Intrinsics,
    StereoPose,
    board_in_world,
    calibrate_intrinsics,
    calibrate_stereo,
    find_corners,
    world_pose,
)
from ttbot.settings import Config
from ttbot.tracking.flight_fit import BOUNDS, fit_flights
from ttbot.tracking.recorded import Recorded, RowCounts, read_flights, read_spins
from ttbot.tracking.spin_prior import CANDIDATES_RADPS, HORIZON_S, MIN_SCORED, choose_spin_prior
from ttbot.tracking.table_fit import calibrate_table, has_net, overlay

MIN_ROWS = 10  # a recorded file with fewer usable rows is no flight
MAX_FIT_FLIGHTS = 300  # the flight fit takes the first this many (its cost grows with them)


class _Counted:
    """An iterable that counts what went through it."""

    def __init__(self, items: Iterator) -> None:
        self.items, self.n = items, 0

    def __iter__(self):
        for item in self.items:
            self.n += 1
            yield item


FLIGHT_KEYS = ",".join(("k_d", "k_m", "lift_saturation_s", "friction"))


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser(
        "calibrate", parents=[common], help="calibrate cameras (chessboards), the table or the flight model (flights)"
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION")
    table = actions.add_parser(
        "table", parents=[common], help="the table's surface plane from recorded flights' bounces (prints the overlay)"
    )
    table.add_argument("files", nargs="+", type=Path, metavar="FILE", help="recorded flights, CSV t,x,y,z")
    flight = actions.add_parser(
        "flight", parents=[common], help="the flight model's constants fitted to recorded flights (prints the overlay)"
    )
    flight.add_argument("files", nargs="+", type=Path, metavar="FILE", help="recorded flights, CSV t,x,y,z")
    flight.add_argument("--spins", type=Path, metavar="CSV", help="measured spins: file,wx,wy,wz [rad/s] per flight")
    flight.add_argument(
        "--fit",
        default=FLIGHT_KEYS,
        metavar="KEYS",
        help=f"constants to fit, of {', '.join(BOUNDS)} (default {FLIGHT_KEYS})",
    )
    tracker = actions.add_parser(
        "tracker", parents=[common], help="the tracker's spin prior chosen on recorded flights (prints the overlay)"
    )
    tracker.add_argument("files", nargs="+", type=Path, metavar="FILE", help="recorded flights, CSV t,x,y,z")
    tracker.add_argument(
        "--plane-y", type=float, metavar="M", help="hitting plane the flights are scored at (default: the config's)"
    )
    p.add_argument("--camera", help="camera name, e.g. ca")
    p.add_argument("--images", help="glob of that camera's chessboard images")
    p.add_argument("--pair", help="second camera of a stereo pair, e.g. cb")
    p.add_argument("--pair-images", help="glob of the second camera's chessboard images (its intrinsics)")
    p.add_argument(
        "--stereo-images",
        nargs=2,
        metavar=("GLOB_A", "GLOB_B"),
        help="globs of simultaneous views of one board by both cameras, in the same order (the pose)",
    )
    p.add_argument("--pattern", default="9x6", help="inner corners, columns x rows, not as many of each (default 9x6)")
    p.add_argument("--square", type=float, metavar="M", help="square size [m]")
    p.add_argument("--stereo-square", type=float, metavar="M", help="square size of the stereo board [m]")
    p.add_argument("--out", type=Path, metavar="DIR", help="folder for the OpenCV YAML files")
    p.add_argument(
        "--world-image", metavar="IMG", help="one image of a board laid at a known pose: the camera's pose in the world"
    )
    p.add_argument(
        "--board-origin",
        metavar="X,Y,Z",
        help="the world position of the board's corner 0 [m]: seen face on with its rows horizontal, the top left "
        "inner corner if that corner's square is dark, else the bottom right (--board-origin=-0.3,... for a minus)",
    )
    p.add_argument(
        "--board-rpy",
        default="0,0,0",
        metavar="R,P,Y",
        help="the board's face-up frame (x along its first column, y along its first row, z out of its face) "
        "turned about the world's x, y, z [deg] (default 0,0,0: face up, its first row along the world's y)",
    )
    p.add_argument(
        "--calibration-file", metavar="YAML", help="the camera's intrinsics for --world-image (default: the config's)"
    )
    return {
        "calibrate": run,
        "calibrate table": run_table,
        "calibrate flight": run_flight,
        "calibrate tracker": run_tracker,
    }


def _flights(paths: list[Path], spins: dict[str, np.ndarray] | None = None) -> Iterator[Recorded]:
    """The recorded flights of the files (a file of several is cut at its gaps), read as they
    are used; what was skipped is said on stderr, and no flight at all is one error."""
    found = 0
    for path in paths:
        counts = RowCounts()
        try:
            for flight in read_flights(path, counts, None if spins is None else spins.get(Path(path).name), MIN_ROWS):
                found += 1
                yield flight
        except ConfigError as err:
            print(f"ttbot calibrate: skipped {err}", file=sys.stderr)
            continue
        if counts.skipped:
            print(f"ttbot calibrate: {path}: {counts.describe()}", file=sys.stderr)
    if not found:
        raise ConfigError(", ".join(map(str, paths)), "files", f"a recorded flight of {MIN_ROWS} rows or more", "none")


def run_table(args: argparse.Namespace, cfg: Config) -> int:
    flights = _Counted(_flights(args.files))
    fit = calibrate_table(flights, cfg.physics.table, cfg.physics.ball.radius_m)
    if fit is None:
        raise ConfigError(
            ", ".join(map(str, args.files)),
            "bounces",
            "three table contacts or more",
            f"fewer in {flights.n} flights",
        )
    slope = "level" if fit.slope == (0.0, 0.0) else f"slope dz/dx {fit.slope[0]:+.5f}, dz/dy {fit.slope[1]:+.5f}"
    print(
        f"# {flights.n} flights, {fit.contacts} contacts ({fit.rejected} rejected): "
        f"surface at z = {fit.z0_m:+.4f} m ({slope}), scatter {fit.residual_m * 1000:.1f} mm; "
        f"restitution {fit.restitution:.3f} (spread {fit.restitution_spread:.3f}); "
        f"{fit.below_net} of {fit.net_crossings} flights crossed y = 0 under the tape: "
        f"{'a net' if has_net(fit) else 'no net'}"
    )
    print(overlay(fit))
    return 0


def run_flight(args: argparse.Namespace, cfg: Config) -> int:
    keys = tuple(k.strip() for k in args.fit.split(",") if k.strip())
    unknown = [k for k in keys if k not in BOUNDS]
    if unknown or not keys:
        raise ConfigError("--fit", "", f"constants among {', '.join(BOUNDS)}", args.fit)
    spins = read_spins(args.spins) if args.spins else None
    flights = list(itertools.islice(_flights(args.files, spins), MAX_FIT_FLIGHTS))
    if spins is not None and any(f.spin is None for f in flights):
        missing = [f.name for f in flights if f.spin is None]
        raise ConfigError(str(args.spins), "file", f"a spin for every flight ({len(missing)} missing)", missing[:3])
    fit = fit_flights(flights, cfg.physics, keys, use_measured_spins=spins is not None)
    if fit is None:
        raise ConfigError(", ".join(map(str, args.files)), "files", "three flights of 15 samples or more", len(flights))
    errors = ", ".join(f"{k} {v:.5g} +- {fit.errors[k]:.2g}" for k, v in fit.constants.items())
    print(
        f"# {fit.flights} flights fitted ({len(fit.rejected)} left out: the model with these constants does not follow "
        f"them; {len(fit.too_short)} too short), spins {'measured' if fit.measured_spins else 'fitted per flight'}, "
        f"residual median {fit.rms_median_m * 1000:.1f} mm: {errors}; "
        f"C_L,max {fit.lift_coefficient_max(cfg.physics):.3f}"
    )
    print(fit.overlay())
    return 0


def run_tracker(args: argparse.Namespace, cfg: Config) -> int:
    plane_y = cfg.hitting.plane_y_m if args.plane_y is None else args.plane_y
    if not -3.0 <= plane_y <= 0.0:  # also refuses NaN
        raise ConfigError("--plane-y", "", "a hitting plane between -3 and 0 m", args.plane_y)
    flights = list(itertools.islice(_flights(args.files), MAX_FIT_FLIGHTS))
    choice = choose_spin_prior(flights, cfg.physics, cfg.tracker, plane_y, cfg.hitting.bounces_allowed)
    if choice is None:
        raise ConfigError(
            ", ".join(map(str, args.files)),
            "files",
            f"{MIN_SCORED} flights or more crossing y = {plane_y:g} m with {HORIZON_S * 1000:.0f} ms of track before",
            f"fewer in {len(flights)} flights",
        )
    scores = ", ".join(
        f"{s:g}: {'-' if m is None else f'{m * 100:.2f}'} cm ({choice.beats_config[s]:.0%})"
        for s, m in choice.medians_m.items()
    )
    print(
        f"# {choice.flights} flights scored {HORIZON_S * 1000:.0f} ms before y = {plane_y:g} m; median position error "
        f"by sigma_spin0_radps (share of resamplings better than the config's {cfg.tracker.sigma_spin0_radps:g}): "
        f"{scores}; candidates {', '.join(f'{c:g}' for c in CANDIDATES_RADPS)}"
    )
    print(choice.overlay())
    return 0


def _natural(path: str) -> list:
    """Sort key that puts left2 before left10."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path)]


def _pattern(text: str) -> tuple[int, int]:
    """COLSxROWS inner corners: three or more each, and not a square board, whose numbering would
    turn with it (find_corners)."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    inner = (int(match[1]), int(match[2])) if match else (0, 0)
    if min(inner) < 3 or inner[0] == inner[1]:
        raise ConfigError(
            "ttbot calibrate",
            "--pattern",
            "COLSxROWS inner corners, 3 or more each, not as many rows as columns, e.g. 9x6",
            text,
        )
    return inner


def _size_m(value: float | None, option: str) -> float:
    if value is None or not 0.0 < value < 10.0:  # also refuses NaN
        raise ConfigError("ttbot calibrate", option, "a square size above 0 and below 10 m", value)
    return value


def _numbers(text: str, option: str, meaning: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not np.all(np.isfinite(values)):
        raise ConfigError("ttbot calibrate", option, f"three numbers X,Y,Z: {meaning}", text)
    return values


@dataclass
class _Views:
    """The images of one glob, in natural order (left2 before left10), all of one size, and each
    one's corners (None where the board is not found whole)."""

    pattern: str
    paths: list[str]
    size: tuple[int, int]  # width, height [px]
    corners: list[np.ndarray | None]

    @property
    def found(self) -> list[np.ndarray]:
        return [c for c in self.corners if c is not None]


def _views(pattern: str, option: str, inner: tuple[int, int], seen: dict[str, np.ndarray | None]) -> _Views:
    """The views of a glob; no file, an unreadable one, sizes that differ or the board found in
    fewer than MIN_VIEWS are one error. `seen` keeps each path's corners for the run."""
    paths = sorted(glob.glob(pattern), key=_natural)
    if not paths:
        raise ConfigError(pattern, option, "image files matching the pattern", Described("no files"))
    images = {p: cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in paths}
    bad = [p for p, im in images.items() if im is None]
    if bad:
        unreadable = f"{bad[0]} unreadable ({len(bad)} of {len(paths)})"
        raise ConfigError(pattern, option, "readable images", Described(unreadable))
    sizes = {p: im.shape[::-1] for p, im in images.items()}
    other = next((p for p in paths if sizes[p] != sizes[paths[0]]), None)
    if other is not None:
        (w, h), (w2, h2) = sizes[paths[0]], sizes[other]
        raise ConfigError(
            pattern, option, f"images of one size ({w}x{h} as {paths[0]})", Described(f"{other} {w2}x{h2}")
        )
    for p in paths:
        if p not in seen:
            seen[p] = find_corners(images[p], inner)
    views = _Views(pattern, paths, sizes[paths[0]], [seen[p] for p in paths])
    if len(views.found) < MIN_VIEWS:
        raise ConfigError(
            pattern,
            option,
            f"the {inner[0]}x{inner[1]} board found whole in {MIN_VIEWS} images or more",
            Described(f"{len(views.found)} of {len(paths)}"),
        )
    return views


def _intrinsics(name: str, views: _Views, inner: tuple[int, int], square_m: float, bound_px: float) -> Intrinsics:
    """The camera's intrinsics, printed; above the bound, one error."""
    calib = calibrate_intrinsics(views.found, views.size, inner, square_m)
    worst = int(np.argmax(calib.per_view_px))
    worst_name = Path([p for p, c in zip(views.paths, views.corners, strict=True) if c is not None][worst]).name
    K = calib.K
    print(
        f"{name}: {len(views.found)} of {len(views.paths)} views, RMS {calib.rms_px:.3f} px (worst {worst_name} "
        f"{calib.per_view_px[worst]:.3f} px), fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f}"
    )
    if calib.rms_px > bound_px:
        raise ConfigError(
            views.pattern,
            "calibration.max_intrinsic_rms_px",
            f"a reprojection RMS of at most {bound_px:g} px",
            Described(f"{calib.rms_px:.3f} px for {name} over {len(views.found)} views"),
        )
    return calib


def _stereo(
    args: argparse.Namespace, inner: tuple[int, int], square_m: float, cameras: list, seen: dict, bound_px: float
) -> StereoPose:
    """The pair's pose from simultaneous views (matched by their order), printed; pairs of unequal
    numbers, sizes that are not the cameras', the board seen by both in fewer than MIN_VIEWS
    pairs or an RMS above the bound are one error."""
    globs = " ".join(args.stereo_images)
    counts = [len(glob.glob(g)) for g in args.stereo_images]
    if counts[0] != counts[1]:
        raise ConfigError(
            globs,
            "--stereo-images",
            "as many images of the second camera as of the first (pairs matched by their order)",
            Described(f"{counts[0]} and {counts[1]}"),
        )
    views = [_views(g, "--stereo-images", inner, seen) for g in args.stereo_images]
    sizes = [size for _, size, _ in cameras]
    for side, size in zip(views, sizes, strict=True):
        if side.size != size:
            raise ConfigError(
                side.pattern,
                "--stereo-images",
                f"{size[0]}x{size[1]} images, as the camera's intrinsic views",
                Described(f"{side.size[0]}x{side.size[1]}"),
            )
    pairs = [(ca, cb) for ca, cb in zip(*(v.corners for v in views), strict=True) if ca is not None and cb is not None]
    if len(pairs) < MIN_VIEWS:
        raise ConfigError(
            globs,
            "--stereo-images",
            f"the board found whole by both cameras in {MIN_VIEWS} pairs or more",
            Described(f"{len(pairs)} of {len(views[0].paths)}"),
        )
    pose = calibrate_stereo(pairs, inner, square_m, cameras[0][2], cameras[1][2])
    print(
        f"{args.pair} in {args.camera}'s frame: |T| {np.linalg.norm(pose.T):.4f} m, {pose.views} of "
        f"{len(views[0].paths)} pairs, RMS {pose.rms_px:.3f} px"
    )
    if pose.rms_px > bound_px:
        raise ConfigError(
            globs,
            "calibration.max_stereo_rms_px",
            f"a stereo reprojection RMS of at most {bound_px:g} px",
            Described(f"{pose.rms_px:.3f} px for {args.camera}-{args.pair} over {pose.views} pairs"),
        )
    return pose


def run(args: argparse.Namespace, cfg: Config) -> int:
    """Intrinsics of a camera (and of its --pair, and the pair's pose); every figure is printed and
    checked before any file is written."""
    if args.world_image:
        return run_world(args, cfg)
    missing = [f"--{k}" for k in ("camera", "images", "square", "out") if getattr(args, k) is None]
    if missing:
        raise ConfigError(
            "ttbot calibrate",
            "",
            "table FILE..., flight FILE..., --camera --images --square --out, or --camera --world-image --board-origin",
            f"no {', '.join(missing)}",
        )
    inner = _pattern(args.pattern)
    square = _size_m(args.square, "--square")
    if args.pair and (not args.pair_images or not args.stereo_images):
        raise ConfigError(
            "ttbot calibrate", "--pair", "--pair-images and --stereo-images with it", "one of them missing"
        )
    stereo_square = square if args.stereo_square is None else _size_m(args.stereo_square, "--stereo-square")
    bounds, seen = cfg.calibration, {}
    views = _views(args.images, "--images", inner, seen)
    cameras = [(args.camera, views.size, _intrinsics(args.camera, views, inner, square, bounds.max_intrinsic_rms_px))]
    if args.pair:
        views = _views(args.pair_images, "--pair-images", inner, seen)
        cameras.append(
            (args.pair, views.size, _intrinsics(args.pair, views, inner, square, bounds.max_intrinsic_rms_px))
        )
        pose = _stereo(args, inner, stereo_square, cameras, seen, bounds.max_stereo_rms_px)
    print("# config overlay:")
    for name, size, calib in cameras:
        out = args.out / f"{name}.yaml"
        write_calibration(out, calib.K, calib.dist, size, calib.rms_px)
        print(f'[cameras.{name}]\ncalibration_file = "{out}"')
    if args.pair:
        stereo = args.out / f"{args.camera}-{args.pair}.yaml"
        fs = cv2.FileStorage(str(stereo), cv2.FILE_STORAGE_WRITE)
        fs.write("R", pose.R)
        fs.write("T", pose.T.reshape(3, 1))
        fs.write("rms", pose.rms_px)
        fs.release()
        print(f"# {args.pair}'s pose in {args.camera}'s frame (x_b = R x_a + T): {stereo}")
    return 0


def run_world(args: argparse.Namespace, cfg: Config) -> int:
    """The camera's pose in the world from one image of a board laid at a known pose."""
    if args.camera not in cfg.cameras:
        raise ConfigError(
            "ttbot calibrate", "--camera", f"a camera of [cameras] ({', '.join(cfg.cameras)})", args.camera
        )
    if args.board_origin is None:
        raise ConfigError("ttbot calibrate", "--board-origin", "X,Y,Z of the board's corner 0 with --world-image", None)
    inner = _pattern(args.pattern)
    if sum(inner) % 2 == 0:
        raise ConfigError(
            "ttbot calibrate",
            "--pattern",
            "an even and an odd number of inner corners (corner 0 is known by the squares' colours)",
            args.pattern,
        )
    square = _size_m(args.square, "--square")
    origin = _numbers(args.board_origin, "--board-origin", "the board's corner 0 in the world [m]")
    rpy = _numbers(args.board_rpy, "--board-rpy", "the board's roll, pitch, yaw about the world's x, y, z [deg]")
    camera = cfg.cameras[args.camera]
    if args.calibration_file:
        K, dist = read_calibration(Path(args.calibration_file))
    else:
        intrinsics = Camera.of(args.camera, camera, config_dir())
        K, dist = intrinsics.K, intrinsics.dist
    path = str(args.world_image)
    image = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ConfigError(path, "--world-image", "a readable image", Described("unreadable or no such file"))
    if image.shape[::-1] != (camera.width, camera.height):
        raise ConfigError(
            path,
            "--world-image",
            f"a {camera.width}x{camera.height} image (cameras.{args.camera}.width, height)",
            Described(f"{image.shape[1]}x{image.shape[0]}"),
        )
    corners = find_corners(image, inner)
    if corners is None:
        raise ConfigError(path, "--world-image", f"the {inner[0]}x{inner[1]} board found whole", Described("not found"))
    pose = world_pose(args.camera, camera, K, dist, corners, inner, square, board_in_world(origin, rpy))
    print(
        f"{args.camera}: pose from the board in {Path(path).name}, RMS {pose.rms_px:.3f} px; the config holds no roll: "
        f"the camera is rolled {pose.roll_deg:+.2f} deg from upright, RMS {pose.upright_rms_px:.3f} px without it"
    )
    bound = cfg.calibration.max_world_rms_px
    if pose.rms_px > bound:
        raise ConfigError(
            path,
            "calibration.max_world_rms_px",
            f"a reprojection RMS of at most {bound:g} px",
            Described(f"{pose.rms_px:.3f} px"),
        )
    if pose.upright_rms_px > bound:
        raise ConfigError(
            path,
            "calibration.max_world_rms_px",
            f"a reprojection RMS of at most {bound:g} px with the pose a camera's config holds (upright, no roll)",
            Described(f"{pose.upright_rms_px:.3f} px: the camera is rolled {pose.roll_deg:+.2f} deg about its axis"),
        )
    print(f"# config overlay:\n[cameras.{args.camera}]")
    print(f"position_m = [{', '.join(f'{v:.4f}' for v in pose.position_m)}]")
    print(f"look_at_m = [{', '.join(f'{v:.4f}' for v in pose.look_at_m)}]")
    return 0
