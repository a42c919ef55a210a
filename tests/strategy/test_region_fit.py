"""Fitting the landing region to observed landing points (paper Fig. 6)."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path as PolyPath

from ttbot.strategy.region_fit import fit_region
from ttbot.tools.cli import main


def observed(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    core = np.column_stack([rng.normal(1.9, 0.18, 980), rng.normal(0.4, 0.08, 980)])  # dense about (1.9, 0.4)
    stray = np.column_stack([rng.uniform(0.5, 3.0, 20), rng.uniform(-0.5, 1.3, 20)])  # 2 % wild landings
    return np.vstack([core, stray])


def test_the_fitted_region_holds_the_wanted_share_and_excludes_the_strays():
    points = observed()
    fit = fit_region(points, coverage=0.97)
    inside = PolyPath(fit.vertices).contains_points(points, radius=1e-9)
    assert 0.97 <= fit.coverage <= 0.975
    assert inside.mean() >= 0.965  # points on the boundary count as inside in the fit
    assert inside[980:].mean() < 0.5  # most wild landings are left out
    assert fit.p_oo == pytest.approx([1.9, 0.4], abs=0.05)  # the density peak


def test_peeling_gives_a_smaller_region_than_the_plain_hull():
    points = observed(1)
    assert fit_region(points, 0.97).area < 0.5 * fit_region(points, 1.0).area


def test_region_fit_command_prints_loadable_toml(tmp_path, capsys):
    csv = tmp_path / "landings.csv"
    csv.write_text("Y,Z\n" + "\n".join(f"{y:.4f},{z:.4f}" for y, z in observed(2)))
    plot = tmp_path / "fig6.png"
    assert main(["region", "fit", str(csv), "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    overlay = tmp_path / "region.toml"
    overlay.write_text(out)
    assert main(["cid", "1.9", "0.4", "--config", str(overlay)]) == 0
    assert plot.stat().st_size > 10_000


def test_region_fit_rejects_a_file_without_the_columns(tmp_path, capsys):
    csv = tmp_path / "bad.csv"
    csv.write_text("a,b\n1,2\n")
    assert main(["region", "fit", str(csv)]) == 2
    assert "expected a header Y,Z or x,y" in capsys.readouterr().err
