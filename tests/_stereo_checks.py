"""Test helpers: a photometric warp check for stereo ground truth and a fake KITTI raw
drive written to a temp folder (so KittiRawDataset is testable without real data)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def warp_right_to_left(right: np.ndarray, disparity_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample the right image at (x - d, y): (H, W, 3) float32 warped image and the (H, W)
    mask of pixels whose source lies inside the right image."""
    h, w = disparity_px.shape
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    map_x = xs - disparity_px.astype(np.float32)
    warped = cv2.remap(right.astype(np.float32), map_x, ys, interpolation=cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return warped, (map_x >= 0) & (map_x <= w - 1)


def photometric_error(left: np.ndarray, right: np.ndarray, disparity_px: np.ndarray,
                      valid: np.ndarray) -> float:
    """Mean absolute difference (grey levels) between left and the warped right on valid pixels."""
    warped, inside = warp_right_to_left(right, disparity_px)
    m = valid & inside
    assert m.sum() > 100, "too few pixels to compare"
    return float(np.abs(left.astype(np.float32) - warped)[m].mean())


def warp_ratio(left: np.ndarray, right: np.ndarray, disparity_px: np.ndarray,
               valid: np.ndarray, shift_px: float = 5.0) -> tuple[float, float]:
    """(error with the GT disparity, error with GT + shift_px) on the same pixels."""
    _, inside = warp_right_to_left(right, disparity_px + shift_px)
    m = valid & inside
    return (photometric_error(left, right, disparity_px, m),
            photometric_error(left, right, disparity_px + shift_px, m))


# KITTI raw 2011_09_26's rectified projections (the values the readers must recover)
FAKE_P2 = np.array([[721.5377, 0, 609.5593, 44.85728], [0, 721.5377, 172.854, 0.2163791],
                    [0, 0, 1, 0.002745884]])
FAKE_P3 = np.array([[721.5377, 0, 609.5593, -339.5242], [0, 721.5377, 172.854, 2.199936],
                    [0, 0, 1, 0.002729905]])
FAKE_R_RECT = np.array([[0.9999239, 0.00983776, -0.007445048], [-0.009869795, 0.9999421, -0.004278459],
                        [0.007402527, 0.004351614, 0.9999631]])
FAKE_VELO_R = np.array([[0.007533745, -0.9999714, -0.000616602], [0.01480249, 0.0007280733, -0.9998902],
                        [0.9998621, 0.00752379, 0.01480755]])
FAKE_VELO_T = np.array([-0.004069766, -0.07631618, -0.2717806])


def _fmt(m: np.ndarray) -> str:
    return " ".join(f"{x:.12e}" for x in np.asarray(m).ravel())


def write_fake_kitti_raw_drive(root: Path, points: np.ndarray, size_wh: tuple[int, int] = (1242, 375),
                               frame: int = 0, date: str = "2000_01_01", drive: int = 1,
                               suffix: str = ".png", seed: int = 0) -> dict:
    """Write one KITTI raw frame (calib files, random-texture images, velodyne .bin) and an
    Eigen-style list naming .jpg files. Returns paths and the calib matrices used."""
    w, h = size_wh
    date_dir = root / date
    drive_dir = date_dir / f"{date}_drive_{drive:04d}_sync"
    (date_dir).mkdir(parents=True, exist_ok=True)
    sx, sy = w / 1242, h / 375
    scale = np.diag([sx, sy, 1.0])
    p2, p3 = scale @ FAKE_P2, scale @ FAKE_P3
    (date_dir / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n"
        f"S_rect_00: {w:.6e} {h:.6e}\nR_rect_00: {_fmt(FAKE_R_RECT)}\n"
        f"P_rect_00: {_fmt(scale @ np.hstack([FAKE_P2[:, :3], np.zeros((3, 1))]))}\n"
        f"S_rect_02: {w:.6e} {h:.6e}\nP_rect_02: {_fmt(p2)}\n"
        f"S_rect_03: {w:.6e} {h:.6e}\nP_rect_03: {_fmt(p3)}\n")
    (date_dir / "calib_velo_to_cam.txt").write_text(
        f"calib_time: 15-Mar-2012 11:37:16\nR: {_fmt(FAKE_VELO_R)}\nT: {_fmt(FAKE_VELO_T)}\n"
        "delta_f: 0 0\ndelta_c: 0 0\n")
    rng = np.random.default_rng(seed)
    name = f"{frame:010d}"
    for cam in ("image_02", "image_03"):
        d = drive_dir / cam / "data"
        d.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(d / f"{name}{suffix}"), rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    velo_dir = drive_dir / "velodyne_points" / "data"
    velo_dir.mkdir(parents=True, exist_ok=True)
    np.asarray(points, dtype="<f4").tofile(velo_dir / f"{name}.bin")
    rel = f"{date}/{drive_dir.name}"
    split = root / "eigen_test_files.txt"
    split.write_text(f"{rel}/image_02/data/{name}.jpg {rel}/image_03/data/{name}.jpg\n")
    velo_to_cam = np.eye(4)
    velo_to_cam[:3, :3], velo_to_cam[:3, 3] = FAKE_VELO_R, FAKE_VELO_T
    r_rect = np.eye(4)
    r_rect[:3, :3] = FAKE_R_RECT
    return {"split": split, "date_dir": date_dir, "drive_dir": drive_dir, "P_rect_02": p2,
            "P_rect_03": p3, "R_rect_00": r_rect, "Tr_velo_to_cam": velo_to_cam,
            "velodyne": velo_dir / f"{name}.bin"}
