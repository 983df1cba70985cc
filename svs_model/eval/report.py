"""What a score dict looks like on paper: markdown tables in the paper's layout, and
standard JSON (NaN/inf written as null), both written atomically."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from svs_model.eval.runner import DEPTH_KEYS

DEPTH_HEADER = ("AbsRel", "SqRel", "RMSE", "RMSElog", "d<1.25", "d<1.25^2", "d<1.25^3")
CAP_LABEL = {80: "0-80 m", 50: "1-50 m"}


def fmt(value, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def depth_rows(label_cells: Sequence[str], scores: dict, caps: Sequence[int],
               keys: Sequence[str] = DEPTH_KEYS) -> list[list[str]]:
    """One row per cap: label cells, cap, then ``keys``."""
    rows = []
    for cap in caps:
        m = scores.get(f"cap{cap}") or {}
        rows.append([*label_cells, CAP_LABEL[cap], *(fmt(m.get(k)) for k in keys)])
    return rows


def stereo_row(label: str, scores: dict) -> list[str]:
    """D1-bg, D1-fg, D1-all in % (2 decimals), EPE in px, density in %."""
    return [label, fmt(scores.get("d1_bg"), 2), fmt(scores.get("d1_fg"), 2), fmt(scores.get("d1_all"), 2),
            fmt(scores.get("epe"), 2), fmt(scores.get("density"), 1)]


STEREO_HEADER = ("Method", "D1-bg", "D1-fg", "D1-all", "EPE", "density %")


def eval_markdown(label: str, scores: dict, caps: Sequence[int]) -> str:
    """``svs eval`` output: the depth table (both caps, the paper's Table 1 layout) and the
    stereo row (the paper's KITTI 2015 table layout) when the dataset has disparity GT."""
    parts = []
    if any(f"cap{c}" in scores for c in caps):
        parts.append(markdown_table(("Approach", "cap", *DEPTH_HEADER), depth_rows([label], scores, caps)))
    if scores.get("n_pixels"):
        parts.append(markdown_table(STEREO_HEADER, [stereo_row(label, scores)]))
    if scores.get("psnr_db") is not None:
        parts.append(f"VSN PSNR (synthetic vs real right view): {scores['psnr_db']:.2f} dB")
    return "\n\n".join(parts) + "\n"



def json_ready(obj):
    """Floats that are NaN / inf become None so the JSON is standard."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: Path, obj: dict) -> None:
    """Standard JSON (no NaN), written atomically."""
    import json

    from svs_model.io_utils import atomic_path

    text = json.dumps(json_ready(obj), indent=2, sort_keys=False, allow_nan=False)
    with atomic_path(path) as tmp:
        tmp.write_text(text + "\n")


def write_text(path: Path, text: str) -> None:
    from svs_model.io_utils import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(text)
