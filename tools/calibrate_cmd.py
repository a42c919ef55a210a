"""`ttbot calibrate`: a set-up's cameras, table and flight model, each printed as a config overlay.

- `ttbot calibrate --camera ...`: intrinsics (and a stereo pair's extrinsics) from chessboard images.
- `ttbot calibrate table FILE...`: the table's surface plane, restitution and net from recorded
  flights' bounces (app/tracking/table_fit.py).
- `ttbot calibrate flight FILE... [--spins CSV] [--fit KEYS]`: the flight model's constants
  fitted to recorded flights (app/tracking/flight_fit.py), with the table of the config.
- `ttbot calibrate tracker FILE... [--plane-y M]`: the tracker's spin prior for the set-up's
  balls (app/tracking/spin_prior.py), with the table and flight model of the config (give it
  the overlays of the two above with --config).

Recorded files are CSV t,x,y,z (recorded.py); bad rows are skipped and counted on stderr, a
file with too few usable rows is skipped and named, and no usable file at all is one error
line and exit status 2.
"""

from __future__ import annotations

import argparse
import glob
import itertools
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from ttbot.errors import ConfigError
from ttbot.perception.camera import write_calibration
from ttbot.perception.chessboard import calibrate_intrinsics, calibrate_stereo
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
    p.add_argument("--pattern", default="9x6", help="inner corners, columns x rows (default 9x6)")
    p.add_argument("--square", type=float, metavar="M", help="square size [m]")
    p.add_argument("--stereo-square", type=float, metavar="M", help="square size of the stereo board [m]")
    p.add_argument("--out", type=Path, metavar="DIR", help="folder for the OpenCV YAML files")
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


def _images(pattern: str) -> list[np.ndarray]:
    paths = sorted(glob.glob(pattern))
    images = [cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in paths]
    if not paths or any(im is None for im in images):
        raise ConfigError(
            pattern, "", "readable images", f"{len(paths)} files, some unreadable" if paths else "no files"
        )
    return images


def run(args: argparse.Namespace, cfg: Config) -> int:
    missing = [f"--{k}" for k in ("camera", "images", "square", "out") if getattr(args, k) is None]
    if missing:
        raise ConfigError(
            "ttbot calibrate",
            "",
            "table FILE..., flight FILE..., or --camera --images --square --out",
            f"no {', '.join(missing)}",
        )
    try:
        cols, rows = (int(x) for x in args.pattern.lower().split("x"))
    except ValueError:
        raise ConfigError("--pattern", "", "COLSxROWS inner corners, e.g. 9x6", args.pattern) from None
    inner = (cols, rows)
    images = _images(args.images)
    try:
        first = calibrate_intrinsics(images, inner, args.square)
    except ValueError as err:
        raise ConfigError(args.images, "", "chessboard images", str(err)) from None
    out = args.out / f"{args.camera}.yaml"
    write_calibration(out, first.K, first.dist, images[0].shape[::-1], first.rms_px)
    print(
        f"{args.camera}: {first.views} views, RMS {first.rms_px:.3f} px, fx {first.K[0, 0]:.2f} fy {first.K[1, 1]:.2f} "
        f"cx {first.K[0, 2]:.2f} cy {first.K[1, 2]:.2f} -> {out}"
    )
    print(f'# config overlay:\n[cameras.{args.camera}]\ncalibration_file = "{out}"')
    if args.pair:
        if not args.pair_images or not args.stereo_images:
            raise ConfigError("--pair", "", "--pair-images and --stereo-images with it", "one of them missing")
        second_images = _images(args.pair_images)
        view_a, view_b = _images(args.stereo_images[0]), _images(args.stereo_images[1])
        try:
            second = calibrate_intrinsics(second_images, inner, args.square)
            pose = calibrate_stereo(view_a, view_b, inner, args.stereo_square or args.square, first, second)
        except ValueError as err:
            raise ConfigError(args.pair_images, "", "chessboard image pairs", str(err)) from None
        out_b = args.out / f"{args.pair}.yaml"
        write_calibration(out_b, second.K, second.dist, second_images[0].shape[::-1], second.rms_px)
        stereo = args.out / f"{args.camera}-{args.pair}.yaml"
        fs = cv2.FileStorage(str(stereo), cv2.FILE_STORAGE_WRITE)
        fs.write("R", pose.R)
        fs.write("T", pose.T.reshape(3, 1))
        fs.write("rms", pose.rms_px)
        fs.release()
        print(
            f"{args.pair} in {args.camera}'s frame: |T| {np.linalg.norm(pose.T):.4f} m, {pose.views} pairs, "
            f"RMS {pose.rms_px:.3f} px -> {stereo}"
        )
        print(f'[cameras.{args.pair}]\ncalibration_file = "{out_b}"')
    return 0
