"""The canonical checkpoints' disparity unwarped nearest (the protocol's interpolation, the one
path) against bilinear (the canonical path before it), on the shared KITTI frames.

    python benchmarks/compare_unwarp.py [--checkpoint mobile-real-e2e] [--real ../shared/data/real]

Prints a markdown table: EPE (px) and D1 (%, > 3 px and > 5 %) against each frame's
disp_occ ground truth, for the svs and stereo_gt_right modes, with KITTI's camera.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import svs_model.pipeline as pipeline_module  # noqa: E402
from svs_model.camera import kitti_default_camera  # noqa: E402
from svs_model.canonical import unwarp_map  # noqa: E402
from svs_model.io_utils import read_image_rgb, read_kitti_disparity  # noqa: E402
from svs_model.pipeline import load_pipeline  # noqa: E402

FRAMES = {"KITTI 2015 000000_10": ("kitti2015/000000_10", "image_2.png", "image_3.png", "disp_occ_0.png"),
          "KITTI 2012 000000_10": ("kitti2012/000000_10", "colored_0.png", "colored_1.png", "disp_occ.png")}


def scores(disparity: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> tuple[float, float]:
    err = np.abs(disparity - gt)[valid]
    return float(err.mean()), 100.0 * float(np.mean((err > 3) & (err > 0.05 * gt[valid])))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default="mobile-real-e2e")
    ap.add_argument("--real", type=Path, default=Path(__file__).resolve().parents[2] / "shared/data/real")
    args = ap.parse_args()
    pipe = load_pipeline(args.checkpoint)
    print("| frame, mode | EPE bilinear -> nearest (px) | D1 bilinear -> nearest (%) |\n|---|---|---|")
    for name, (folder, left, right, gt_name) in FRAMES.items():
        root = args.real / folder
        if not root.is_dir():
            print(f"| {name}: {root} not found | | |")
            continue
        img, right_img = read_image_rgb(root / left), read_image_rgb(root / right)
        gt, valid = read_kitti_disparity(root / gt_name)
        cam = kitti_default_camera(img.shape[1], img.shape[0])
        for mode in ("svs", "stereo_gt_right"):
            out = {}
            for linear in (True, False):
                pipeline_module.unwarp_map = lambda m, w, linear=linear: unwarp_map(m, w, linear=linear)
                pred = pipe.predict(img, right=right_img if mode == "stereo_gt_right" else None, camera=cam,
                                    mode=mode)
                out[linear] = scores(pred.disparity_px, gt, valid)
            pipeline_module.unwarp_map = unwarp_map
            print(f"| {name}, {mode} | {out[True][0]:.3f} -> {out[False][0]:.3f} | "
                  f"{out[True][1]:.2f} -> {out[False][1]:.2f} |")


if __name__ == "__main__":
    main()
