"""Training augmentations (paper Sec. 3.2-3.4 and 4.2; docs/method.md) as pure functions StereoSample -> StereoSample.

Geometry rules every function keeps:
- images are resized with area/linear interpolation; every ground-truth map with nearest
  (centre-aligned), so a sparse map stays sparse and no invalid 0 leaks into a valid pixel;
- disparity values are multiplied by the width scale (they are pixels of the new image);
  depth values do not change; the camera goes through Camera.resized / Camera.cropped.

Scales are relative to ``base_scale``: the paper resizes KITTI's 1242 px by s / 1.9 to reach
~640 for a 640x192 VSN; by default ``base_scale`` follows the output width, so a 320x96 VSN
(the tiny preset) gets s / 3.8 and sees the same field of view."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.geometry import resize_rgb

PAPER_VSN_WH = (640, 192)
PAPER_VSN_BASE_SCALE = 1 / 1.9
PAPER_E2E_WH = (1280, 384)
GT_FIELDS = ("disparity_px", "valid", "depth_m", "noc_mask", "obj_map", "disparity_right_px")
DISPARITY_FIELDS = ("disparity_px", "disparity_right_px")  # values scale with the width


def resize_nearest(a: np.ndarray, width: int, height: int) -> np.ndarray:
    """A label map (H, W) of any dtype, bool included, resized nearest (centre-aligned)."""
    dtype = a.dtype
    src = a.astype(np.uint8) if dtype == np.bool_ else a
    out = cv2.resize(src, (width, height), interpolation=cv2.INTER_NEAREST_EXACT)
    return out.astype(bool) if dtype == np.bool_ else out


def resize_sample(sample: StereoSample, width: int, height: int) -> StereoSample:
    """Resize the whole frame to ``width`` x ``height`` (disparity x width scale)."""
    w, h = sample.size_wh
    if (w, h) == (width, height):
        return replace(sample, meta=dict(sample.meta))
    sx = width / w
    out = replace(
        sample,
        left=resize_rgb(sample.left, width, height),
        right=None if sample.right is None else resize_rgb(sample.right, width, height),
        camera=None if sample.camera is None else sample.camera.resized(width, height),
        meta=dict(sample.meta),
    )
    for name in GT_FIELDS:
        a = getattr(sample, name)
        if a is not None:
            a = resize_nearest(a, width, height)
            setattr(out, name, a * np.float32(sx) if name in DISPARITY_FIELDS else a)
    return out


def crop_sample(sample: StereoSample, left: int, top: int, width: int, height: int) -> StereoSample:
    """The window [top:top+height, left:left+width] of every map."""
    w, h = sample.size_wh
    if left < 0 or top < 0 or left + width > w or top + height > h:
        raise SVSError(f"{sample.source_id or 'sample'}: crop {width}x{height}+{left}+{top} "
                       f"outside the {w}x{h} image")
    win = (slice(top, top + height), slice(left, left + width))
    out = replace(sample, meta={**sample.meta, "crop_xywh": (left, top, width, height)},
                  camera=None if sample.camera is None else sample.camera.cropped(left, top, width, height))
    for name in ("left", "right", *GT_FIELDS):
        a = getattr(sample, name)
        if a is not None:
            setattr(out, name, np.ascontiguousarray(a[win]))
    return out


def center_crop(sample: StereoSample, width: int, height: int) -> StereoSample:
    w, h = sample.size_wh
    return crop_sample(sample, (w - width) // 2, (h - height) // 2, width, height)


def random_crop(sample: StereoSample, rng: np.random.Generator, width: int, height: int) -> StereoSample:
    w, h = sample.size_wh
    if width > w or height > h:
        raise SVSError(f"{sample.source_id or 'sample'}: crop {width}x{height} larger than the "
                       f"{w}x{h} image")
    return crop_sample(sample, int(rng.integers(0, w - width + 1)), int(rng.integers(0, h - height + 1)),
                       width, height)


def flip_swap(sample: StereoSample) -> StereoSample:
    """Mirror both views and swap them: the flipped right becomes the new left, so the new
    pair is again a left/right pair with positive disparity. The left view's ground truth
    belongs to the old left and is dropped (set to None), except a right-view disparity
    (``disparity_right_px``), which becomes the new left view's, and the old left view's
    disparity the new right view's."""
    if sample.right is None:
        raise SVSError(f"{sample.source_id or 'sample'}: flip_swap needs a right view")
    cam = sample.camera
    if cam is not None:
        cam = replace(cam, cx=cam.width - 1 - cam.cx)
    out = replace(sample, left=np.ascontiguousarray(sample.right[:, ::-1]),
                  right=np.ascontiguousarray(sample.left[:, ::-1]), camera=cam,
                  meta={**sample.meta, "flipped": True})
    for name in GT_FIELDS:
        setattr(out, name, None)
    if sample.disparity_right_px is not None:
        out.disparity_px = np.ascontiguousarray(sample.disparity_right_px[:, ::-1])
        out.valid = out.disparity_px > 0
        if sample.disparity_px is not None:
            old = sample.disparity_px if sample.valid is None else np.where(sample.valid, sample.disparity_px, 0)
            out.disparity_right_px = np.ascontiguousarray(old[:, ::-1]).astype(np.float32)
    return out


