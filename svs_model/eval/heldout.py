"""Scores on held-out real pairs that have no ground truth, for choosing between training
runs without touching the evaluation frames.

For each pair: the VSN's PSNR against the real right view (dB, at the VSN size), and D1-all
(%) of mono SVS and of the stereo network given the real right view, both against the
pair's SGBM proxy labels (left-right checked, so only where SGBM is confident) at the SMN
size. Proxies are not ground truth: these numbers rank models, they are not accuracies.

    python -m svs_model.eval.heldout --vsn CKPT --smn CKPT --root DIR [--root DIR ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from svs_model.config import get_preset
from svs_model.errors import SVSError
from svs_model.networks.svsnet import SVSNet


def heldout_scores(vsn_from: str | Path, smn_from: str | Path, roots: list[Path], proxy_cache: Path,
                   split: str = "all", preset: str = "tiny") -> dict:
    """{"n_pairs", "vsn_psnr_db", "mono_d1_pct", "stereo_d1_pct"} of the model made of
    ``vsn_from``'s VSN and ``smn_from``'s SMN on the ``split`` frames of ``roots``."""
    from svs_model.checkpoint import load_parts_from
    from svs_model.train.datasets import open_real_pairs, stage_dataset
    from svs_model.train.stages import SMN_PARTS, VSN_PARTS, evaluate_stage

    cfg = get_preset(preset)
    model = SVSNet(cfg)
    load_parts_from(model, vsn_from, VSN_PARTS, preset=preset)
    load_parts_from(model, smn_from, SMN_PARTS, preset=preset)
    source = open_real_pairs(roots, split, True, proxy_cache)
    labelled = [source[i] for i in range(len(source))]  # decoded once, scored twice
    cpu = torch.device("cpu")
    mono = evaluate_stage("e2e", model, stage_dataset("e2e", labelled, cfg.vsn_size_wh, cfg.smn_size_wh,
                                                      "real-pairs"), cpu, True)
    stereo = evaluate_stage("smn", model, stage_dataset("smn", labelled, cfg.vsn_size_wh, cfg.smn_size_wh,
                                                        "real-pairs"), cpu, True)
    return {"n_pairs": mono["n_images"], "vsn_psnr_db": mono["vsn_psnr_db"],
            "mono_d1_pct": mono["d1_all_pct"], "stereo_d1_pct": stereo["d1_all_pct"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vsn", required=True, help="checkpoint (name or folder) whose VSN is scored")
    p.add_argument("--smn", required=True, help="checkpoint whose SMN is scored")
    p.add_argument("--root", type=Path, action="append", required=True, help="folder of rectified pairs")
    p.add_argument("--split", default="all", choices=("all", "train", "val"))
    p.add_argument("--proxy-cache", type=Path, default=Path("runs/proxy-cache"))
    p.add_argument("--preset", default="tiny")
    args = p.parse_args(argv)
    try:
        scores = heldout_scores(args.vsn, args.smn, args.root, args.proxy_cache, args.split, args.preset)
    except SVSError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(scores))
    return 0


if __name__ == "__main__":
    sys.exit(main())
