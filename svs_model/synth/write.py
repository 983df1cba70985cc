"""Write SVS-Synth scenes in the real dataset layouts, so the ordinary readers load them:

- kitti-raw: OUT/2000_01_01/calib_cam_to_cam.txt, calib_velo_to_cam.txt (KITTI's text
  format), OUT/2000_01_01/2000_01_01_drive_0001_sync/{image_02,image_03}/data/N.png,
  velodyne_points/data/N.bin (float32 x, y, z, reflectance), OUT/eigen_test_files.txt.
- kitti2015: OUT/training/{image_2,image_3,disp_occ_0,disp_noc_0,obj_map}/N_10.png,
  OUT/training/calib_cam_to_cam/N.txt (+ calib_velo_to_cam/N.txt).
- sceneflow: OUT/frames_cleanpass/TRAIN/A/SSSS/{left,right}/FFFF.png,
  OUT/disparity/TRAIN/A/SSSS/{left,right}/FFFF.pfm (10 frames a sequence), OUT/camera.json.

The synthetic rig (``SynthOptions.rig``): cameras 0/2 are the left view and 1/3 the right one, so
P_rect_02 = [K | 0] and P_rect_03 = [K | -fx B]. R_rect_00 is a small fixed rotation
(and Tr_velo_to_cam is stored pre-multiplied by its inverse), so a reader that forgets
R_rect_00 misplaces the LiDAR, as it would on real KITTI. A rig drawn per scene
(``rig="varied"``) needs a calibration per scene: only kitti2015 has one.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from svs_model.camera import KITTI_SIZE_WH, Camera
from svs_model.errors import SVSError
from svs_model.io_utils import atomic_path, write_image_rgb, write_kitti_disparity, write_pfm
from svs_model.synth.rig import resolve_rig
from svs_model.synth.scene import MODES, SynthOptions, SynthScene, render_scene

LAYOUTS = ("kitti-raw", "kitti2015", "sceneflow")
DEFAULT_SIZE_WH = {"kitti-raw": KITTI_SIZE_WH, "kitti2015": KITTI_SIZE_WH, "sceneflow": (960, 540)}
DEFAULT_MODE = {"kitti-raw": "driving", "kitti2015": "driving", "sceneflow": "flying"}
RAW_DATE = "2000_01_01"
RAW_DRIVE = f"{RAW_DATE}_drive_0001_sync"
SPLIT_FILE = "eigen_test_files.txt"
FRAMES_PER_SEQUENCE = 10
CALIB_TIME = "01-Jan-2000 00:00:00"


def _rect_rotation() -> np.ndarray:
    """A fixed 0.5 degree rectifying rotation about a skew axis (R_rect_00)."""
    axis = np.array([0.6, 0.8, 0.2]) / np.linalg.norm([0.6, 0.8, 0.2])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.radians(0.5)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k)


R_RECT_00 = _rect_rotation()


def scene_seed(seed: int, index: int) -> int:
    """The render seed of scene ``index`` of a dataset seeded ``seed`` (distinct per pair)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def kitti_calibration(camera: Camera, tr_velo_to_cam: np.ndarray) -> dict:
    """The matrices the KITTI files hold for this rig: P_rect_00..03 (3,4), R_rect_00 (3,3),
    Tr_velo_to_cam (4,4) with P_rect_02 @ pad(R_rect_00) @ Tr_velo_to_cam = K @ [R|t]."""
    k = np.array([[camera.fx, 0, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1.0]])
    p_left = np.hstack([k, np.zeros((3, 1))])
    p_right = p_left.copy()
    p_right[0, 3] = -camera.fx * camera.baseline_m
    rect4 = np.eye(4)
    rect4[:3, :3] = R_RECT_00
    return {"K": k, "P_rect_00": p_left, "P_rect_01": p_right, "P_rect_02": p_left,
            "P_rect_03": p_right, "R_rect_00": R_RECT_00,
            "Tr_velo_to_cam": np.linalg.inv(rect4) @ tr_velo_to_cam}


def _fmt(values) -> str:
    return " ".join(f"{float(v) + 0.0:e}" for v in np.asarray(values, np.float64).ravel())  # no "-0"


