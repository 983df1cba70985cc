"""``svs reproduce``: the paper's four tables in miniature, on fresh SVS-Synth test scenes
(plus the real frames in ../shared/data/real when present).

Every pipeline runs once per scene in each mode it is needed in; the one prediction is
scored for every table it appears in (e.g. the finetuned pipeline's ``svs`` run gives
Table 1's and Table 2's last row, Table 3's Prob_Disp row from its VSN, the mono D1 of
Table 4 and the VSN PSNR after finetuning).

Pipelines (tiny preset by default):
    pretrained = tiny-vsn + tiny-smn        ("SVS w/o end-to-end finetuning")
    finetuned  = tiny-e2e                   ("SVS", finetuned end to end)
    mixed      = tiny-e2e's VSN + tiny-smn  (Table 2: finetuned VSN, pre-finetune SMN)
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.eval import runner as ev
from svs_model.eval.report import (
    DEPTH_HEADER,
    STEREO_HEADER,
    depth_rows,
    fmt,
    markdown_table,
    stereo_row,
    write_json,
    write_text,
)

DEFAULT_NUM = 40
DEFAULT_FIGURE_SCENES = 2
STAGE_NAMES = ("vsn", "smn", "e2e")
MAX_QUADRANT_WIDTH = 621


@dataclass(frozen=True)
class Run:
    """One pipeline in one mode; ``rows`` are the table rows its prediction is scored for
    (``"prob:<row>"`` scores the VSN's primitive disparity of the same forward)."""

    name: str
    pipeline: str | None  # key of ``pipeline_specs``; None for OpenCV
    mode: str
    rows: tuple[str, ...]
    psnr_row: str | None = None


RUNS: tuple[Run, ...] = (
    Run("pretrained/svs", "pretrained", "svs", ("svs_no_finetune", "prob:prob_disp_pretrained"), "before"),
    Run("pretrained/stereo_gt_right", "pretrained", "stereo_gt_right", ("stereo_gt_right",)),
    Run("finetuned/svs", "finetuned", "svs", ("svs_finetuned", "prob:prob_disp"), "after"),
    Run("finetuned/stereo_gt_right", "finetuned", "stereo_gt_right", ("finetuned_smn_gt_right",)),
    Run("mixed/svs", "mixed", "svs", ("finetuned_vsn_pretrained_smn",)),
    Run("bm", None, "bm", ("bm",)),
    Run("sgbm", None, "sgbm", ("sgbm",)),
)
DEPTH_ROWS = ("stereo_gt_right", "svs_no_finetune", "svs_finetuned", "prob_disp", "prob_disp_pretrained",
              "finetuned_vsn_pretrained_smn", "finetuned_smn_gt_right", "bm", "sgbm")
# Table 4 / ``d1`` key -> the row whose prediction it scores
D1_ROWS = {"svs_mono": "svs_finetuned", "svs_mono_no_finetune": "svs_no_finetune", "bm": "bm",
           "sgbm": "sgbm", "stereo_gt_right": "stereo_gt_right", "finetuned_smn_gt_right": "finetuned_smn_gt_right"}
# Runs repeated on the real frames, and the ``real`` key each gets
REAL_RUNS = {"stereo_gt_right": "pretrained/stereo_gt_right", "finetuned_smn_gt_right": "finetuned/stereo_gt_right",
             "svs_mono": "finetuned/svs", "svs_mono_no_finetune": "pretrained/svs", "bm": "bm", "sgbm": "sgbm"}
FIGURE_ROWS = ("svs_finetuned", "svs_no_finetune", "prob_disp", "stereo_gt_right", "bm", "sgbm")
LABELS = {
    "stereo_gt_right": "Stereo_gt_right",
    "svs_no_finetune": "SVS, w/o end-to-end finetuned",
    "svs_finetuned": "SVS (finetuned)",
    "prob_disp": "Prob_Disp (finetuned VSN)",
    "prob_disp_pretrained": "Prob_Disp (pre-finetune VSN)",
    "finetuned_vsn_pretrained_smn": "Finetuned_synthesis",
    "finetuned_smn_gt_right": "Finetuned_stereo_gt_right",
    "svs_mono": "SVS mono (finetuned)",
    "svs_mono_no_finetune": "SVS mono (w/o finetune)",
    "bm": "OCV-BM",
    "sgbm": "OCV-SGBM",
}


# ---------------------------------------------------------------------------------------
# Checkpoints and pipelines
# ---------------------------------------------------------------------------------------

def stage_checkpoints(checkpoints: Path | None, preset: str = "tiny") -> dict[str, str]:
    """{"vsn", "smn", "e2e"} -> checkpoint folder or shipped name.

    ``checkpoints`` None -> the shipped ``<preset>-vsn`` etc.; a folder -> its three
    sub-folders of those names (what ``svs train recipe --out DIR`` writes)."""
    from svs_model.checkpoint import resolve_checkpoint

    if checkpoints is None:
        names = {s: f"{preset}-{s}" for s in STAGE_NAMES}
    else:
        root = Path(checkpoints)
        if not root.is_dir():
            raise SVSError(f"{root}: --checkpoints folder not found")
        names = {s: str(root / f"{preset}-{s}") for s in STAGE_NAMES}
        missing = [f"{preset}-{s}" for s in STAGE_NAMES if not (root / f"{preset}-{s}").is_dir()]
        if missing:
            raise SVSError(f"{root}: --checkpoints folder lacks {', '.join(missing)}/")
    for stage, name in names.items():
        resolve_checkpoint(name)
        found, _ = ev.checkpoint_parts(name)
        if found != stage:
            raise SVSError(f"{name}: checkpoint is stage {found!r}, expected {stage!r}")
    return names


def load_pipelines(names: dict[str, str], preset: str = "tiny", device: str = "cpu") -> dict:
    """The three pipelines of the tables (see the module docstring)."""
    from svs_model.pipeline import load_pipeline

    return {
        "pretrained": load_pipeline(None, preset=preset, device=device, vsn_from=names["vsn"], smn_from=names["smn"]),
        "finetuned": load_pipeline(names["e2e"], preset=preset, device=device),
        "mixed": load_pipeline(names["e2e"], preset=preset, device=device, smn_from=names["smn"]),
    }


# ---------------------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------------------

def _label(image: np.ndarray, text: str) -> np.ndarray:
    import cv2

    out = np.ascontiguousarray(image.copy())
    scale = max(0.4, image.shape[1] / 1400.0)
    thick = max(1, int(round(2 * scale)))
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    cv2.rectangle(out, (0, 0), (tw + 8, th + base + 8), (0, 0, 0), -1)
    cv2.putText(out, text, (4, th + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick, cv2.LINE_AA)
    return out


def figure_panel(sample: StereoSample, frame: ev.FramePrediction, disparity_px: np.ndarray,
                 right_view: np.ndarray | None, title: str) -> np.ndarray:
    """(2H, 2W, 3) uint8 panel: input | right view used, colour disparity | KITTI error map.

    The disparity colours are scaled to the ground truth's maximum so panels of one scene
    compare; the error map is black where the scene has no ground truth."""
    import cv2

    from svs_model.colormaps import colorize_disparity
    from svs_model.eval.metrics import disp_error_image

    h, w = sample.left.shape[:2]
    right = right_view if right_view is not None else sample.right
    right = np.zeros_like(sample.left) if right is None else cv2.resize(right, (w, h), interpolation=cv2.INTER_LINEAR)
    gt_max = None
    if sample.disparity_px is not None:
        valid = ev.gt_disparity_valid(sample)
        gt_max = float(sample.disparity_px[valid].max()) if valid.any() else None
        err = disp_error_image(disparity_px, sample.disparity_px, valid)
    else:
        err = np.zeros_like(sample.left)
    disp_rgb = colorize_disparity(np.where(disparity_px >= 0, disparity_px, -1.0), max_disp=gt_max)
    top = np.concatenate([_label(sample.left, f"{sample.source_id} input"), _label(right, "right view")], axis=1)
    bottom = np.concatenate([_label(disp_rgb, f"{title}: disparity"), _label(err, "D1 error (blue ok, red bad)")], axis=1)
    panel = np.concatenate([top, bottom], axis=0)
    if w > MAX_QUADRANT_WIDTH:  # keep the PNGs small; a quadrant at most KITTI's half width
        scale = MAX_QUADRANT_WIDTH / w
        panel = cv2.resize(panel, (2 * MAX_QUADRANT_WIDTH, int(round(2 * h * scale))), interpolation=cv2.INTER_AREA)
    return panel


# ---------------------------------------------------------------------------------------
# Scoring loop
# ---------------------------------------------------------------------------------------

@dataclass
class Scores:
    """Accumulators per row, PSNR per label, timings per run."""

    rows: dict[str, ev.ScoreAccumulator]
    psnr: dict[str, ev.ScoreAccumulator]
    timings_s: dict[str, float]


def new_scores(rows: Sequence[str], psnr_labels: Sequence[str], depth: bool, crop: str) -> Scores:
    return Scores({r: ev.ScoreAccumulator((80, 50), crop, depth=depth) for r in rows},
                  {p: ev.ScoreAccumulator((80, 50), crop, depth=False, stereo=False) for p in psnr_labels},
                  {})


def score_dataset(dataset, runs: Sequence[Run], pipelines: dict, scores: Scores, batch_size: int,
                  progress: str | None, figure_scenes: int = 0, figures: dict | None = None) -> int:
    """Run every ``run`` over ``dataset`` once, feeding each prediction to its rows.

    ``figures`` (if given) collects panel images for the first ``figure_scenes`` scenes,
    keyed ``scene<i>_<row>``. Returns the number of frames."""
    n_seen = 0
    for batch in ev.iterate_batches(dataset, batch_size, progress):
        for run in runs:
            t0 = time.perf_counter()
            frames = ev.method_predictions(run.mode, pipelines.get(run.pipeline), batch)
            scores.timings_s[run.name] = scores.timings_s.get(run.name, 0.0) + time.perf_counter() - t0
            for j, (sample, frame) in enumerate(zip(batch, frames, strict=True)):
                for row in run.rows:
                    is_prob = row.startswith("prob:")
                    key = row.split(":", 1)[1] if is_prob else row
                    if key not in scores.rows:
                        continue
                    disp = frame.prob_disparity_px if is_prob else frame.disparity_px
                    scored = ev.FramePrediction(disp, frame.density, frame.est_valid if not is_prob else None)
                    scores.rows[key].add(sample, scored)
                    scene = n_seen + j
                    if figures is not None and scene < figure_scenes and key in FIGURE_ROWS:
                        right = None if run.mode in ("bm", "sgbm") else frame.right_view
                        figures[f"scene{scene:02d}_{key}"] = figure_panel(sample, frame, disp, right, LABELS[key])
                if run.psnr_row is not None and run.psnr_row in scores.psnr:
                    scores.psnr[run.psnr_row].add_psnr(sample, frame)
        n_seen += len(batch)
    return n_seen


def rows_of(runs: Sequence[Run]) -> list[str]:
    return [r.split(":", 1)[-1] for run in runs for r in run.rows]


# ---------------------------------------------------------------------------------------
# Real frames
# ---------------------------------------------------------------------------------------

def find_real_data(explicit: Path | None) -> Path | None:
    """``--real-data`` if given (must exist), else a ``shared/data/real`` folder next to the
    working folder or the repository root; None when neither exists."""
    if explicit is not None:
        if not Path(explicit).is_dir():
            raise SVSError(f"{explicit}: --real-data folder not found")
        return Path(explicit)
    repo_root = Path(__file__).resolve().parents[2]  # svs_model/eval/reproduce.py -> the repository
    for base in (Path.cwd(), repo_root):
        cand = base.parent / "shared" / "data" / "real"
        if cand.is_dir():
            return cand
    return None


REAL_SETS = (("kitti2015", "kitti2015"), ("kitti2012", "kitti2012"), ("kitti_velodyne", "kitti_stereo_velodyne"))


def score_real(real_root: Path, pipelines: dict, batch_size: int, crop: str = "garg") -> dict:
    """On the real frames (KITTI 2015 / 2012 with their disparity GT, and the KITTI frame
    with its Velodyne scan): D1 / EPE / density and the seven depth metrics per cap of the
    stereo net, mono SVS, BM and SGBM, plus the VSN PSNR before / after finetuning."""
    from svs_model.data.kitti_stereo import KittiStereoDataset

    runs = [run for run in RUNS if run.name in REAL_RUNS.values()]
    by_run = {run.name: run.rows[0] for run in runs}
    out: dict = {"root": str(real_root)}
    for name, sub in REAL_SETS:
        folder = real_root / sub
        if not folder.is_dir():
            continue
        dataset = KittiStereoDataset(folder)
        if len(dataset) == 0:
            continue
        scores = new_scores(rows_of(runs), ("before", "after"), depth=True, crop=crop)
        n = score_dataset(dataset, runs, pipelines, scores, batch_size, progress=f"real {name}")
        entry: dict = {key: scores.rows[by_run[run_name]].result() for key, run_name in REAL_RUNS.items()}
        entry["psnr"] = {k: scores.psnr[k].psnr_result() for k in ("before", "after")}
        entry["n_frames"] = n
        out[name] = entry
    return out


# Every real frame set with GT, for the per-checkpoint table: (name, folder, reader, depth?)
REAL_TABLE_SETS = (("kitti2015", "kitti2015", "kitti", False), ("kitti2012", "kitti2012", "kitti", False),
                   ("kitti_velodyne", "kitti_stereo_velodyne", "kitti", True),
                   ("middlebury2014Q", "middlebury2014Q", "middlebury", False))
REAL_TABLE_METHODS = ("stereo_gt_right", "svs", "prob_disp")


def real_checkpoint_table(real_root: Path, checkpoints: Sequence[str], crop: str = "garg",
                          batch_size: int = 4, progress: bool = True) -> dict:
    """Every checkpoint on every real frame set with GT: the network methods its parts allow
    (``stereo_gt_right`` needs an SMN, ``prob_disp`` a VSN, ``svs`` both) beside OpenCV BM
    and SGBM. D1 / EPE everywhere; the seven depth metrics (both caps) on the KITTI frame
    with its Velodyne scan. Returns {set: {"n_frames", "bm", "sgbm", checkpoint: {method: scores}}}."""
    from svs_model.data.kitti_stereo import KittiStereoDataset
    from svs_model.data.middlebury import MiddleburyDataset
    from svs_model.modes import MODE_PARTS

    out: dict = {"root": str(real_root), "checkpoints": list(checkpoints)}
    pipelines: dict = {}
    for name, sub, reader, depth in REAL_TABLE_SETS:
        folder = Path(real_root) / sub
        if not folder.is_dir():
            continue
        dataset = KittiStereoDataset(folder) if reader == "kitti" else MiddleburyDataset(folder)
        entry: dict = {"n_frames": len(dataset)}
        bar = f"real table {name}" if progress else None
        for method in ev.OPENCV_METHODS:
            entry[method] = ev.evaluate(dataset, method, caps=(80, 50), crop=crop, depth=depth,
                                        batch_size=batch_size, progress=bar)
        for ckpt in checkpoints:
            _, parts = ev.checkpoint_parts(ckpt)
            entry[ckpt] = {}
            for method in REAL_TABLE_METHODS:
                if not set(MODE_PARTS[method]) <= set(parts):
                    continue
                key = (ckpt, method)
                if key not in pipelines:
                    pipelines[key] = ev.load_method_pipeline(method, ckpt, preset=None)
                entry[ckpt][method] = ev.evaluate(dataset, method, pipelines[key], caps=(80, 50), crop=crop,
                                                  depth=depth, batch_size=batch_size, progress=bar)
        out[name] = entry
    return out


def render_real_table(table: dict) -> str:
    """The per-checkpoint real-frame table as markdown (D1 rows, then depth rows)."""
    sets = [name for name, *_ in REAL_TABLE_SETS if name in table]
    if not sets:
        return "Real frames: none found (give --real-data DIR).\n"
    header = ("Frames", "Checkpoint", "Method", "D1-all %", "EPE px", "AbsRel (80 m)", "RMSE (80 m)",
              "d<1.25 (80 m)")
    body = []
    for name in sets:
        entry = table[name]
        rows = [("-", m, entry[m]) for m in ev.OPENCV_METHODS]
        rows += [(c, m, s) for c in table["checkpoints"] for m, s in entry.get(c, {}).items()]
        for ckpt, method, s in rows:
            d80 = s.get("cap80") or {}
            body.append([f"{name} ({entry['n_frames']})", ckpt, method, fmt(s.get("d1_all"), 2), fmt(s.get("epe"), 2),
                         fmt(d80.get("abs_rel")), fmt(d80.get("rmse")), fmt(d80.get("a1"))])
    return markdown_table(header, body) + "\n"


# ---------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------

def depth_table(results: dict, rows: Sequence[str], caps: Sequence[int], keys: Sequence[str] = ev.DEPTH_KEYS,
                extra_cols: dict | None = None, extra_header: Sequence[str] = ()) -> str:
    header = ("Approach", *extra_header, "cap", *DEPTH_HEADER[: len(keys)])
    body = []
    for cap in caps:
        for row in rows:
            cells = [LABELS[row], *((extra_cols or {}).get(row, ()))]
            body += depth_rows(cells, results[row], (cap,), keys)
    return markdown_table(header, body)


def render_markdown(report: dict) -> str:
    """The four tables (and the real-frame table) as markdown."""
    meta = report["meta"]
    caps = (80, 50)
    tick, cross = "yes", "no"
    lines = [
        f"# SVS reproduce: {meta['num']} SVS-Synth test scenes "
        f"(seeds {meta['seed']}..{meta['seed'] + meta['num'] - 1}, {meta['size_wh'][0]}x{meta['size_wh'][1]}, "
        f"{meta['crop']} crop)",
        "",
        f"Checkpoints: vsn `{meta['checkpoints']['vsn']}`, smn `{meta['checkpoints']['smn']}`, "
        f"e2e `{meta['checkpoints']['e2e']}`.",
        "",
        "## Table 1: depth from a single view (paper Table 1)",
        "",
        depth_table(report, ("stereo_gt_right", "svs_no_finetune", "svs_finetuned"), caps),
        "",
        "## Table 2: which sub-network the finetuning helps (paper Table 2)",
        "",
        depth_table(report, ("svs_no_finetune", "finetuned_vsn_pretrained_smn", "stereo_gt_right",
                             "finetuned_smn_gt_right", "svs_finetuned"), caps,
                    extra_header=("FT VSN", "FT SMN"),
                    extra_cols={"svs_no_finetune": (cross, cross), "finetuned_vsn_pretrained_smn": (tick, cross),
                                "stereo_gt_right": (cross, cross), "finetuned_smn_gt_right": (cross, tick),
                                "svs_finetuned": (tick, tick)}),
        "",
        "## Table 3: the VSN's primitive disparity against the full pipeline (paper Table 3)",
        "",
        depth_table(report, ("svs_finetuned", "prob_disp", "prob_disp_pretrained"), caps, keys=ev.DEPTH_KEYS[:4]),
        "",
        "## Table 4: stereo D1 of mono SVS against stereo matchers on the true pairs (paper Table 4)",
        "",
        markdown_table(STEREO_HEADER, [stereo_row(LABELS[k], report["d1"][k]) for k in report["d1"]]),
        "",
        f"VSN PSNR (synthetic vs real right view): before finetuning {fmt(report['psnr']['before'], 2)} dB, "
        f"after {fmt(report['psnr']['after'], 2)} dB.",
    ]
    real = report.get("real") or {}
    sets = [name for name, _ in REAL_SETS if name in real]
    if sets:
        lines += ["", "## Real frames (the synthetic-to-real gap)", ""]
        body = []
        for name in sets:
            for key in REAL_RUNS:
                body.append([f"{name} ({real[name]['n_frames']} frame)", *stereo_row(LABELS[key], real[name][key])])
        lines.append(markdown_table(("Frames", *STEREO_HEADER), body))
        body = []
        for name in sets:
            for key in REAL_RUNS:
                body += depth_rows([f"{name} ({real[name]['n_frames']} frame)", LABELS[key]], real[name][key], (80,))
        lines += ["", markdown_table(("Frames", "Approach", "cap", *DEPTH_HEADER), body)]
        psnr = "; ".join(f"{n}: before {fmt(real[n]['psnr']['before'], 2)} dB, after "
                         f"{fmt(real[n]['psnr']['after'], 2)} dB" for n in sets)
        lines += ["", f"VSN PSNR on real frames: {psnr}."]
        if report.get("real_table"):
            lines += ["", "## Real frames: every shipped checkpoint", "",
                      render_real_table(report["real_table"]).rstrip()]
    else:
        lines += ["", "Real frames: none found (give --real-data DIR)."]
    lines += ["", f"Timings: {meta['timings_s']['total']:.1f} s in all "
              f"({', '.join(f'{k} {v:.1f} s' for k, v in meta['timings_s'].items() if k != 'total')})."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------

def reproduce(out_dir: Path, num: int = DEFAULT_NUM, seed: int = ev.TEST_SEED_BASE,
              size_wh: tuple[int, int] = ev.DEFAULT_SIZE_WH, checkpoints: Path | None = None,
              real_data: Path | None = None, use_real: bool = True, preset: str = "tiny", crop: str = "garg",
              batch_size: int = 4, figure_scenes: int = DEFAULT_FIGURE_SCENES, device: str = "cpu",
              progress: bool = True, real_checkpoints: Sequence[str] | None = None) -> tuple[dict, str]:
    """Render ``num`` test scenes, score every row, write OUT/reproduce.{md,json} and
    OUT/figures/*.png (only once everything is computed). Returns (report, markdown)."""
    from svs_model.io_utils import write_image_rgb

    t_start = time.perf_counter()
    if num < 1:
        raise SVSError(f"--num: need at least 1 scene, got {num}")
    if batch_size < 1:
        raise SVSError(f"--batch-size: need at least 1, got {batch_size}")
    out_dir = Path(out_dir)
    names = stage_checkpoints(checkpoints, preset)
    real_root = find_real_data(real_data) if use_real else None

    t0 = time.perf_counter()
    pipelines = load_pipelines(names, preset=preset, device=device)
    timings = {"load": time.perf_counter() - t0}

    scenes = ev.SynthTestScenes(num, seed=seed, size_wh=size_wh)
    scores = new_scores(rows_of(RUNS), ("before", "after"), depth=True, crop=crop)
    figures: dict[str, np.ndarray] = {}
    t0 = time.perf_counter()
    score_dataset(scenes, RUNS, pipelines, scores, batch_size, "reproduce" if progress else None,
                  figure_scenes=figure_scenes, figures=figures)
    timings["synth_total"] = time.perf_counter() - t0
    timings.update({k: v for k, v in scores.timings_s.items()})
    timings["render_and_score"] = max(0.0, timings["synth_total"] - sum(scores.timings_s.values()))

    report: dict = {row: scores.rows[row].depth_result() for row in DEPTH_ROWS}
    report["d1"] = {key: scores.rows[row].stereo_result() for key, row in D1_ROWS.items()}
    report["psnr"] = {k: scores.psnr[k].psnr_result() for k in ("before", "after")}
    t0 = time.perf_counter()
    report["real"] = score_real(real_root, pipelines, batch_size, crop) if real_root is not None else {}
    timings["real"] = time.perf_counter() - t0
    if real_root is not None:
        from svs_model.checkpoint import shipped_names

        t0 = time.perf_counter()
        report["real_table"] = real_checkpoint_table(real_root, list(real_checkpoints or shipped_names()),
                                                     crop, batch_size, progress)
        timings["real_table"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    report["meta"] = {"seed": seed, "num": num, "size_wh": list(size_wh), "crop": crop, "preset": preset,
                      "checkpoints": names, "device": device, "batch_size": batch_size,
                      "figures": sorted(f"figures/{k}.png" for k in figures), "timings_s": timings}
    markdown = render_markdown(report)

    fig_dir = out_dir / "figures"
    for key, image in figures.items():
        write_image_rgb(fig_dir / f"{key}.png", image)
    write_text(out_dir / "reproduce.md", markdown)
    write_json(out_dir / "reproduce.json", report)
    return report, markdown
