"""Object edges in disparity maps: EPE and D1 within 3 px of KITTI 2015's object boundaries
(``obj_map``) against the rest of the ground truth, per method and checkpoint.

    python benchmarks/bench_edges.py --root KITTI2015_TRAINING --frames 107-149 \
        --checkpoint mobile-real-e2e --checkpoint mobile2-e2e [--json OUT]

A smooth "soft blob" map has an edge EPE several times its flat EPE; a map with object
edges keeps the two close. SGBM on the true pair is the reference. The ratio printed is
edge EPE / flat EPE (lower: sharper edges).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from svs_model.eval import runner as ev
from svs_model.eval.edges import EDGE_RADIUS_PX, edge_error_counts, edge_scores


def method_scores(data, method: str, pipeline=None) -> dict:
    counts = []
    for batch in ev.iterate_batches(data, 4, progress=f"{method}"):
        if pipeline is None:
            frames = [ev.predict_opencv(s, method) for s in batch]
        else:
            frames = ev.predict_network(pipeline, batch, "stereo_gt_right" if method == "stereo_gt_right" else "svs")
        for s, f in zip(batch, frames, strict=True):
            if s.obj_map is None:
                raise SystemExit(f"error: {s.source_id}: no obj_map (KITTI 2015 training frames have one)")
            disp = f.prob_disparity_px if method == "prob_disp" else f.disparity_px
            counts.append(edge_error_counts(disp, ev.gt_disparity_valid(s) * s.disparity_px, s.obj_map))
    return edge_scores(counts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--root", type=Path, required=True, help="KITTI 2015 training folder (image_2, disp_occ_0, obj_map)")
    ap.add_argument("--frames", default=None, help="FIRST-LAST frame numbers (default: all)")
    ap.add_argument("--checkpoint", action="append", default=[], help="shipped name or folder (repeat)")
    ap.add_argument("--methods", default="stereo_gt_right,svs,prob_disp")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    data = ev.open_dataset("kitti2015", args.root,
                           frames=None if args.frames is None else ev.parse_frame_range(args.frames))
    rows = {"sgbm": method_scores(data, "sgbm")}
    for ckpt in args.checkpoint:
        pipeline = ev.load_method_pipeline("svs", ckpt)
        for method in args.methods.split(","):
            rows[f"{method} ({Path(ckpt).name})"] = method_scores(data, method, pipeline)
    print(f"{len(data)} frames; band: {EDGE_RADIUS_PX} px around obj_map boundaries")
    print("| method | EPE edge px | EPE flat px | edge / flat | D1 edge % | D1 flat % | edge px |")
    print("|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        ratio = r["epe_edge_px"] / r["epe_flat_px"] if r["epe_flat_px"] else float("nan")
        print(f"| {name} | {r['epe_edge_px']:.2f} | {r['epe_flat_px']:.2f} | {ratio:.2f} | "
              f"{r['d1_edge_pct']:.1f} | {r['d1_flat_pct']:.1f} | {r['n_edge']} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
