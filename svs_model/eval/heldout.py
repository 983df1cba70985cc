"""Scores on held-out real pairs that have no ground truth, for choosing between training
runs without touching the evaluation frames.

Each pair goes through the inference pipeline as a user's photo would (its own camera, its
full resolution): D1-all (%) and EPE (px) of mono SVS and of the stereo network given the
real right view (and of the VSN's expected disparity alone), against the pair's labels: a stereo teacher's dense maps (left-right
checked) where ``--teacher`` has them, else SGBM proxies (left-right checked, sparse). Labels
are not ground truth: these numbers rank models, they are not accuracies.

    python -m svs_model.eval.heldout --checkpoint CKPT --root DIR [--root DIR ...] [--teacher DIR]
    python -m svs_model.eval.heldout --vsn CKPT --smn CKPT --root DIR ...
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from svs_model.errors import SVSError


def heldout_scores(roots: list[Path], proxy_cache: Path, split: str = "all", checkpoint: str | None = None,
                   vsn_from: str | None = None, smn_from: str | None = None,
                   teacher: Path | None = None) -> dict:
    """{"n_pairs", "labels", "mono_d1_pct", "mono_epe_px", "stereo_d1_pct", "stereo_epe_px",
    "prob_disp_d1_pct", "prob_disp_epe_px"} (mono SVS, stereo on the real right view, the
    VSN's own expected disparity)
    of a checkpoint (or ``vsn_from``'s VSN with ``smn_from``'s SMN) on the ``split`` frames
    of ``roots``, scored at each pair's own resolution where its label is >= 1 px."""
    from svs_model.eval.metrics import d1_counts, d1_from_counts, sum_counts
    from svs_model.pipeline import load_pipeline
    from svs_model.train.datasets import open_real_pairs

    pipe = load_pipeline(checkpoint, preset=None, vsn_from=vsn_from, smn_from=smn_from)
    source = open_real_pairs(roots, split, True, proxy_cache, teacher=teacher)
    counts: dict[str, list] = {"svs": [], "stereo_gt_right": [], "prob_disp": []}
    labels: dict[str, int] = {}
    for i in range(len(source)):
        s = source[i]
        labels[s.meta["gt"]] = labels.get(s.meta["gt"], 0) + 1
        valid = s.valid & (s.disparity_px >= 1.0)
        for mode in counts:
            pred = pipe.predict(s.left, right=s.right if mode == "stereo_gt_right" else None,
                                camera=s.camera, mode=mode)
            counts[mode].append(d1_counts(pred.disparity_px.astype(np.float64), s.disparity_px, valid))
    mono, stereo, vsn = (d1_from_counts(sum_counts(counts[m])) for m in ("svs", "stereo_gt_right", "prob_disp"))
    return {"n_pairs": len(source), "labels": labels, "mono_d1_pct": mono["d1_all"], "mono_epe_px": mono["epe"],
            "stereo_d1_pct": stereo["d1_all"], "stereo_epe_px": stereo["epe"],
            "prob_disp_d1_pct": vsn["d1_all"], "prob_disp_epe_px": vsn["epe"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", help="checkpoint (name or folder) scored whole")
    p.add_argument("--vsn", help="checkpoint whose VSN is scored (with --smn)")
    p.add_argument("--smn", help="checkpoint whose SMN is scored (with --vsn)")
    p.add_argument("--root", type=Path, action="append", required=True, help="folder of rectified pairs")
    p.add_argument("--split", default="all", choices=("all", "train", "val"))
    p.add_argument("--teacher", type=Path, help="folder of a stereo teacher's disparity maps (the labels)")
    p.add_argument("--proxy-cache", type=Path, default=Path("runs/proxy-cache"))
    args = p.parse_args(argv)
    try:
        if (args.checkpoint is None) == (args.vsn is None and args.smn is None):
            raise SVSError("give --checkpoint CKPT, or --vsn CKPT and --smn CKPT")
        if args.checkpoint is None and (args.vsn is None or args.smn is None):
            raise SVSError("--vsn and --smn go together")
        scores = heldout_scores(args.root, args.proxy_cache, args.split, args.checkpoint, args.vsn, args.smn,
                                args.teacher)
    except SVSError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(scores))
    return 0


if __name__ == "__main__":
    sys.exit(main())
