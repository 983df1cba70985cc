"""OpenCV BM / SGBM baselines on a synthetic pair with known disparity and a real KITTI frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from svs_model.errors import SVSError
from svs_model.eval.baselines import default_num_disparities, opencv_disparity
from svs_model.eval.stereo_protocol import evaluate_stereo_frames
from svs_model.io_utils import read_image_rgb, read_kitti_disparity

TRUE_DISPARITY_PX = 12


def _shifted_pair(height=96, width=320, disparity=TRUE_DISPARITY_PX, seed=0):
    """left(x) = right(x - d): a textured plane at constant disparity d."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (height, width + disparity, 3), dtype=np.uint8)
    base = cv2.GaussianBlur(base, (0, 0), 1.0)
    left = np.ascontiguousarray(base[:, :width])
    right = np.ascontiguousarray(base[:, disparity:disparity + width])
    return left, right


def test_default_num_disparities():
    assert default_num_disparities(1242) == 160
    assert default_num_disparities(320) == 48
    assert default_num_disparities(64) == 16
    assert all(default_num_disparities(w) % 16 == 0 for w in range(16, 3000, 37))


@pytest.mark.parametrize("method", ["bm", "sgbm"])
def test_recovers_known_disparity(method):
    left, right = _shifted_pair()
    disp = opencv_disparity(left, right, method=method)
    assert disp.shape == left.shape[:2] and disp.dtype == np.float32
    nd = default_num_disparities(left.shape[1])
    interior = disp[10:-10, nd + 10:-10]
    ok = interior >= 0
    assert ok.mean() > 0.9
    assert np.median(interior[ok]) == pytest.approx(TRUE_DISPARITY_PX, abs=0.25)
    assert np.mean(np.abs(interior[ok] - TRUE_DISPARITY_PX) < 1.0) > 0.95
    assert ((disp >= 0) | (disp == -1)).all()  # "no estimate" is exactly -1


def test_num_disparities_is_rounded_and_bad_input_rejected():
    left, right = _shifted_pair()
    disp = opencv_disparity(left, right, "sgbm", num_disparities=20)  # -> 32
    assert np.nanmax(disp) < 32
    with pytest.raises(SVSError, match="differ"):
        opencv_disparity(left, right[:, :-1])
    with pytest.raises(SVSError, match="uint8"):
        opencv_disparity(left.astype(np.float32), right)
    with pytest.raises(SVSError, match="method"):
        opencv_disparity(left, right, method="sad")
    with pytest.raises(SVSError, match="width"):
        opencv_disparity(left, right, num_disparities=320)


@pytest.mark.parametrize("method, d1_range", [("sgbm", (3.0, 25.0)), ("bm", (5.0, 35.0))])
def test_real_kitti2015_d1_is_plausible(real_data, method, d1_range):
    frame = real_data / "kitti2015" / "000000_10"
    if not frame.is_dir():
        pytest.skip(f"{frame} not found")
    left = read_image_rgb(frame / "image_2.png")
    right = read_image_rgb(frame / "image_3.png")
    disp_gt, valid = read_kitti_disparity(frame / "disp_occ_0.png")
    disp = opencv_disparity(left, right, method=method)
    r = evaluate_stereo_frames({"000000_10": disp}, {"000000_10": (disp_gt, valid, None)})
    # measured: SGBM 12.8 % (density 81 %), BM 15.3 % (density 42 %)
    assert d1_range[0] < r["d1_all"] < d1_range[1]
    assert 30.0 < r["density"] <= 100.0
    assert r["epe"] < 5.0
