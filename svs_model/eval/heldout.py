"""Scores on held-out real pairs that have no ground truth, for choosing between training
runs without touching the evaluation frames (``svs heldout``).

Each pair goes through the inference pipeline as a user's photo would (its own camera, its
full resolution): D1-all (%) and EPE (px) of mono SVS and of the stereo network given the
real right view (and of the VSN's expected disparity alone), against the pair's labels: a
stereo teacher's dense maps (left-right checked) where ``--teacher`` has them, else SGBM
proxies (left-right checked, sparse). Labels are not ground truth: these numbers rank
models, they are not accuracies.

    svs heldout --checkpoint CKPT --root DIR [--root DIR ...] [--teacher DIR]
    svs heldout --vsn CKPT --smn CKPT --root DIR ...

``python -m svs_model.eval.heldout`` (the same options) still works for one release and warns.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from svs_model.errors import SVSError
from svs_model.modes import MODES, STEREO_MODE

SPLITS = ("all", "train", "val")
DEFAULT_PROXY_CACHE = Path("runs/proxy-cache")


def labelled_pairs(roots: list[Path], split: str, proxy_cache: Path | None, teacher: Path | None = None):
    """The ``split`` pairs of ``roots``, each with the teacher's labels where ``teacher`` has
    them, else SGBM proxies (cached in ``proxy_cache``): what training's held-out set reads."""
    from svs_model.data.proxy_labels import ProxyLabelledSource
    from svs_model.data.real_pairs import RealPairsDataset
    from svs_model.data.teacher_labels import TeacherLabelledSource

    pairs = RealPairsDataset(roots, split=split)
    if teacher is not None:
        pairs = TeacherLabelledSource(pairs, teacher)
    return ProxyLabelledSource(pairs, proxy_cache)


def check_parts(checkpoint: str | None, vsn: str | None, smn: str | None) -> None:
    """A whole checkpoint, or a VSN and an SMN checkpoint: SVSError otherwise."""
    if (checkpoint is None) == (vsn is None and smn is None):
        raise SVSError("give --checkpoint CKPT, or --vsn CKPT and --smn CKPT")
    if checkpoint is None and (vsn is None or smn is None):
        raise SVSError("--vsn and --smn go together")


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

    pipe = load_pipeline(checkpoint, preset=None, vsn_from=vsn_from, smn_from=smn_from)
    source = labelled_pairs([Path(r) for r in roots], split, proxy_cache, teacher)
    counts: dict[str, list] = {mode: [] for mode in MODES}
    labels: dict[str, int] = {}
    for i in range(len(source)):
        s = source[i]
        labels[s.meta["gt"]] = labels.get(s.meta["gt"], 0) + 1
        valid = s.valid & (s.disparity_px >= 1.0)
        for mode in counts:
            pred = pipe.predict(s.left, right=s.right if mode == STEREO_MODE else None,
                                camera=s.camera, mode=mode)
            counts[mode].append(d1_counts(pred.disparity_px.astype(np.float64), s.disparity_px, valid))
    mono, stereo, vsn = (d1_from_counts(sum_counts(counts[m])) for m in ("svs", STEREO_MODE, "prob_disp"))
    return {"n_pairs": len(source), "labels": labels, "mono_d1_pct": mono["d1_all"], "mono_epe_px": mono["epe"],
            "stereo_d1_pct": stereo["d1_all"], "stereo_epe_px": stereo["epe"],
            "prob_disp_d1_pct": vsn["d1_all"], "prob_disp_epe_px": vsn["epe"]}


def main(argv: list[str] | None = None) -> int:
    """The old entry point (``python -m svs_model.eval.heldout``), for one release:
    ``svs heldout`` takes the same options."""
    print("warning: `python -m svs_model.eval.heldout` is deprecated; run `svs heldout` "
          "(the same options)", file=sys.stderr)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint")
    p.add_argument("--vsn")
    p.add_argument("--smn")
    p.add_argument("--root", type=Path, action="append", required=True)
    p.add_argument("--split", default="all", choices=SPLITS)
    p.add_argument("--teacher", type=Path)
    p.add_argument("--proxy-cache", type=Path, default=DEFAULT_PROXY_CACHE)
    args = p.parse_args(argv)
    try:
        check_parts(args.checkpoint, args.vsn, args.smn)
        scores = heldout_scores(args.root, args.proxy_cache, args.split, args.checkpoint, args.vsn, args.smn,
                                args.teacher)
    except SVSError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(scores))
    return 0


if __name__ == "__main__":
    sys.exit(main())
