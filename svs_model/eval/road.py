"""Where the predicted road lies: its height below the camera by distance, on frames with
LiDAR depth (``svs road``). A mono network that gets the scale or the horizon wrong bends
the road into a ramp or a bowl in the 3D view even when its D1 looks fine; KITTI's camera is
1.65 m high.

Road pixels are those whose LiDAR point lies 1.3-2.0 m below the camera (y, camera frame, y
down); for each band of LiDAR depth the median predicted height is reported beside the
median LiDAR height. The camera is taken as level (KITTI's is, within a degree).

    svs road --checkpoint CKPT [--checkpoint CKPT ...] --root KITTI_FOLDER

``python -m svs_model.eval.road`` (the same options) still works for one release and warns.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from svs_model.camera import Camera
from svs_model.errors import SVSError

DEPTH_BANDS_M = ((5.0, 10.0), (10.0, 15.0), (15.0, 25.0))
ROAD_HEIGHT_BAND_M = (1.3, 2.0)


def road_heights(depth_pred_m: np.ndarray, depth_gt_m: np.ndarray, camera: Camera,
                 bands: tuple[tuple[float, float], ...] = DEPTH_BANDS_M) -> list[dict]:
    """Per band of LiDAR depth: {"band_m", "n", "height_gt_m", "height_pred_m"} (medians).

    depth_pred_m, depth_gt_m: (H, W) metres (0 / non-finite = none); camera: their camera."""
    h, w = depth_gt_m.shape
    rows = (np.arange(h, dtype=np.float64)[:, None] - camera.cy) / camera.fy  # y / z per row
    gt_ok = np.isfinite(depth_gt_m) & (depth_gt_m > 0)
    y_gt = np.where(gt_ok, rows * depth_gt_m, np.nan)
    road = gt_ok & (y_gt >= ROAD_HEIGHT_BAND_M[0]) & (y_gt <= ROAD_HEIGHT_BAND_M[1])
    pred_ok = np.isfinite(depth_pred_m) & (depth_pred_m > 0)
    out = []
    for lo, hi in bands:
        sel = road & pred_ok & (depth_gt_m >= lo) & (depth_gt_m < hi)
        y_pred = (rows * depth_pred_m)[sel]
        out.append({"band_m": [lo, hi], "n": int(sel.sum()),
                    "height_gt_m": float(np.median(y_gt[sel])) if sel.any() else None,
                    "height_pred_m": float(np.median(y_pred)) if sel.any() else None})
    return out


def road_rows(checkpoints: list[str], root: Path) -> Iterator[dict]:
    """One {"checkpoint", "frame", "bands"} per checkpoint and frame of the KITTI folder
    ``root`` (frames with LiDAR depth and a camera; SVSError on one without)."""
    from svs_model.data.kitti_stereo import KittiStereoDataset
    from svs_model.pipeline import load_pipeline

    ds = KittiStereoDataset(root)
    for ckpt in checkpoints:
        pipe = load_pipeline(ckpt, preset=None)
        for i in range(len(ds)):
            s = ds[i]
            if s.depth_m is None or s.camera is None:
                raise SVSError(f"{s.source_id}: no LiDAR depth or camera")
            pred = pipe.predict(s.left, camera=s.camera)
            yield {"checkpoint": ckpt, "frame": s.source_id,
                   "bands": road_heights(pred.depth_m, s.depth_m, s.camera)}


def main(argv: list[str] | None = None) -> int:
    """The old entry point (``python -m svs_model.eval.road``), for one release: ``svs road``
    takes the same options."""
    print("warning: `python -m svs_model.eval.road` is deprecated; run `svs road` (the same options)",
          file=sys.stderr)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", action="append", required=True)
    p.add_argument("--root", type=Path, required=True)
    args = p.parse_args(argv)
    try:
        for row in road_rows(args.checkpoint, args.root):
            print(json.dumps(row))
    except SVSError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
