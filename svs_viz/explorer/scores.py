"""The frame's scores against its ground truth, per method, computed by the project's own
evaluation code (``svs_model.eval.runner.ScoreAccumulator``, the code behind ``svs eval``),
so the numbers on the page are those ``svs eval`` prints for the same frame."""

from __future__ import annotations

import numpy as np

from svs_viz.frames import GROUND_TRUTH, HOLEY_METHODS, FrameResult

CAP_M = 80      # the depth cap of the page's AbsRel / RMSE (svs eval: --cap 80)
CROP = "garg"   # svs eval's default crop
DEPTH_BINS_M = ((0, 10), (10, 20), (20, 40), (40, 80))
D1_PX, D1_SHARE = 3.0, 0.05   # KITTI's D1 outlier: > 3 px and > 5 % of the GT disparity


def frame_sample(result: FrameResult):
    """The frame as ``svs eval`` sees it: a StereoSample with its GT and camera."""
    from svs_model.data.sample import StereoSample

    f = result.frame
    return StereoSample(left=f.image, right=f.right, disparity_px=f.gt_disparity_px, valid=f.gt_valid,
                        depth_m=f.gt_depth_m, camera=f.camera, source_id=f.name)


def method_frame_prediction(result: FrameResult, method: str):
    """A method's disparity as the evaluation scores it: networks as ``prediction_to_frame``
    (NaN / inf -> 0, negatives -> 0); methods with holes (SGBM) with their holes filled from
    the background, as ``svs eval --method sgbm`` does."""
    from svs_model.eval.runner import FramePrediction
    from svs_model.eval.stereo_protocol import interpolate_background

    disp = np.nan_to_num(np.asarray(result.disparities[method], np.float32), nan=0.0,
                         posinf=0.0, neginf=0.0)
    if method in HOLEY_METHODS:
        est_valid = np.asarray(result.valid[method], bool)
        filled, _ = interpolate_background(np.where(est_valid, disp, -1.0).astype(np.float32),
                                           est_valid)
        return FramePrediction(filled, density=float(est_valid.mean()), est_valid=est_valid)
    return FramePrediction(np.maximum(disp, 0.0), 1.0)


def frame_scores(result: FrameResult) -> dict[str, dict[str, float | None]]:
    """method -> {d1_all (%), epe (px), abs_rel, rmse (m)} for every method but the GT;
    {} when the frame has no ground truth. None where a score is not measurable."""
    from svs_model.eval.runner import ScoreAccumulator

    if result.frame.gt_disparity_px is None:
        return {}
    sample = frame_sample(result)
    out = {}
    for method in result.methods:
        if method == GROUND_TRUTH:
            continue
        acc = ScoreAccumulator(caps=(CAP_M,), crop=CROP)
        acc.add(sample, method_frame_prediction(result, method))
        r = acc.result()
        depth = r.get(f"cap{CAP_M}", {})
        out[method] = {"d1_all": r.get("d1_all"), "epe": r.get("epe"),
                       "abs_rel": depth.get("abs_rel"), "rmse": depth.get("rmse"),
                       "bins": depth_bin_scores(result, method)}
    return out


def depth_bin_scores(result: FrameResult, method: str,
                     bins_m: tuple[tuple[float, float], ...] = DEPTH_BINS_M,
                     ) -> dict[str, dict[str, float | None]]:
    """"lo-hi" -> {d1 (%), abs_rel, n} of ``method`` over the GT pixels whose GT depth lies
    in [lo, hi) m (every GT pixel, no crop; the scores as ``method_frame_prediction``).
    None where a bin has no GT pixel."""
    f = result.frame
    cam = f.camera
    gt = np.asarray(f.gt_disparity_px, np.float64)
    valid = np.asarray(f.gt_valid, bool) & (gt > 0)
    est = method_frame_prediction(result, method).disparity_px.astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z_gt = cam.fx * cam.baseline_m / gt
        z = cam.fx * cam.baseline_m / np.maximum(est, 1e-6)
    err = np.abs(est - gt)
    out = {}
    for lo, hi in bins_m:
        m = valid & (z_gt >= lo) & (z_gt < hi)
        n = int(m.sum())
        if n == 0:
            out[f"{lo}-{hi}"] = {"d1": None, "abs_rel": None, "n": 0}
            continue
        d1 = float(100.0 * ((err[m] > D1_PX) & (err[m] > D1_SHARE * gt[m])).mean())
        abs_rel = float((np.abs(np.minimum(z[m], CAP_M) - z_gt[m]) / z_gt[m]).mean())
        out[f"{lo}-{hi}"] = {"d1": d1, "abs_rel": abs_rel, "n": n}
    return out


def scores_markdown(scores: dict[str, dict[str, float | None]], shown: str) -> str:
    """A Markdown table of ``frame_scores``; the method shown is marked."""
    if not scores:
        return "no ground truth for this frame: no scores"

    def f(v, digits):
        return "-" if v is None else f"{v:.{digits}f}"

    rows = ["| method | D1-all % | EPE px | AbsRel | RMSE m |", "|---|---:|---:|---:|---:|"]
    for m, s in scores.items():
        name = f"**{m}**" if m == shown else m
        rows.append(f"| {name} | {f(s['d1_all'], 2)} | {f(s['epe'], 2)} | {f(s['abs_rel'], 3)} "
                    f"| {f(s['rmse'], 2)} |")
    table = "\n".join(rows) + f"\n\nas `svs eval` (depth cap {CAP_M} m, {CROP} crop)"
    bins = scores.get(shown, {}).get("bins") if shown in scores else None
    if bins:
        head = " | ".join(f"{k} m" for k in bins)
        table += (f"\n\n**{shown}** by GT distance (every GT pixel):\n\n| | {head} |\n|---|"
                  + "---:|" * len(bins) + "\n| D1 % | " + " | ".join(f(b["d1"], 1) for b in bins.values())
                  + " |\n| AbsRel | " + " | ".join(f(b["abs_rel"], 3) for b in bins.values()) + " |")
    return table