def scale_colour(sample: StereoSample, factor: float) -> StereoSample:
    """Both views times one brightness factor, clipped to uint8."""
    def mul(img: np.ndarray | None) -> np.ndarray | None:
        if img is None:
            return None
        return np.clip(img.astype(np.float32) * factor + 0.5, 0, 255).astype(np.uint8)

    return replace(sample, left=mul(sample.left), right=mul(sample.right),
                   meta={**sample.meta, "colour_factor": float(factor)})


def scale_and_center_crop(sample: StereoSample, scale: float, out_wh: tuple[int, int],
                          rng: np.random.Generator | None = None) -> StereoSample:
    """Resize by ``scale`` (raised if needed so the crop fits), then crop ``out_wh``: centred,
    or anywhere in the frame when ``rng`` is given."""
    w, h = sample.size_wh
    scale = max(scale, out_wh[0] / w, out_wh[1] / h)
    new_w, new_h = max(out_wh[0], round(w * scale)), max(out_wh[1], round(h * scale))
    resized = resize_sample(sample, new_w, new_h)
    out = center_crop(resized, *out_wh) if rng is None else random_crop(resized, rng, *out_wh)
    out.meta["scale"] = new_w / w
    return out


def vsn_augment(sample: StereoSample, rng: np.random.Generator,
                out_wh: tuple[int, int] = PAPER_VSN_WH,
                scale_range: tuple[float, float] = (1.0, 1.1), base_scale: float | None = None,
                flip_prob: float = 0.5, colour_range: tuple[float, float] = (0.8, 1.2),
                crop_jitter: float = 0.0) -> StereoSample:
    """VSN training augmentation (paper Sec. 3.2): resize by s * base_scale, s ~ U[scale_range],
    centre crop ``out_wh``; with ``flip_prob`` flip + swap views (GT dropped); both views
    times one factor ~ U[colour_range].

    base_scale: None -> (out_w / 640) / 1.9, the paper's 1/1.9 at 640 wide.
    crop_jitter: > 0 widens the scale range to [lo, hi + crop_jitter] and places the crop
        anywhere in the frame, so a rig's horizon row stops being a depth cue (not in the paper).
    """
    base = (out_wh[0] / PAPER_VSN_WH[0]) * PAPER_VSN_BASE_SCALE if base_scale is None else base_scale
    s = float(rng.uniform(scale_range[0], scale_range[1] + crop_jitter))
    flip = bool(rng.random() < flip_prob)
    colour = float(rng.uniform(*colour_range))
    out = scale_and_center_crop(sample, s * base, out_wh, rng if crop_jitter > 0 else None)
    if flip:
        out = flip_swap(out)
    return scale_colour(out, colour)


