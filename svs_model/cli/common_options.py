"""The options every command that runs the model shares (``svs predict``, ``eval``, ``log``,
``view``, ``export``, ``demo``): one name, help text and default each, so ``--help`` reads the
same on all of them and a value means the same thing everywhere.

Torch-free (``svs --help`` stays fast); the values are checked by
``svs_model.cli.options.check_model_options`` before torch is imported."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from svs_model.camera import KITTI_SIZE_WH
from svs_model.config import DEFAULT_CHECKPOINT, SYNTH_CHECKPOINT
from svs_model.runtime import BACKEND_HELP

DEFAULT_PRECISION = "fp32"
DEFAULT_DEVICE = "cpu"
DEFAULT_BACKEND = "torch"
KITTI_SIZE_TEXT = f"{KITTI_SIZE_WH[0]}x{KITTI_SIZE_WH[1]}"  # the synth scenes' default --size

# The shipped checkpoints, read from the package folder (torch-free, unlike svs_model.checkpoint).
WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"


def checkpoint_help(default: str) -> str:
    """The --checkpoint help of a command whose default is ``default``: the default and the
    other shipped names, all derived, so the text follows ``DEFAULT_CHECKPOINT`` /
    ``SYNTH_CHECKPOINT`` when they change."""
    shipped = sorted(p.name for p in WEIGHTS_DIR.iterdir() if (p / "config.json").is_file()) \
        if WEIGHTS_DIR.is_dir() else []
    others = ", ".join(n for n in shipped if n != default)
    # (no square brackets in help texts: the help renderer reads them as markup)
    return (f"Checkpoint folder or shipped name (default {default}"
            + (f"; also {others}" if others else "") + "; svs_model/weights/README.md).")


CHECKPOINT_HELP = checkpoint_help(DEFAULT_CHECKPOINT)
SYNTH_CHECKPOINT_HELP = checkpoint_help(SYNTH_CHECKPOINT)
PRECISION_HELP = ("fp32 | bf16 (bfloat16 convolutions: 1.4-3x faster on CPUs with AMX, slower without; "
                  "--backend torch or openvino).")
DEVICE_HELP = ("torch device: cpu, cuda, cuda:1, ... (--backend torch; the ONNX backends run "
               "on the CPU).")
CALIB_HELP = ("Camera calibration: KITTI raw calib_cam_to_cam.txt, KITTI object calib.txt, "
              "Middlebury calib.txt or camera.json (docs/camera.md). Without it or --fx and "
              "--baseline, depth uses KITTI's camera scaled to the image and says so.")
FX_HELP = "Focal length in px of the input image (with --baseline, instead of --calib)."
FY_HELP = "Vertical focal length in px (default: --fx)."
CX_HELP = "Principal point x in px of the input image (default: the image centre)."
CY_HELP = "Principal point y in px of the input image (default: the image centre)."
BASELINE_HELP = "Stereo baseline in metres (with --fx)."

CheckpointOpt = Annotated[str, typer.Option(help=CHECKPOINT_HELP)]
PrecisionOpt = Annotated[str, typer.Option(help=PRECISION_HELP)]
DeviceOpt = Annotated[str, typer.Option(help=DEVICE_HELP)]
BackendOpt = Annotated[str, typer.Option(help=BACKEND_HELP)]
CalibOpt = Annotated[Path | None, typer.Option(help=CALIB_HELP)]
FxOpt = Annotated[float | None, typer.Option(help=FX_HELP)]
FyOpt = Annotated[float | None, typer.Option(help=FY_HELP)]
CxOpt = Annotated[float | None, typer.Option(help=CX_HELP)]
CyOpt = Annotated[float | None, typer.Option(help=CY_HELP)]
BaselineOpt = Annotated[float | None, typer.Option(help=BASELINE_HELP)]

# The option names, for the tests and the docs: every model command takes MODEL_OPTIONS;
# the commands that take the user's images (and `svs demo`, for uploads) take CAMERA_OPTIONS.
MODEL_OPTIONS = ("--checkpoint", "--precision", "--device", "--backend")
CAMERA_OPTIONS = ("--calib", "--fx", "--fy", "--cx", "--cy", "--baseline")

__all__ = [
    "BASELINE_HELP", "CALIB_HELP", "CAMERA_OPTIONS", "CHECKPOINT_HELP", "CX_HELP", "CY_HELP",
    "SYNTH_CHECKPOINT_HELP", "checkpoint_help",
    "SYNTH_CHECKPOINT", "DEFAULT_BACKEND", "DEFAULT_CHECKPOINT", "DEFAULT_DEVICE", "DEFAULT_PRECISION", "DEVICE_HELP",
    "FX_HELP", "FY_HELP", "MODEL_OPTIONS", "PRECISION_HELP", "BackendOpt", "BaselineOpt",
    "CalibOpt", "CheckpointOpt", "CxOpt", "CyOpt", "DeviceOpt", "FxOpt", "FyOpt", "PrecisionOpt",
]
