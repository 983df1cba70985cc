"""The inference modes, in one place: what each runs and which trained parts it reads.

Torch-free (the CLI checks ``--mode`` before torch loads). ``svs``: VSN -> selection ->
upsampling -> SMN on the synthetic right view (paper Sec. 3); ``stereo_gt_right``: the SMN
on the real right view (the paper's upper bound); ``prob_disp``: the VSN's expected
disparity alone.
"""

from __future__ import annotations

MODES = ("svs", "stereo_gt_right", "prob_disp")
# The mode that matches a real right view (the others need only the left image).
STEREO_MODE = "stereo_gt_right"
# The trained network parts each mode reads; a checkpoint without them would run freshly
# initialised weights and print plausible-looking garbage.
MODE_PARTS: dict[str, tuple[str, ...]] = {
    "svs": ("vsn", "upsample", "smn"),
    "prob_disp": ("vsn",),
    "stereo_gt_right": ("smn",),
}

__all__ = ["MODES", "MODE_PARTS", "STEREO_MODE"]
