"""`hurohil sweep`: one experiment over a grid of plant parameters, seeds and run flags."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from tools.cmd_sweep import Point, grid

REPO = Path(__file__).resolve().parents[1]
SWEEP = [sys.executable, "-m", "tools.cli", "sweep"]


def test_the_grid_crosses_every_axis_in_the_order_given():
    pts = grid([("angle_deg", 5), ("rate_deg_s", 2.5), ("angle_deg", 8), ("angle_deg", 5)], [0, 1],
               ["", "--no-compensation"])
    assert len(pts) == 2 * 1 * 2 * 2                       # a repeated value counts once
    assert pts[0] == Point((("angle_deg", 5), ("rate_deg_s", 2.5)), 0, "")
    assert pts[-1] == Point((("angle_deg", 8), ("rate_deg_s", 2.5)), 1, "--no-compensation")
    assert grid([], [0], [""]) == [Point((), 0, "")]
    name = Point((("force_n", [12.0, 0.0, 0.0]),), 3, "--mass-scale 1.1").name(7)
    assert name == "p007-force_n=12,0,0-seed=3-mass-scale_1.1"


def test_the_sweep_plot_takes_numbers_categories_gaps_and_booleans(tmp_path):
    from tools.cmd_sweep import plot_sweep
    rows = [{"point": f"p{i}", "params": {"angle_deg": a}, "seed": 0, "variant": v, "returncode": 0,
             "metrics": None if (a, v) == (8, "") else {"zmp_x_err_rms_mm": a / 10, "fell": v != ""}}
            for i, (a, v) in enumerate([(5, ""), (5, "--no-compensation"), (8, ""), (8, "--no-compensation")])]
    png = plot_sweep(tmp_path / "a.png", "tilt-board", rows, ["zmp_x_err_rms_mm", "fell"])
    assert png.stat().st_size > 10_000
    by_variant = [dict(r, params={}) for r in rows]                     # only the variant varies
    assert plot_sweep(tmp_path / "b.png", "tilt-board", by_variant, ["fell"]).stat().st_size > 5_000


@pytest.mark.parametrize("flags, says", [
    (["--param", "angle=3"], "no parameter(s) ['angle']"),
    (["--variant=--no-such-flag"], "unrecognized arguments: --no-such-flag"),
    (["--seed", "zero"], "seeds are whole numbers"),
    (["--jobs", "0"], "--jobs must be at least 1"),
])
def test_a_bad_axis_is_one_line_before_any_point_runs(tmp_path, flags, says):
    proc = subprocess.run(SWEEP + ["tilt-board", "--out", str(tmp_path / "sw"), *flags], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    err = [ln for ln in proc.stderr.splitlines() if not ln.startswith("pybullet build time")]
    assert len(err) == 1 and says in err[0], proc.stderr
    assert not (tmp_path / "sw").exists()


@pytest.mark.slow
def test_a_sweep_over_seeds_runs_each_point_and_tabulates_them(tmp_path):
    """Two points at once (--jobs 2), then one of them alone: lockstep gives it the same metrics."""
    out = tmp_path / "sw"
    proc = subprocess.run(SWEEP + ["stand", "--seed", "0,1", "--duration", "1.5", "--out", str(out), "--no-progress",
                                   "--jobs", "2", "--plot", "zmp_fsr_vs_truth_rms_mm", "--plot", "no_such_metric"],
                          cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    swept = json.loads((out / "sweep.json").read_text())
    assert [p["seed"] for p in swept["points"]] == [0, 1] and not swept["interrupted"]
    for p in swept["points"]:
        assert p["returncode"] == 0 and p["metrics"]["sim_s"] == pytest.approx(1.5, abs=0.01)
        assert (out / p["point"] / "trace.blf").stat().st_size > 10_000
    fsr = [p["metrics"]["zmp_fsr_vs_truth_rms_mm"] for p in swept["points"]]
    assert fsr[0] != fsr[1]                                 # another build of the plant, another run
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert [r["seed"] for r in rows] == ["0", "1"]
    assert [float(r["zmp_fsr_vs_truth_rms_mm"]) for r in rows] == pytest.approx(fsr)
    assert "hurohil sweep stand: 2 points" in proc.stdout
    assert (out / "sweep.png").stat().st_size > 10_000                  # the known metric, drawn
    assert "no point has no_such_metric in its metrics.json" in proc.stderr
    alone = subprocess.run(SWEEP + ["stand", "--seed", "1", "--duration", "1.5", "--out", str(tmp_path / "one"),
                                    "--no-progress"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert alone.returncode == 0, alone.stderr[-2000:]
    one = json.loads((tmp_path / "one" / "sweep.json").read_text())["points"][0]["metrics"]
    two = swept["points"][1]["metrics"]
    for key in ("zmp_x_err_rms_mm", "zmp_y_err_rms_mm", "zmp_fsr_vs_truth_rms_mm", "yaw_moment_peak_kgcm2s2"):
        assert one[key] == two[key], key
