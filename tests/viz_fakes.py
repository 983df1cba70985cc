"""A stand-in for ``SVSPipeline`` so the explorer's tests need no network weights.

``FakePipeline.predict`` returns a real ``Prediction`` whose probability volume is a
softmax peaked at a known disparity per pixel (a ground plane: larger near the bottom),
so tests can check numbers against the construction."""

from __future__ import annotations

import cv2
import numpy as np

from svs_model.camera import Camera
from svs_model.geometry import disparity_to_depth, resize_disparity
from svs_model.prediction import Prediction


def peak_disparity(h: int, w: int, num_disparities: int) -> np.ndarray:
    """(h, w) float32 VSN-pixel disparity of the fake scene: 2 at the top row .. D-3 at the bottom,
    plus a column ramp so every pixel differs."""
    rows = np.linspace(2.0, num_disparities - 3.0, h, dtype=np.float32)[:, None]
    cols = np.linspace(0.0, 0.9, w, dtype=np.float32)[None, :]
    return rows + cols


def fake_prediction(image: np.ndarray, camera: Camera | None = None, net_wh: tuple[int, int] = (320, 96),
                    num_disparities: int = 33, mode: str = "svs", sharpness: float = 2.0) -> Prediction:
    """A Prediction for ``image`` (H, W, 3) uint8 with P_d = softmax(-sharpness (d - d0)^2)."""
    w, h = net_wh
    d0 = peak_disparity(h, w, num_disparities)
    d = np.arange(num_disparities, dtype=np.float32)[:, None, None]
    logits = -sharpness * (d - d0[None]) ** 2
    prob = np.exp(logits - logits.max(axis=0, keepdims=True))
    prob = (prob / prob.sum(axis=0, keepdims=True)).astype(np.float32)
    expectation = (prob * d).sum(axis=0).astype(np.float32)
    small = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
    right = np.roll(small, -3, axis=1)
    ih, iw = image.shape[:2]
    disp = resize_disparity(expectation + (0.5 if mode == "stereo_gt_right" else 0.0), iw, ih)
    depth = None if camera is None else disparity_to_depth(disp, camera.fx, camera.baseline_m)
    return Prediction(image=image, right_view=right, prob_volume=prob, prob_disparity=expectation,
                      disparity_px=disp, pyramid=[disp[::4, ::4]], camera=camera, depth_m=depth,
                      mode=mode, net_size_wh=(w, h))


class FakePipeline:
    """Has ``predict`` with SVSPipeline's signature; counts calls per mode."""

    def __init__(self, net_wh: tuple[int, int] = (320, 96), num_disparities: int = 33):
        self.net_wh = net_wh
        self.num_disparities = num_disparities
        self.calls: dict[str, int] = {}

    def predict(self, image_rgb_uint8, right=None, camera=None, mode="svs") -> Prediction:
        self.calls[mode] = self.calls.get(mode, 0) + 1
        camera = getattr(camera, "camera", camera)  # a ResolvedCamera, as SVSPipeline takes it
        if camera is not None and (camera.width, camera.height) != image_rgb_uint8.shape[1::-1]:
            camera = camera.resized(image_rgb_uint8.shape[1], image_rgb_uint8.shape[0])
        return fake_prediction(image_rgb_uint8, camera, self.net_wh, self.num_disparities, mode)


def textured_image(h: int, w: int, seed: int = 0) -> np.ndarray:
    """(h, w, 3) uint8 smooth random texture (cheap, compresses like a photo)."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 255, (max(h // 8, 2), max(w // 8, 2), 3), dtype=np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def png_bomb(path, side: int = 20000, rows_per_chunk: int = 500) -> None:
    """Write a valid ``side`` x ``side`` RGB PNG of zeros: a few hundred KB on disk, but
    side * side * 3 bytes (1.2 GB at 20000) once decoded. Written row block by row block
    so making it never holds the image."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    comp = zlib.compressobj(9)
    block = (b"\x00" + bytes(side * 3)) * rows_per_chunk
    parts = []
    for start in range(0, side, rows_per_chunk):
        n = min(rows_per_chunk, side - start)
        parts.append(comp.compress(block if n == rows_per_chunk else block[: n * (side * 3 + 1)]))
    parts.append(comp.flush())
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", side, side, 8, 2, 0, 0, 0)))
        f.write(chunk(b"IDAT", b"".join(parts)))
        f.write(chunk(b"IEND", b""))
