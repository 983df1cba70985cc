"""Disparity maps of two checkpoints on one stereo frame, side by side: mono SVS (single view)
and the stereo network on the true right view, in one colour scale (KITTI's), as the
explorer draws them. Writes one PNG.

    python demos/before_after.py LEFT.png RIGHT.png --before mobile-real-e2e --after mobile2-e2e \
        --out docs/images/real3_before_after.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from svs_model.colormaps import colorize_disparity
from svs_model.io_utils import read_image_rgb
from svs_model.pipeline import load_pipeline


def labelled(img: np.ndarray, text: str) -> np.ndarray:
    """The image with a caption bar above it."""
    bar = np.full((28, img.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, img])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("left", type=Path)
    ap.add_argument("right", type=Path)
    ap.add_argument("--before", default="mobile-real-e2e")
    ap.add_argument("--after", default="mobile2-e2e")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    left, right = read_image_rgb(args.left), read_image_rgb(args.right)
    rows = [labelled(left, f"input {args.left.name}")]
    maps = {}
    for name in (args.before, args.after):
        pipe = load_pipeline(name, preset=None)
        maps[name, "svs"] = pipe.predict(left, mode="svs").disparity_px
        maps[name, "stereo_gt_right"] = pipe.predict(left, right=right, mode="stereo_gt_right").disparity_px
    top = max(float(np.percentile(m, 99)) for m in maps.values())
    for mode, what in (("svs", "mono SVS (one view)"), ("stereo_gt_right", "stereo net on the true right view")):
        pair = [labelled(colorize_disparity(maps[name, mode], max_disp=top), f"{Path(name).name}: {what}")
                for name in (args.before, args.after)]
        rows.append(np.hstack(pair))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    grid = np.vstack(rows)
    scale = min(1.0, 1200 / grid.shape[1])
    grid = cv2.resize(grid, (int(grid.shape[1] * scale), int(grid.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), grid[..., ::-1])
    print(f"wrote {args.out} ({grid.shape[1]}x{grid.shape[0]})")


if __name__ == "__main__":
    main()
