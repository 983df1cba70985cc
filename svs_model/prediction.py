"""The prediction record: everything the viewers and the evaluation need from one frame.

The viewers (``svs_viz``) depend on the model only through this record and
``svs_model.geometry``; they never reach into the networks."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from svs_model.camera import Camera, ResolvedCamera
from svs_model.canonical import CanonicalWarp, resize_warp, unwarp_map

MODES = ("svs", "stereo_gt_right", "prob_disp")
# The trained network parts each mode reads; a checkpoint without them would run freshly
# initialised weights and print plausible-looking garbage.
MODE_PARTS: dict[str, tuple[str, ...]] = {
    "svs": ("vsn", "upsample", "smn"),
    "prob_disp": ("vsn",),
    "stereo_gt_right": ("smn",),
}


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
        camera: the camera of the original image (``SVSPipeline`` always sets it: the
            resolved camera, ``resolved_camera.source`` says from where).
        depth_m: (H, W) float32 metres (+inf where disparity <= 0) when ``camera`` is set.
        mode: one of ``MODES``.
        net_size_wh: (w, h) of the VSN input; the SMN ran at 2x that.
        timings_ms: wall time per stage.
        net_warp: the ``svs_model.canonical.CanonicalWarp`` from the image's pixels to the
            VSN's frame (``right_view``, ``prob_volume`` and ``prob_disparity`` live in that
            frame): the canonical camera's frame, or a plain resize for the resized presets
            (a record built without one gets the resize of the image onto the volume).
        channel_px: image pixels of disparity (for the image's own baseline) per VSN channel
            step: the baseline ratio / net_warp.sx (0 given: 1 / net_warp.sx).
        resolved_camera: the ``ResolvedCamera`` (camera, source, detail) the pipeline used.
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
    net_warp: CanonicalWarp | None = None
    channel_px: float = 0.0
    resolved_camera: ResolvedCamera | None = None

    def __post_init__(self) -> None:
        if self.net_warp is None:
            h, w = self.image.shape[:2]
            self.net_warp = resize_warp((w, h), (self.prob_volume.shape[2], self.prob_volume.shape[1]))
        if not self.channel_px:
            self.channel_px = 1.0 / self.net_warp.sx

    @property
    def camera_source(self) -> str:
        """Where the camera came from: calibration, flags, exif, assumed ("" when not known)."""
        return "" if self.resolved_camera is None else self.resolved_camera.source

    @property
    def px_per_channel(self) -> float:
        """Disparity in the image's pixels (for its own baseline) of one VSN channel step."""
        return self.channel_px

    def primitive_disparity_px(self) -> np.ndarray:
        """(H, W) float32 the VSN's primitive disparity ``prob_disparity`` in the image's
        pixels: unwarped (nearest) like ``disparity_px`` and scaled by ``px_per_channel``."""
        return unwarp_map(self.prob_disparity.astype(np.float32), self.net_warp) * np.float32(self.channel_px)

    def net_pixel(self, x: float, y: float) -> tuple[int, int]:
        """The VSN frame's pixel (column, row) under image pixel (x, y), clipped to the frame."""
        xn, yn = self.net_xy(x, y)
        h, w = self.prob_volume.shape[1:]
        return int(np.clip(round(xn), 0, w - 1)), int(np.clip(round(yn), 0, h - 1))

    def net_xy(self, x: float, y: float) -> tuple[float, float]:
        """Image pixel (x, y) -> (x, y) in the VSN's frame (the volume's pixels)."""
        return self.net_warp.sx * x + self.net_warp.tx, self.net_warp.sy * y + self.net_warp.ty

    @property
    def num_disparities(self) -> int:
        return int(self.prob_volume.shape[0])

    def entropy(self) -> np.ndarray:
        """(h, w) float32 entropy of P in nats (0 = certain, log D = uniform)."""
        p = np.clip(self.prob_volume.astype(np.float32), 1e-12, 1.0)
        return -(p * np.log(p)).sum(axis=0)
