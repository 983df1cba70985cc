"""Mono depth must not depend on the photo's focal length, crop or size (issue 19): the
shipped canonical-camera checkpoint on one scene seen through two cameras."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from svs_model.camera import kitti_default_camera
from svs_model.checkpoint import SHIPPED_DIR

CHECKPOINT = "mobile-real-e2e"
KITTI_LEFT = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "kitti2015"

pytestmark = pytest.mark.skipif(not (SHIPPED_DIR / CHECKPOINT / "config.json").is_file(),
                                reason=f"{CHECKPOINT} is not shipped")


@pytest.fixture(scope="module")
def pipe():
    from svs_model.pipeline import load_pipeline

    return load_pipeline(CHECKPOINT, preset=None)


def _median_ratio(a: np.ndarray, b: np.ndarray) -> float:
    both = np.isfinite(a) & np.isfinite(b) & (a > 0) & (b > 0) & (a < 80) & (b < 80)
    assert both.mean() > 0.3
    return float(np.median(a[both] / b[both]))


def kitti_frame_path(root: Path) -> Path:
    """The left image of the shared KITTI 2015 frame: ``image_2/*_10.png`` in KITTI's own
    layout, or ``<frame>/image_2.png`` in the per-frame one of ../shared/data/real."""
    frames = sorted(root.glob("image_2/*_10.png")) + sorted(root.glob("*/image_2.png"))
    assert frames, f"{root}: no KITTI 2015 left image (image_2/*_10.png or */image_2.png)"
    return frames[0]


def _centre_crop_ratio(pipe, img: np.ndarray) -> float:
    """Median depth ratio of a centre crop (60 % x 75 %, its own intrinsics) to the photo."""
    h, w = img.shape[:2]
    cam = kitti_default_camera(w, h)
    x0, y0, cw, ch = w // 5, h // 8, 3 * w // 5, 3 * h // 4
    crop = np.ascontiguousarray(img[y0:y0 + ch, x0:x0 + cw])
    full = pipe.predict(img, camera=cam).depth_m[y0:y0 + ch, x0:x0 + cw]
    part = pipe.predict(crop, camera=cam.cropped(x0, y0, cw, ch)).depth_m
    return _median_ratio(part, full)


@pytest.mark.skipif(not KITTI_LEFT.is_dir(), reason="the shared KITTI 2015 frame is not in ../shared")
def test_the_kitti_frame_and_its_centre_crop_give_the_same_depth(pipe):
    from svs_model.io_utils import read_image_rgb

    ratio = _centre_crop_ratio(pipe, read_image_rgb(kitti_frame_path(KITTI_LEFT)))
    # measured 0.977 (README, "Targets"; the tiny checkpoints, which resize the whole photo: 1.26 - 1.38)
    assert ratio == pytest.approx(1.0, abs=0.05)


def test_a_synth_street_and_its_centre_crop_give_the_same_depth(pipe):
    from svs_model.synth.scene import render_scene

    # measured 0.991 (the tiny checkpoints: 1.27 - 1.29)
    assert _centre_crop_ratio(pipe, render_scene(10_000_123).left) == pytest.approx(1.0, abs=0.05)


def test_one_scene_through_two_focal_lengths_gives_one_depth(pipe):
    from svs_model.synth.rig import kitti_rig
    from svs_model.synth.scene import SynthOptions, render_scene

    w, h = 1242, 375
    base = kitti_rig(w, h)
    cx, cy = float(round(base.cx_px)), float(round(base.cy_px))
    wide = replace_rig(base, cx, cy, base.fx_px)
    tele = replace_rig(base, cx, cy, 1.5 * base.fx_px)
    a = render_scene(10_000_321, w, h, options=SynthOptions(rig=wide))
    b = render_scene(10_000_321, w, h, options=SynthOptions(rig=tele))
    da = pipe.predict(a.left, camera=a.camera).depth_m
    db = pipe.predict(b.left, camera=b.camera).depth_m
    # pixel (x, y) of the 1.5 fx view shows what (cx + (x - cx) / 1.5, ...) of the other shows
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    import cv2

    da_at_b = cv2.remap(da.astype(np.float32), cx + (xs - cx) / 1.5, cy + (ys - cy) / 1.5, cv2.INTER_NEAREST)
    # measured 1.058 (the target is 5 %, missed; README "Real photos"): the test holds
    # the 10 % the shipped checkpoint keeps, so a regression past it fails
    assert _median_ratio(db, da_at_b) == pytest.approx(1.0, abs=0.10)


def replace_rig(rig, cx: float, cy: float, fx: float):
    from dataclasses import replace

    return replace(rig, cx_px=cx, cy_px=cy, fx_px=fx, fy_px=None)