def cam_to_cam_text(camera: Camera, calib: dict) -> str:
    """calib_cam_to_cam.txt in KITTI raw's format (S, K, D, R, T, S_rect, R_rect, P_rect)."""
    size = _fmt([camera.width, camera.height])
    lines = [f"calib_time: {CALIB_TIME}", "corner_dist: 9.950000e-02"]
    for i in range(4):
        centre_rect = np.array([camera.baseline_m if i % 2 else 0.0, 0.0, 0.0])
        lines += [f"S_0{i}: {size}", f"K_0{i}: {_fmt(calib['K'])}", f"D_0{i}: {_fmt(np.zeros(5))}",
                  f"R_0{i}: {_fmt(np.eye(3))}", f"T_0{i}: {_fmt(-(R_RECT_00.T @ centre_rect))}",
                  f"S_rect_0{i}: {size}", f"R_rect_0{i}: {_fmt(R_RECT_00)}",
                  f"P_rect_0{i}: {_fmt(calib[f'P_rect_0{i}'])}"]
    return "\n".join(lines) + "\n"


def velo_to_cam_text(calib: dict) -> str:
    tr = calib["Tr_velo_to_cam"]
    return "\n".join([f"calib_time: {CALIB_TIME}", f"R: {_fmt(tr[:3, :3])}", f"T: {_fmt(tr[:3, 3])}",
                      f"delta_f: {_fmt([0, 0])}", f"delta_c: {_fmt([0, 0])}"]) + "\n"


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def _write_png_u8(path: Path, gray: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(gray, np.uint8)):
            raise SVSError(f"{path}: cannot write PNG")


def _write_velodyne(path: Path, points: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        np.ascontiguousarray(points, np.float32).tofile(tmp)


def _write_kitti_raw(out: Path, i: int, scene: SynthScene, calib: dict) -> Path:
    drive = out / RAW_DATE / RAW_DRIVE
    name = f"{i:010d}"
    left = drive / "image_02" / "data" / f"{name}.png"
    write_image_rgb(left, scene.left)
    write_image_rgb(drive / "image_03" / "data" / f"{name}.png", scene.right)
    _write_velodyne(drive / "velodyne_points" / "data" / f"{name}.bin", scene.lidar_points)
    return left


def _write_kitti2015(out: Path, i: int, scene: SynthScene, calib: dict) -> Path:
    base = out / "training"
    name = f"{i:06d}_10.png"
    left = base / "image_2" / name
    write_image_rgb(left, scene.left)
    write_image_rgb(base / "image_3" / name, scene.right)
    disp = scene.disparity_left  # 0 on sky: KITTI has no ground truth there
    write_kitti_disparity(base / "disp_occ_0" / name, disp)
    write_kitti_disparity(base / "disp_noc_0" / name, np.where(scene.occluded_left, 0, disp))
    _write_png_u8(base / "obj_map" / name, scene.obj_map)
    _write_text(base / "calib_cam_to_cam" / f"{i:06d}.txt", cam_to_cam_text(scene.camera, calib))
    _write_text(base / "calib_velo_to_cam" / f"{i:06d}.txt", velo_to_cam_text(calib))
    return left


def _write_sceneflow(out: Path, i: int, scene: SynthScene, calib: dict) -> Path:
    rel = Path("TRAIN") / "A" / f"{i // FRAMES_PER_SEQUENCE:04d}"
    name = f"{i % FRAMES_PER_SEQUENCE:04d}"
    left = out / "frames_cleanpass" / rel / "left" / f"{name}.png"
    write_image_rgb(left, scene.left)
    write_image_rgb(out / "frames_cleanpass" / rel / "right" / f"{name}.png", scene.right)
    write_pfm(out / "disparity" / rel / "left" / f"{name}.pfm", scene.disparity_left)
    write_pfm(out / "disparity" / rel / "right" / f"{name}.pfm", scene.disparity_right)
    return left


_WRITERS = {"kitti-raw": _write_kitti_raw, "kitti2015": _write_kitti2015, "sceneflow": _write_sceneflow}
# Scenes are written here first, then moved into place left image last: readers find a
# scene by its left image, so a run killed mid-scene leaves no half scene behind.
STAGING = ".partial"
# atomic_path's temp names: .<stem>.<8 random chars>.tmp<suffix>
_TEMP_NAME = re.compile(r"^\..*\.[A-Za-z0-9_]{8}\.tmp(\.[^.]+)?$")


def clean_stale(out: Path) -> int:
    """Remove what an interrupted run left in ``out``: the staging folder and atomic-write
    temp files. Returns the number of entries removed."""
    removed = 0
    if (out / STAGING).exists():
        shutil.rmtree(out / STAGING, ignore_errors=True)
        removed += 1
    if out.is_dir():
        for p in out.rglob(".*"):
            if p.is_file() and _TEMP_NAME.match(p.name):
                p.unlink(missing_ok=True)
                removed += 1
    return removed


def _commit_scene(stage: Path, out: Path, left: Path) -> Path:
    """Move a staged scene's files into ``out`` (same file system: renames), the left image
    last; returns the left image's final path."""
    files = sorted(p for p in stage.rglob("*") if p.is_file() and p != left)
    for src in [*files, left]:
        dst = out / src.relative_to(stage)
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dst)
    shutil.rmtree(stage, ignore_errors=True)
    return out / left.relative_to(stage)


