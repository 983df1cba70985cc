"""A photo and its centre crop must give one depth: the median ratio crop / full of predicted
depth over the crop (0.6 x 0.75 of the frame, its intrinsics cropped), per KITTI frame.

    python benchmarks/bench_crop.py --root KITTI2015_TRAINING --frames 107-149 \
        --checkpoint mobile-real-e2e --checkpoint mobile2-e2e

A model that reads depth from the image's size or field of view (not from the scene) gets
ratios far from 1 (the tiny checkpoints, which resize the whole photo: 1.27-1.29).
"""

from __future__ import annotations

import argparse

import numpy as np

from svs_model.eval import runner as ev


def crop_ratio(pipe, img: np.ndarray, camera) -> float:
    """Median of crop depth / full depth where both are in (0, 80) m."""
    h, w = img.shape[:2]
    x0, y0, cw, ch = w // 5, h // 8, 3 * w // 5, 3 * h // 4
    crop = np.ascontiguousarray(img[y0:y0 + ch, x0:x0 + cw])
    full = pipe.predict(img, camera=camera).depth_m[y0:y0 + ch, x0:x0 + cw]
    part = pipe.predict(crop, camera=camera.cropped(x0, y0, cw, ch)).depth_m
    both = np.isfinite(full) & np.isfinite(part) & (full > 0) & (part > 0) & (full < 80) & (part < 80)
    return float(np.median(part[both] / full[both]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", required=True, help="KITTI 2015 training folder")
    ap.add_argument("--frames", default=None, help="FIRST-LAST frame numbers (default: all)")
    ap.add_argument("--checkpoint", action="append", default=[], help="shipped name or folder (repeat)")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from pathlib import Path

    from svs_model.pipeline import load_pipeline

    data = ev.open_dataset("kitti2015", Path(args.root),
                           frames=None if args.frames is None else ev.parse_frame_range(args.frames))
    print(f"{len(data)} frames: median depth ratio, centre crop / full photo")
    print("| checkpoint | min | median | max | frames within 5 % |")
    print("|---|---|---|---|---|")
    for ckpt in args.checkpoint:
        pipe = load_pipeline(ckpt, preset=None)
        ratios = np.array([crop_ratio(pipe, s.left, s.camera) for s in (data[i] for i in range(len(data)))])
        within = int((np.abs(ratios - 1) <= 0.05).sum())
        print(f"| {Path(ckpt).name} | {ratios.min():.3f} | {np.median(ratios):.3f} | {ratios.max():.3f} | "
              f"{within} / {len(ratios)} |")


if __name__ == "__main__":
    main()
