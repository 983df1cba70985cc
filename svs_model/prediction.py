"""The prediction record: everything the viewers and the evaluation need from one frame.

The viewers (``svs_viz``) run the model through ``svs_model.pipeline`` (``load_pipeline``,
``SVSPipeline.predict``) and read what it predicted only through this record. Beside it they
import the shared pieces (camera, canonical, geometry, io_utils, colormaps, errors), the
checkpoint list (checkpoint, config), the data checks and calibration readers, SVS-Synth's
scenes (the demo) and evaluation's metrics, protocols and baselines (so the explorer's scores
are ``svs eval``'s). They never import the networks, the ops, training, the ONNX runtime or
the CLI (``tests/test_layers.py``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from svs_model.camera import Camera
from svs_model.modes import MODE_PARTS, MODES  # noqa: F401  (their old import path)


@dataclass
class Prediction:
    """One frame's prediction. Shapes: original image H x W, network (VSN) h x w, D channels.

    Attributes:
        image: (H, W, 3) uint8 RGB input, as given.
        right_view: (h, w, 3) uint8 synthetic right view at VSN resolution (the real right
            view, resized, in ``stereo_gt_right`` mode).
        prob_volume: (D, h, w) float32 softmax over disparities 0..D-1 (VSN pixels).
        prob_disparity: (h, w) float32 expectation sum_d d * P_d in VSN pixels.
        disparity_px: (H, W) float32 final disparity in original-image pixels (the
            primitive disparity, upsampled and rescaled, in ``prob_disp`` mode).
        pyramid: SMN predictions coarse to fine, each (h_l, w_l) float32 in pixels of the
            SMN input at that level; empty in ``prob_disp`` mode.
        camera: the camera of the original image, or None.
        depth_m: (H, W) float32 metres (0 where disparity <= 0) when ``camera`` is known.
        mode: one of ``MODES``.
        net_size_wh: (w, h) of the VSN input; the SMN ran at 2x that.
        timings_ms: wall time per stage.
        net_warp: canonical presets: the ``svs_model.canonical.CanonicalWarp`` from the
            image's pixels to the VSN's frame (``right_view``, ``prob_volume`` and
            ``prob_disparity`` live in that frame); None: the whole image was resized.
        channel_px: image pixels of disparity per VSN channel (0: the width ratio;
            ``px_per_channel`` reads it).
    """

    image: np.ndarray
    right_view: np.ndarray
    prob_volume: np.ndarray
    prob_disparity: np.ndarray
    disparity_px: np.ndarray
    pyramid: list[np.ndarray] = field(default_factory=list)
    camera: Camera | None = None
    depth_m: np.ndarray | None = None
    mode: str = "svs"
    net_size_wh: tuple[int, int] = (0, 0)
    timings_ms: dict = field(default_factory=dict)
    net_warp: object | None = None
    channel_px: float = 0.0

    @property
    def px_per_channel(self) -> float:
        """Disparity in the image's pixels (for its own baseline) of one VSN channel step:
        the canonical frame's scale and baseline ratio, else the width ratio of the resize."""
        return self.channel_px or self.image.shape[1] / self.prob_volume.shape[2]

    def net_pixel(self, x: float, y: float) -> tuple[int, int]:
        """The VSN frame's pixel (column, row) under image pixel (x, y), clipped to the frame."""
        xn, yn = self.net_xy(x, y)
        h, w = self.prob_volume.shape[1:]
        return int(np.clip(round(xn), 0, w - 1)), int(np.clip(round(yn), 0, h - 1))

    def net_xy(self, x: float, y: float) -> tuple[float, float]:
        """Image pixel (x, y) -> (x, y) in the VSN's frame (the volume's pixels)."""
        if self.net_warp is not None:
            return self.net_warp.sx * x + self.net_warp.tx, self.net_warp.sy * y + self.net_warp.ty
        h, w = self.image.shape[:2]
        nw, nh = self.prob_volume.shape[2], self.prob_volume.shape[1]
        return (x + 0.5) * nw / w - 0.5, (y + 0.5) * nh / h - 0.5

    @property
    def num_disparities(self) -> int:
        return int(self.prob_volume.shape[0])

    def entropy(self) -> np.ndarray:
        """(h, w) float32 entropy of P in nats (0 = certain, log D = uniform)."""
        p = np.clip(self.prob_volume.astype(np.float32), 1e-12, 1.0)
        return -(p * np.log(p)).sum(axis=0)