def e2e_augment(sample: StereoSample, rng: np.random.Generator,
                out_wh: tuple[int, int] = PAPER_E2E_WH,
                scale_range: tuple[float, float] = (1.05, 1.3), base_scale: float | None = None,
                colour_range: tuple[float, float] = (0.8, 1.2), crop_jitter: float = 0.0) -> StereoSample:
    """End-to-end augmentation (paper Sec. 3.4): resize by s * base_scale, s ~ U[scale_range]
    (disparity times the same factor), centre crop ``out_wh``, colour x U[colour_range], no flip.

    base_scale: None -> out_w / 1280 (1 for the paper's 1280x384, 0.5 for the tiny 640x192).
    crop_jitter: as in ``vsn_augment`` (wider scale range, crop anywhere; not in the paper).
    """
    base = out_wh[0] / PAPER_E2E_WH[0] if base_scale is None else base_scale
    s = float(rng.uniform(scale_range[0], scale_range[1] + crop_jitter))
    colour = float(rng.uniform(*colour_range))
    out = scale_and_center_crop(sample, s * base, out_wh, rng if crop_jitter > 0 else None)
    return scale_colour(out, colour)


def smn_augment(sample: StereoSample, rng: np.random.Generator,
                out_wh: tuple[int, int] = (768, 384),
                colour_range: tuple[float, float] = (0.8, 1.2),
                scale: float = 1.0) -> StereoSample:
    """SMN pretraining augmentation: resize by ``scale`` (raised if the crop would not fit),
    random crop ``out_wh`` (DispNet: 768x384), colour x U[colour_range]."""
    w, h = sample.size_wh
    scale = max(scale, out_wh[0] / w, out_wh[1] / h)
    resized = sample if scale == 1.0 else resize_sample(sample, max(out_wh[0], round(w * scale)),
                                                        max(out_wh[1], round(h * scale)))
    out = random_crop(resized, rng, *out_wh)
    out.meta["scale"] = resized.size_wh[0] / w
    return scale_colour(out, float(rng.uniform(*colour_range)))


def photometric_augment(sample: StereoSample, rng: np.random.Generator, strength: float = 1.0,
                        grey_prob: float = 0.2, blur_prob: float = 0.2) -> StereoSample:
    """Appearance changes that narrow the synthetic-to-real gap; geometry is untouched.

    One gamma / contrast / brightness draw for the pair plus a smaller independent one per
    view (real rigs differ in exposure), Gaussian noise, sometimes a slight blur, and with
    ``grey_prob`` both views in greyscale (the grey Karlsruhe / odometry pairs). ``strength``
    scales every range (0 = identity).
    """
    def draw(low: float, high: float) -> float:
        return float(rng.uniform(low, high))

    gamma, contrast, bright = 1 + strength * draw(-0.2, 0.2), 1 + strength * draw(-0.2, 0.2), strength * draw(-0.08, 0.08)
    grey = bool(rng.random() < grey_prob * (strength > 0))
    blur_sigma = draw(0.4, 1.0) if rng.random() < blur_prob * (strength > 0) else 0.0
    noise_sigma = strength * draw(0.0, 0.02)

    def apply(img: np.ndarray | None) -> np.ndarray | None:
        if img is None:
            return None
        g = gamma * (1 + strength * draw(-0.05, 0.05))
        c = contrast * (1 + strength * draw(-0.05, 0.05))
        b = bright + strength * draw(-0.02, 0.02)
        x = img.astype(np.float32) / 255.0
        if grey:
            x = np.repeat(x @ np.array([[0.299], [0.587], [0.114]], np.float32), 3, axis=2)
        x = np.clip(x, 0, 1) ** g
        x = (x - 0.5) * c + 0.5 + b
        if blur_sigma > 0:
            x = cv2.GaussianBlur(x, (0, 0), blur_sigma)
        if noise_sigma > 0:
            shape = (*x.shape[:2], 1) if grey else x.shape  # grey stays grey
            x = x + rng.normal(0.0, noise_sigma, shape).astype(np.float32)
        return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)

    return replace(sample, left=apply(sample.left), right=apply(sample.right),
                   meta={**sample.meta, "photometric": True})
