"""`ttbot calibrate`: intrinsics (and a stereo pair's extrinsics) from chessboard images."""

from __future__ import annotations

import argparse
import glob
from pathlib import Path

import cv2
import numpy as np

from app.config import Config
from app.errors import ConfigError
from app.perception.camera import write_calibration
from app.perception.chessboard import calibrate_intrinsics, calibrate_stereo


def register(sub, common: argparse.ArgumentParser) -> dict:
    p = sub.add_parser("calibrate", parents=[common], help="calibrate cameras from chessboard images")
    p.add_argument("--camera", required=True, help="camera name, e.g. ca")
    p.add_argument("--images", required=True, help="glob of that camera's chessboard images")
    p.add_argument("--pair", help="second camera of a stereo pair, e.g. cb")
    p.add_argument("--pair-images", help="glob of the second camera's chessboard images (its intrinsics)")
    p.add_argument(
        "--stereo-images",
        nargs=2,
        metavar=("GLOB_A", "GLOB_B"),
        help="globs of simultaneous views of one board by both cameras, in the same order (the pose)",
    )
    p.add_argument("--pattern", default="9x6", help="inner corners, columns x rows (default 9x6)")
    p.add_argument("--square", type=float, required=True, metavar="M", help="square size [m]")
    p.add_argument("--stereo-square", type=float, metavar="M", help="square size of the stereo board [m]")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for the OpenCV YAML files")
    return {"calibrate": run}


def _images(pattern: str) -> list[np.ndarray]:
    paths = sorted(glob.glob(pattern))
    images = [cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in paths]
    if not paths or any(im is None for im in images):
        raise ConfigError(
            pattern, "", "readable images", f"{len(paths)} files, some unreadable" if paths else "no files"
        )
    return images


def run(args: argparse.Namespace, cfg: Config) -> int:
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
