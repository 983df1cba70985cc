"""Metrics and protocols against hand-worked arrays and literal ports of the devkit loops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from svs_model.colormaps import colorize_depth, colorize_disparity, colorize_scalar
from svs_model.errors import SVSError
from svs_model.eval.depth_protocol import CAPS, crop_mask, depth_metrics, evaluate_depth_frames
from svs_model.eval.metrics import (
    KITTI_ERROR_LUT,
    d1_counts,
    d1_from_counts,
    depth_errors,
    disp_error_image,
    epe,
    psnr,
)
from svs_model.eval.stereo_protocol import evaluate_stereo_frames, interpolate_background

# ------------------------------------------------------------------ depth errors


def test_depth_errors_hand_worked():
    gt = np.array([2.0, 4.0, 10.0, 10.0])
    pred = np.array([1.0, 4.0, 15.0, 19.0])
    # ratios max(gt/pred, pred/gt) = 2, 1, 1.5, 1.9
    m = depth_errors(gt, pred)
    assert m["abs_rel"] == pytest.approx((0.5 + 0 + 0.5 + 0.9) / 4)
    assert m["sq_rel"] == pytest.approx((1 / 2 + 0 + 25 / 10 + 81 / 10) / 4)
    assert m["rmse"] == pytest.approx(math.sqrt((1 + 0 + 25 + 81) / 4))
    logs = [math.log(2), 0.0, math.log(1.5), math.log(1.9)]
    assert m["rmse_log"] == pytest.approx(math.sqrt(sum(x * x for x in logs) / 4))
    assert (m["a1"], m["a2"], m["a3"]) == pytest.approx((0.25, 0.5, 0.75))


def _depth_errors_loop(gt, pred):
    """Independent, loop-based re-computation of the seven metrics."""
    n = len(gt)
    out = dict(abs_rel=0.0, sq_rel=0.0, se=0.0, sl=0.0, a1=0, a2=0, a3=0)
    for g, p in zip(gt.tolist(), pred.tolist(), strict=True):
        out["abs_rel"] += abs(g - p) / g / n
        out["sq_rel"] += (g - p) ** 2 / g / n
        out["se"] += (g - p) ** 2 / n
        out["sl"] += (math.log(g) - math.log(p)) ** 2 / n
        r = max(g / p, p / g)
        out["a1"] += (r < 1.25) / n
        out["a2"] += (r < 1.5625) / n
        out["a3"] += (r < 1.953125) / n
    return dict(abs_rel=out["abs_rel"], sq_rel=out["sq_rel"], rmse=math.sqrt(out["se"]),
                rmse_log=math.sqrt(out["sl"]), a1=out["a1"], a2=out["a2"], a3=out["a3"])


def test_depth_errors_match_loop(rng):
    gt = rng.uniform(1, 80, 500)
    pred = gt * rng.uniform(0.5, 2.0, 500)
    assert depth_errors(gt, pred) == pytest.approx(_depth_errors_loop(gt, pred))


def test_depth_errors_reject_bad_input():
    with pytest.raises(SVSError):
        depth_errors(np.array([]), np.array([]))
    with pytest.raises(SVSError):
        depth_errors(np.array([1.0, 0.0]), np.array([1.0, 1.0]))
    with pytest.raises(SVSError):
        depth_errors(np.array([1.0]), np.array([1.0, 2.0]))


# ------------------------------------------------------------------ crops, caps


def test_garg_and_eigen_crops_use_int_of_products():
    h, w = 375, 1242
    garg = crop_mask(h, w, "garg")
    # int(0.40810811*375)=153, int(0.99189189*375)=371, int(0.03594771*1242)=44,
    # int(0.96405229*1242)=1197
    assert garg.sum() == (371 - 153) * (1197 - 44)
    assert garg[153, 44] and garg[370, 1196]
    assert not garg[152, 44] and not garg[371, 44] and not garg[153, 43] and not garg[153, 1197]
    eigen = crop_mask(h, w, "eigen")
    # int(0.3324324*375)=124, int(0.91351351*375)=342
    assert eigen.sum() == (342 - 124) * (1197 - 44)
    assert eigen[124, 44] and not eigen[123, 44] and not eigen[342, 44]
    assert crop_mask(h, w, None).all() and crop_mask(h, w, "none").all()
    with pytest.raises(SVSError):
        crop_mask(h, w, "square")


def test_caps_mask_gt_and_clamp_predictions():
    assert CAPS == {80: (1e-3, 80.0), 50: (1.0, 50.0)}
    gt = np.array([[0.5, 10.0, 30.0, 60.0, 0.0, 85.0]])
    pred = np.array([[5.0, 100.0, 0.2, 10.0, 7.0, 7.0]])
    m50 = depth_metrics(gt, pred, *CAPS[50], crop=None)
    # only gt 10 and 30 lie in (1, 50); predictions 100 -> 50 and 0.2 -> 1
    assert m50["n_valid"] == 2
    assert m50["abs_rel"] == pytest.approx((40 / 10 + 29 / 30) / 2)
    m80 = depth_metrics(gt, pred, *CAPS[80], crop=None)
    assert m80["n_valid"] == 4  # 0 (no measurement) and 85 (> cap) are out
    expect = depth_errors(np.array([0.5, 10, 30, 60]), np.array([5.0, 80, 0.2, 10]))
    assert {k: m80[k] for k in expect} == pytest.approx(expect)


def test_prediction_is_resized_nearest_to_gt():
    rng = np.random.default_rng(1)
    gt = rng.uniform(2, 70, (8, 12))
    pred_small = rng.uniform(2, 70, (4, 6))
    pred_big = np.repeat(np.repeat(pred_small, 2, axis=0), 2, axis=1)
    a = depth_metrics(gt, pred_small, *CAPS[80], crop=None)
    b = depth_metrics(gt, pred_big, *CAPS[80], crop=None)
    assert a == pytest.approx(b)


def test_median_scaling_option():
    rng = np.random.default_rng(2)
    gt = rng.uniform(2, 40, (10, 10))
    m_plain = depth_metrics(gt, gt * 1.5, *CAPS[80], crop=None)
    assert m_plain["abs_rel"] == pytest.approx(0.5)
    m_med = depth_metrics(gt, gt * 1.5, *CAPS[80], crop=None, median_scaling=True)
    assert m_med["abs_rel"] == pytest.approx(0.0, abs=1e-6)  # float32 predictions
    assert m_med["median_ratio"] == pytest.approx(1 / 1.5)


def test_depth_set_is_mean_over_images_not_pixels():
    gt_a = np.full((1, 1), 10.0)
    pred_a = np.full((1, 1), 20.0)            # abs_rel 1.0 on 1 pixel
    gt_b = np.full((1, 9), 10.0)
    pred_b = np.full((1, 9), 10.0)            # abs_rel 0 on 9 pixels
    r = evaluate_depth_frames({"a": pred_a, "b": pred_b}, {"a": gt_a, "b": gt_b}, crop=None)
    assert r["abs_rel"] == pytest.approx(0.5)  # pixel-weighted would give 0.1
    assert r["a1"] == pytest.approx(0.5)
    assert r["n_frames"] == 2


def test_depth_set_rejects_bad_ids_and_values():
    gt = {"f1": np.full((2, 2), 5.0), "f2": np.full((2, 2), 5.0)}
    with pytest.raises(SVSError, match="f2"):
        evaluate_depth_frames({"f1": np.full((2, 2), 5.0)}, gt, crop=None)
    bad = {"f1": np.full((2, 2), 5.0), "f2": np.array([[5.0, np.nan], [5.0, 5.0]])}
    with pytest.raises(SVSError, match="f2.*NaN"):
        evaluate_depth_frames(bad, gt, crop=None)
    with pytest.raises(SVSError, match="shape"):
        evaluate_depth_frames({"f1": np.ones(4), "f2": np.ones((2, 2))}, gt, crop=None)
    with pytest.raises(SVSError, match="cap"):
        evaluate_depth_frames(gt, gt, cap=70)


def test_zero_disparity_scores_as_the_farthest_depth():
    """The authors' rule (calError.m): depth = f*B/0 = inf, clamped to the cap's maximum.
    10 % zero-disparity pixels on 40 m ground truth, the rest exact: computed by hand, every
    zero pixel is a 80 m prediction (log ratio log 2), never a 0.001 m one (log 40000)."""
    from svs_model.geometry import disparity_to_depth

    fx, baseline = 720.0, 0.5
    disp = np.full((10, 10), fx * baseline / 40.0)
    disp[0, :] = 0.0  # 10 %
    pred = disparity_to_depth(disp, fx, baseline)
    assert np.isposinf(pred[0]).all()
    gt = np.full((10, 10), 40.0)
    m = evaluate_depth_frames({"f": pred}, {"f": gt}, cap=80, crop=None)
    assert m["rmse_log"] == pytest.approx(np.sqrt(0.1 * np.log(2.0) ** 2), rel=1e-5)   # 0.219
    assert m["abs_rel"] == pytest.approx(0.1 * 40.0 / 40.0, rel=1e-5)
    assert m["rmse"] == pytest.approx(np.sqrt(0.1 * 40.0 ** 2), rel=1e-5)
    assert m["a1"] == pytest.approx(0.9)
    # the old rule (0 -> the minimum depth) would have given RMSE(log) 3.35
    assert np.sqrt(0.1 * np.log(40.0 / 1e-3) ** 2) == pytest.approx(3.35, abs=0.01)
    with pytest.raises(SVSError, match="-inf"):
        evaluate_depth_frames({"f": -pred}, {"f": gt}, cap=80, crop=None)


# ------------------------------------------------------------------ D1, EPE


def test_d1_rule_and_bg_fg_split():
    gt = np.array([[10.0, 100.0, 50.0, 2.0, 40.0]])
    est = np.array([[13.5, 104.0, 50.0, 5.5, 43.0]])
    # errors 3.5 (35 %: wrong), 4 (4 %: right), 0, 3.5 (175 %: wrong), 3 (not > 3: right)
    valid = np.ones_like(gt, bool)
    obj = np.array([[0, 0, 1, 1, 0]])
    r = d1_from_counts(d1_counts(est, gt, valid, obj_map=obj))
    assert r["d1_all"] == pytest.approx(40.0)
    assert r["d1_bg"] == pytest.approx(100 / 3)
    assert r["d1_fg"] == pytest.approx(50.0)
    assert r["epe"] == pytest.approx((3.5 + 4 + 0 + 3.5 + 3) / 5)
    assert r["n_pixels"] == 5 and r["density"] == pytest.approx(100.0)
    assert epe(est, gt, valid) == pytest.approx(2.8)
    # invalid GT pixels do not count; no obj map -> no bg / fg
    valid[0, 0] = False
    r = d1_from_counts(d1_counts(est, gt, valid))
    assert r["d1_all"] == pytest.approx(25.0) and r["d1_bg"] is None and r["d1_fg"] is None


def test_d1_is_pixel_weighted_over_the_set():
    preds = {"a": np.array([[20.0]]), "b": np.array([[10.0, 10.0, 10.0]])}
    gts = {"a": (np.array([[10.0]]), np.array([[True]]), None),
           "b": (np.full((1, 3), 10.0), np.ones((1, 3), bool), None)}
    r = evaluate_stereo_frames(preds, gts)
    assert r["d1_all"] == pytest.approx(25.0)  # a per-image mean would be 50 %
    assert r["epe"] == pytest.approx(10.0 / 4)
    assert r["n_pixels"] == 4 and r["d1_bg"] is None


def test_stereo_set_fills_sparse_predictions_and_reports_density():
    gt = np.full((1, 4), 10.0)
    pred = np.array([[10.0, -1.0, -1.0, 30.0]])  # the holes take min(10, 30) = 10
    r = evaluate_stereo_frames({"x": pred}, {"x": (gt, np.ones((1, 4), bool),
                                                   np.array([[0, 0, 1, 1]]))})
    assert r["d1_all"] == pytest.approx(25.0)
    assert r["d1_bg"] == pytest.approx(0.0) and r["d1_fg"] == pytest.approx(50.0)
    assert r["density"] == pytest.approx(50.0)
    with pytest.raises(SVSError, match="x"):
        evaluate_stereo_frames({"x": np.ones((2, 4))}, {"x": (gt, gt > 0, None)})


# ------------------------------------------------------------------ interpolate_background


def _interpolate_background_devkit(d):
    """Literal transcription of io_disp.h DisparityImage::interpolateBackground."""
    d = d.astype(np.float32).copy()
    h, w = d.shape
    for v in range(h):
        count = 0
        for u in range(w):
            if d[v, u] >= 0:
                if count >= 1:
                    u1, u2 = u - count, u - 1
                    if u1 > 0 and u2 < w - 1:
                        d[v, u1:u2 + 1] = min(d[v, u1 - 1], d[v, u2 + 1])
                count = 0
            else:
                count += 1
        for u in range(w):
            if d[v, u] >= 0:
                d[v, :u] = d[v, u]
                break
        for u in range(w - 1, -1, -1):
            if d[v, u] >= 0:
                d[v, u + 1:] = d[v, u]
                break
    for u in range(w):
        for v in range(h):
            if d[v, u] >= 0:
                d[:v, u] = d[v, u]
                break
        for v in range(h - 1, -1, -1):
            if d[v, u] >= 0:
                d[v + 1:, u] = d[v, u]
                break
    return d


def test_interpolate_background_rows_and_border_runs():
    row = np.array([[-1.0, 5.0, -1.0, -1.0, 3.0, -1.0, 7.0, -1.0, -1.0]])
    filled, ok = interpolate_background(row, row >= 0)
    # left border run -> 5; interior runs -> min of the two bounds; right border run -> 7
    np.testing.assert_array_equal(filled, [[5, 5, 3, 3, 3, 3, 7, 7, 7]])
    assert ok.all()


def test_interpolate_background_empty_rows():
    e = -1.0
    d = np.array([[e, e, e], [1, e, 2], [e, e, e], [4, 4, e], [e, e, e]])
    filled, ok = interpolate_background(d, d >= 0)
    np.testing.assert_array_equal(filled[1], [1, 1, 2])
    np.testing.assert_array_equal(filled[0], filled[1])  # top rows copy the first row
    np.testing.assert_array_equal(filled[4], [4, 4, 4])   # bottom rows copy the last
    assert not ok[2].any() and (filled[2] == -1).all()    # interior empty row stays empty
    assert ok[[0, 1, 3, 4]].all()
    filled, ok = interpolate_background(np.full((2, 3), -1.0), np.zeros((2, 3), bool))
    assert not ok.any() and (filled == -1).all()


def test_interpolate_background_matches_devkit_loops(rng):
    d = rng.uniform(0, 50, (12, 17)).astype(np.float32)
    d[rng.random(d.shape) < 0.6] = -1
    d[[0, 5, 11]] = -1  # empty rows at top, inside, bottom
    filled, ok = interpolate_background(d, d >= 0)
    np.testing.assert_array_equal(filled, _interpolate_background_devkit(d))
    np.testing.assert_array_equal(ok, _interpolate_background_devkit(d) >= 0)


# ------------------------------------------------------------------ PSNR


def test_psnr_hand_worked():
    a = np.zeros((2, 2, 3))
    assert psnr(a, a + 0.1) == pytest.approx(20.0)
    assert psnr(np.zeros((2, 2), np.uint8), np.full((2, 2), 255, np.uint8)) == pytest.approx(0.0)
    assert psnr(a, a) == math.inf
    # mixed dtypes: uint8 is divided by 255
    assert psnr(np.full((2, 2), 51, np.uint8), np.zeros((2, 2))) == pytest.approx(
        10 * math.log10(1 / 0.2 ** 2))
    b = a.copy()
    b[0, 0] = 1.0
    mask = np.ones((2, 2), bool)
    mask[0, 0] = False
    assert psnr(a, b, mask=mask) == math.inf
    assert psnr(a, b) == pytest.approx(10 * math.log10(4.0))  # mse = 3 / 12
    with pytest.raises(SVSError):
        psnr(a, np.zeros((3, 2, 3)))


# ------------------------------------------------------------------ error image


def _error_image_devkit(est, gt, valid, noc):
    """Literal transcription of io_disp.h errorImage(log_colors=true)."""
    h, w = gt.shape
    img = np.zeros((h, w, 3), np.uint8)
    for v in range(1, h - 1):
        for u in range(1, w - 1):
            if valid[v, u]:
                d_err = abs(float(est[v, u]) - float(gt[v, u]))
                n_err = min(d_err / 3.0, 20.0 * d_err / abs(float(gt[v, u])))
                val = [0, 0, 0]
                for lo, hi, r, g, b in KITTI_ERROR_LUT:
                    if lo <= n_err < hi:
                        val = [int(r), int(g), int(b)]
                if not noc[v, u]:
                    val = [int(c * 0.5) for c in val]
                img[v - 1:v + 2, u - 1:u + 2] = val
    return img


def test_disp_error_image_colours():
    gt = np.full((3, 3), 20.0, np.float32)
    est = gt.copy()
    valid = np.zeros((3, 3), bool)
    valid[1, 1] = True
    img = disp_error_image(est, gt, valid)
    assert img.dtype == np.uint8 and img.shape == (3, 3, 3)
    assert (img == [49, 54, 149]).all()             # correct: blue, painted 3x3
    est[1, 1] = 30.0                                 # n_err = min(10/3, 10) -> band [2, 4)
    assert (disp_error_image(est, gt, valid)[0, 0] == [253, 174, 97]).all()
    noc = np.zeros((3, 3), bool)                     # occluded: half brightness
    assert (disp_error_image(est, gt, valid, noc)[2, 2] == [126, 87, 48]).all()
    assert (disp_error_image(est, gt, np.zeros((3, 3), bool)) == 0).all()


def test_disp_error_image_matches_devkit_loops(rng):
    gt = rng.uniform(1, 80, (9, 11)).astype(np.float32)
    est = (gt + rng.normal(0, 4, gt.shape)).astype(np.float32)
    valid = rng.random(gt.shape) < 0.4
    noc = valid & (rng.random(gt.shape) < 0.7)
    np.testing.assert_array_equal(disp_error_image(est, gt, valid, noc),
                                  _error_image_devkit(est, gt, valid, noc))


# ------------------------------------------------------------------ colour maps


def _disp_colour_devkit(d, max_val):
    """Literal transcription of io_disp.h writeFalseColors."""
    cmap = [[0, 0, 0, 114], [0, 0, 1, 185], [1, 0, 0, 114], [1, 0, 1, 174],
            [0, 1, 0, 114], [0, 1, 1, 185], [1, 1, 0, 114], [1, 1, 1, 0]]
    total = sum(m[3] for m in cmap)
    weights = [total / cmap[i][3] for i in range(7)]
    cumsum = [0.0]
    for i in range(7):
        cumsum.append(cumsum[i] + cmap[i][3] / total)
    out = np.zeros(d.shape + (3,), np.uint8)
    for idx, x in np.ndenumerate(d):
        val = min(max(x / max_val, 0.0), 1.0)
        i = 0
        while i < 6 and not val < cumsum[i + 1]:
            i += 1
        wt = 1.0 - (val - cumsum[i]) * weights[i]
        out[idx] = [int((wt * cmap[i][c] + (1 - wt) * cmap[i + 1][c]) * 255) for c in range(3)]
    return out


def test_colorize_disparity_kitti_map(rng):
    d = np.array([[0.0, 114.0, 1000.0, -1.0]])
    c = colorize_disparity(d, max_disp=1000.0)
    assert c.dtype == np.uint8 and c.shape == (1, 4, 3)
    assert (c[0, 0] == 0).all() and (c[0, 3] == 0).all()          # 0 and invalid: black
    assert (c[0, 1] == [0, 0, 255]).all()                          # first knot: blue
    assert (c[0, 2] == 255).all()                                  # max: white
    d = rng.uniform(-2, 90, (6, 7))
    np.testing.assert_array_equal(colorize_disparity(d, 80.0), _disp_colour_devkit(d, 80.0))
    # default scale: the map's own maximum
    np.testing.assert_array_equal(colorize_disparity(d), _disp_colour_devkit(d, d.max()))


def test_colorize_depth_and_scalar():
    z = np.array([[2.0, 10.0, 70.0, 0.0, np.inf]])
    c = colorize_depth(z)
    assert c.shape == (1, 5, 3) and c.dtype == np.uint8
    lum = c.astype(int).sum(axis=-1)[0]
    assert lum[0] > lum[1] > lum[2]                 # near is brighter (magma)
    assert (c[0, 3] == 0).all() and (c[0, 4] == 0).all()
    s = colorize_scalar(np.array([[0.0, 0.5, 1.0, np.nan]]), vmin=0.0, vmax=1.0, cmap="viridis")
    import cv2

    lut = cv2.applyColorMap(np.array([[0, 128, 255]], np.uint8), cv2.COLORMAP_VIRIDIS)[:, :, ::-1]
    np.testing.assert_array_equal(s[:, :3], lut)
    assert (s[0, 3] == 0).all()
    with pytest.raises(SVSError):
        colorize_scalar(np.zeros((2, 2)), cmap="nope")


def test_depth_resize_samples_pixel_centres_like_the_disparity_resize():
    from svs_model.eval.depth_protocol import resize_depth_nearest
    from svs_model.geometry import resize_disparity

    src = np.arange(1, 16, dtype=np.float32).reshape(3, 5)
    out = resize_depth_nearest(src, 7, 12)
    # independent: destination pixel centre (x + 0.5) maps to source column floor((x + 0.5) * 5 / 12)
    rows = np.floor((np.arange(7) + 0.5) * 3 / 7).astype(int)
    cols = np.floor((np.arange(12) + 0.5) * 5 / 12).astype(int)
    np.testing.assert_array_equal(out, src[rows][:, cols])
    # the disparity resize picks the same source pixels (and rescales the values by 12 / 5)
    np.testing.assert_allclose(resize_disparity(src, 12, 7), out * 12 / 5, rtol=1e-6)
