"""The road-height readout (``svs_model.eval.road``) on a flat road made here."""

from __future__ import annotations

import numpy as np
import pytest

from svs_model.camera import kitti_default_camera
from svs_model.eval.road import main, road_heights


def _road_depth(cam, height_m: float) -> np.ndarray:
    """Depth of a level road ``height_m`` below the camera (rows below the horizon), else 0."""
    rows = (np.arange(cam.height)[:, None] - cam.cy) / cam.fy
    depth = np.where(rows > 0, height_m / np.where(rows > 0, rows, 1), 0.0)
    return np.repeat(depth, cam.width, 1).astype(np.float32)


def test_road_heights_follow_the_predicted_scale():
    cam = kitti_default_camera()
    gt = _road_depth(cam, 1.65)
    exact = road_heights(gt, gt, cam)
    assert [b["height_gt_m"] for b in exact] == pytest.approx([1.65] * 3, abs=1e-6)
    assert [b["height_pred_m"] for b in exact] == pytest.approx([1.65] * 3, abs=1e-6)
    assert all(b["n"] > 100 for b in exact)
    near = road_heights(0.8 * gt, gt, cam)  # everything 20 % too near: the road rises by 20 %
    assert [b["height_pred_m"] for b in near] == pytest.approx([1.32] * 3, abs=1e-6)
    ramp = road_heights(gt * (1 - gt / 100), gt, cam)  # further = too near: a ramp
    heights = [b["height_pred_m"] for b in ramp]
    assert heights[0] > heights[1] > heights[2]


def test_road_cli_refuses_a_bad_folder(tmp_path, capsys):
    # the old entry point (python -m svs_model.eval.road) warns, then runs as before
    assert main(["--checkpoint", "tiny-e2e", "--root", str(tmp_path / "none")]) == 2
    warning, error = capsys.readouterr().err.splitlines()
    assert "deprecated; run `svs road`" in warning and error.startswith("error: ")


def test_svs_road_is_a_subcommand_with_one_error_line(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    svs = Path(sys.executable).parent / "svs"
    done = subprocess.run([str(svs), "road", "--checkpoint", "tiny-e2e", "--root", str(tmp_path / "none")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stderr.startswith("error: ") and len(done.stderr.splitlines()) == 1
    assert "road" in subprocess.run([str(svs), "--help"], capture_output=True, text=True, timeout=60).stdout