def _check(num, seed, size_wh, layout, mode) -> tuple[tuple[int, int], str]:
    if layout not in LAYOUTS:
        raise SVSError(f"synth layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    mode = mode or DEFAULT_MODE[layout]
    if mode not in MODES:
        raise SVSError(f"synth mode: expected one of {', '.join(MODES)}, got {mode!r}")
    if not isinstance(num, (int, np.integer)) or num < 1:
        raise SVSError(f"synth num: expected a positive integer, got {num!r}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SVSError(f"synth seed: expected a non-negative integer, got {seed!r}")
    size = tuple(size_wh) if size_wh is not None else DEFAULT_SIZE_WH[layout]
    if len(size) != 2:
        raise SVSError(f"synth size: expected (width, height), got {size_wh!r}")
    for name, v in zip(("width", "height"), size, strict=True):  # render_scene's bounds, checked up front
        if not isinstance(v, (int, np.integer)) or not 16 <= v <= 8192:
            raise SVSError(f"synth {name}: expected an integer in [16, 8192], got {v!r}")
    return (int(size[0]), int(size[1])), mode


def write_layout(out: Path, num: int, seed: int, size_wh, layout: str, mode: str | None,
                 options: SynthOptions | None = None, progress: bool = True) -> list[Path]:
    """Render and write ``num`` scenes; returns the left image paths (see the module doc)."""
    (w, h), mode = _check(num, seed, size_wh, layout, mode)
    opts = options or SynthOptions()
    if layout == "kitti-raw" and not opts.lidar:
        raise SVSError("synth options: the kitti-raw layout needs lidar=True (its depth is the Velodyne scan)")
    resolve_rig(opts.rig, 0, w, h, mode)  # a bad rig fails here, before anything is written
    if opts.rig == "varied" and layout != "kitti2015":
        raise SVSError(f"synth options: the {layout} layout holds one camera for all scenes; "
                       "rig='varied' needs the kitti2015 layout (a calibration per scene)")
    out = Path(out)
    clean_stale(out)
    writer = _WRITERS[layout]
    lefts, calib, split_lines = [], None, []
    for i in tqdm(range(num), desc=f"svs synth {layout}", unit="pair", disable=not progress):
        scene = render_scene(scene_seed(seed, i), w, h, mode, opts)
        first = calib is None
        if first or layout == "kitti2015":  # kitti2015 writes each scene's own calibration
            calib = kitti_calibration(scene.camera, scene.tr_velo_to_cam)
        if first:
            if layout == "kitti-raw":
                _write_text(out / RAW_DATE / "calib_cam_to_cam.txt", cam_to_cam_text(scene.camera, calib))
                _write_text(out / RAW_DATE / "calib_velo_to_cam.txt", velo_to_cam_text(calib))
            elif layout == "sceneflow":
                _write_text(out / "camera.json", json.dumps(scene.camera.to_dict(), indent=2) + "\n")
        stage = out / STAGING / str(i)
        shutil.rmtree(stage, ignore_errors=True)
        lefts.append(_commit_scene(stage, out, writer(stage, i, scene, calib)))
        if layout == "kitti-raw":
            rel = f"{RAW_DATE}/{RAW_DRIVE}/image_0%d/data/{i:010d}.jpg"  # .jpg as in the Eigen lists
            split_lines.append(f"{rel % 2} {rel % 3}")
    if layout == "kitti-raw":
        _write_text(out / SPLIT_FILE, "\n".join(split_lines) + "\n")
    shutil.rmtree(out / STAGING, ignore_errors=True)
    return lefts


def write_dataset(out_dir: str | Path, num: int, seed: int, size_wh: tuple[int, int] | None = None,
                  layout: str = "kitti-raw", mode: str | None = None,
                  options: SynthOptions | None = None, progress: bool = True) -> list[Path]:
    """Render ``num`` scenes and write them in a real dataset layout (see ``write_layout``).

    size_wh defaults to 1242x375 for KITTI layouts and 960x540 for sceneflow; mode to
    driving for KITTI layouts and flying for sceneflow. Returns the left image paths.
    """
    return write_layout(Path(out_dir), num, seed, size_wh, layout, mode, options, progress)
