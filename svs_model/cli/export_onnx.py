"""``svs export-onnx``: the whole SVSNet of a checkpoint as one ONNX graph."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from svs_model.cli.common_options import CHECKPOINT_HELP
from svs_model.config import DEFAULT_CHECKPOINT
from svs_model.errors import SVSError

MODE_HELP = ("svs (VSN -> selection -> upsampling -> SMN) | stereo_gt_right (the SMN matches a real "
             "right view, input right_smn) | prob_disp (the VSN alone)")


def export_onnx(
    out: Annotated[Path, typer.Option(help="The .onnx file to write.")],
    checkpoint: Annotated[str, typer.Option(help=CHECKPOINT_HELP)] = DEFAULT_CHECKPOINT,
    mode: Annotated[str, typer.Option(help=MODE_HELP)] = "svs",
    size: Annotated[str | None, typer.Option(help="VSN input WxH (default the checkpoint's, e.g. 320x96 for "
                                                  "tiny; the SMN runs at 2x).")] = None,
) -> None:
    """Export a checkpoint's networks as one ONNX graph for ONNX Runtime, OpenVINO and others.

    Inputs left_vsn (B, 3, h, w) [+ left_smn, right_smn at 2x], float32 RGB in [0, 1], NCHW;
    outputs disparity (SMN-input px), prob_volume, right_view, prob_disparity, pyramid_*.
    The file's metadata records preset, mode, sizes and a hash of the weights. Checked with
    onnx.checker and against PyTorch's outputs in an installed runtime.
    """
    from svs_model.cli import options
    from svs_model.runtime import EXPORT_MODES

    options.check_choice(mode, EXPORT_MODES, "--mode")
    size_wh = options.parse_size(size) if size is not None else None
    if out.suffix.lower() != ".onnx":
        raise SVSError(f"{out}: --out must end in .onnx")
    options.check_writable_file(out, "--out")

    from svs_model.checkpoint import load_checkpoint
    from svs_model.pipeline import require_parts
    from svs_model.runtime.onnx_export import export_onnx as export
    from svs_model.runtime.onnx_export import require_module

    require_module("onnx", "svs export-onnx")
    require_parts(mode, checkpoint, option="--mode", allow_none=False)
    model, info = load_checkpoint(checkpoint)
    report = export(model, out, mode=mode, size_wh=size_wh, checkpoint=Path(info["path"]).name)
    meta = report.metadata
    typer.echo(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB): {meta['preset']}, mode {mode}, "
               f"VSN {meta['vsn_size']}, SMN {meta['smn_size']}; onnx.checker passed")
    typer.echo(f"inputs: {meta['inputs'].replace(',', ', ')}; outputs: {meta['outputs'].replace(',', ', ')}")
    if report.checked_with is None:
        typer.echo("not compared with PyTorch: neither onnxruntime nor openvino is installed "
                   "(pip install 'svs[onnx]')")
    else:
        worst = ", ".join(f"{k} {v:.2g}" for k, v in report.max_abs_diff.items()
                          if not k.startswith("pyramid_"))
        typer.echo(f"matches PyTorch in {report.checked_with} (largest differences: {worst})")
