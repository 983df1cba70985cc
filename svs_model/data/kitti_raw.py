"""KITTI raw drives: stereo pairs listed by a split file (Eigen's), with ground-truth depth
projected from the Velodyne scan exactly as docs/method.md, "Evaluation" (monodepth's generate_depth_map).

Layout: root/<date>/calib_cam_to_cam.txt, calib_velo_to_cam.txt,
root/<date>/<date>_drive_NNNN_sync/{image_02,image_03}/data/NNNNNNNNNN.{jpg,png},
root/<date>/<date>_drive_NNNN_sync/velodyne_points/data/NNNNNNNNNN.bin."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from svs_model.data.calib import kitti_camera, read_kitti_raw_calib
from svs_model.data.checks import check_index, read_rectified_pair
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.geometry import depth_to_disparity

# The Eigen lists name .jpg (monodepth converted KITTI's png); a plain download has .png.
IMAGE_FALLBACK_SUFFIXES = (".jpg", ".png", ".jpeg")


def read_velodyne(path: str | os.PathLike) -> np.ndarray:
    """A KITTI Velodyne scan: (N, 4) float32 rows (x, y, z, reflectance), Velodyne frame, m."""
    path = Path(path)
    if not path.is_file():
        raise SVSError(f"{path}: Velodyne scan not found")
    size = path.stat().st_size
    if size % 16 != 0:
        raise SVSError(f"{path}: Velodyne .bin size {size} is not a multiple of 16 bytes "
                       "(4 float32 per point)")
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


GT_DEPTH_AXES = ("velo-x", "cam-z")


def velodyne_depth(points: np.ndarray, calib: dict, width: int, height: int,
                   p_rect_key: str = "P_rect_02", axis: str = "velo-x") -> np.ndarray:
    """Sparse depth map of one scan in the rectified left image (docs/method.md, "Evaluation").

    Keeps points with x >= 0 (Velodyne frame), projects them with
    P_rect_02 @ R_rect_00 @ Tr_velo_to_cam, pixel = round(u) - 1, round(v) - 1 (monodepth's
    convention, to match KITTI's Matlab code), keeps in-bounds ones; when several land on
    one pixel the nearest wins.

    axis: ``velo-x`` (default) writes the point's Velodyne x, as the authors'
    ``prepareTest.m`` (``velo_img(:,3) = velo(:,1)``) and monodepth2's
    ``generate_depth_map(..., vel_depth=True)``; ``cam-z`` writes its projective z, camera
    2's z (a point behind camera 2 then clears its pixel, as monodepth2's default).

    Args:
        points: (N, >=3) Velodyne points in metres. calib: a dict from ``read_kitti_*_calib``.
        width, height: image size the P matrix refers to.
    Returns:
        (height, width) float32 depth in metres, 0 = no point.
    """
    if axis not in GT_DEPTH_AXES:
        raise SVSError(f"--gt-depth: expected one of {', '.join(GT_DEPTH_AXES)}, got {axis!r}")
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[pts[:, 0] >= 0]
    homog = np.hstack([pts[:, :3], np.ones((len(pts), 1))])
    velo_to_image = calib[p_rect_key] @ calib["R_rect_00"] @ calib["Tr_velo_to_cam"]
    proj = homog @ velo_to_image.T  # (N, 3)
    z = proj[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(proj[:, 0] / z) - 1
        v = np.round(proj[:, 1] / z) - 1
    keep = (u >= 0) & (v >= 0) & (u < width) & (v < height)  # NaN/inf compare False
    flat = v[keep].astype(np.int64) * width + u[keep].astype(np.int64)
    value = pts[:, 0] if axis == "velo-x" else z
    depth = np.full(width * height, np.inf)
    np.minimum.at(depth, flat, value[keep])  # nearest wins on collisions
    depth[~np.isfinite(depth)] = 0.0
    depth[depth < 0] = 0.0  # as monodepth: a point behind camera 2 clears its pixel
    return depth.reshape(height, width).astype(np.float32)


def read_split(list_file: str | os.PathLike) -> list[tuple[str, str]]:
    """A split list: (left_rel_path, right_rel_path) per non-empty line.

    Accepts Eigen's ``date/drive/image_02/data/N.jpg date/drive/image_03/data/N.jpg`` lines
    and monodepth2's ``date/drive N l|r`` lines (left = the named side).
    """
    path = Path(list_file)
    if not path.is_file():
        raise SVSError(f"{path}: split file not found")
    pairs: list[tuple[str, str]] = []
    for lineno, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) == 2:
            pairs.append((tokens[0], tokens[1]))
        elif len(tokens) == 3 and tokens[1].isdigit() and tokens[2] in ("l", "r"):
            sides = ("image_02", "image_03") if tokens[2] == "l" else ("image_03", "image_02")
            name = f"{int(tokens[1]):010d}.jpg"
            pairs.append(tuple(f"{tokens[0]}/{s}/data/{name}" for s in sides))  # type: ignore[arg-type]
        else:
            raise SVSError(f"{path}:{lineno}: expected 'left_path right_path', got {line.strip()[:80]!r}")
    if not pairs:
        raise SVSError(f"{path}: split file lists no frames")
    return pairs


def resolve_image(path: Path) -> Path:
    """``path`` if it exists, else the same name with another image suffix (.jpg <-> .png)."""
    if path.is_file():
        return path
    for suffix in IMAGE_FALLBACK_SUFFIXES:
        alt = path.with_suffix(suffix)
        if alt.is_file():
            return alt
    raise SVSError(f"{path}: image not found (also tried {', '.join(IMAGE_FALLBACK_SUFFIXES)})")


def velodyne_path_for(image_path: Path) -> Path:
    """date/drive/image_02/data/N.ext -> date/drive/velodyne_points/data/N.bin."""
    drive = image_path.parent.parent.parent
    return drive / "velodyne_points" / "data" / f"{image_path.stem}.bin"


def _source_id(rel_left: str) -> str:
    parts = Path(rel_left).parts
    drive = parts[-4] if len(parts) >= 4 else "drive"
    return f"{drive.removesuffix('_sync')}/{Path(rel_left).stem}"


class KittiRawDataset:
    """KITTI raw stereo pairs with Velodyne ground truth.

    Args:
        root: folder holding the date folders.
        split_file: a split list (paths relative to ``root``); None lists every frame of
            every drive under ``root``.
        with_depth: project the Velodyne scan (SVSError if it is missing); False skips it.
        gt_depth: ``velo-x`` (the authors' and monodepth2's axis, default) or ``cam-z``
            (see ``velodyne_depth``).
    Samples: left/right (H, W, 3) uint8, depth_m (H, W) float32 on the ``gt_depth`` axis
    (0 = none), disparity_px = fx * B / depth_m in px (0 = none), valid = depth > 0, camera
    from the drive's calibration.
    """

    def __init__(self, root: str | os.PathLike, split_file: str | os.PathLike | None = None,
                 with_depth: bool = True, gt_depth: str = "velo-x"):
        if gt_depth not in GT_DEPTH_AXES:
            raise SVSError(f"--gt-depth: expected one of {', '.join(GT_DEPTH_AXES)}, got {gt_depth!r}")
        self.gt_depth = gt_depth
        self.root = Path(root)
        if not self.root.is_dir():
            raise SVSError(f"{self.root}: KITTI raw folder not found")
        self.with_depth = with_depth
        self.pairs = read_split(split_file) if split_file is not None else self._scan()
        self.ids = [_source_id(left) for left, _ in self.pairs]
        self._calib_cache: dict[Path, dict] = {}

    def _scan(self) -> list[tuple[str, str]]:
        pairs = []
        for left in sorted(self.root.glob("*/*/image_02/data/*")):
            if left.suffix.lower() in IMAGE_FALLBACK_SUFFIXES:
                rel = left.relative_to(self.root)
                pairs.append((rel.as_posix(), rel.as_posix().replace("/image_02/", "/image_03/")))
        if not pairs:
            raise SVSError(f"{self.root}: no KITTI raw frames (*/*/image_02/data/*) found")
        return pairs

    def __len__(self) -> int:
        return len(self.pairs)

    def calib_for(self, rel_left: str) -> dict:
        date_dir = self.root / Path(rel_left).parts[0]
        if date_dir not in self._calib_cache:
            self._calib_cache[date_dir] = read_kitti_raw_calib(date_dir)
        return self._calib_cache[date_dir]

    def __getitem__(self, index: int) -> StereoSample:
        rel_left, rel_right = self.pairs[check_index(index, len(self))]
        left_path = resolve_image(self.root / rel_left)
        left, right = read_rectified_pair(left_path, resolve_image(self.root / rel_right))
        h, w = left.shape[:2]
        calib = self.calib_for(rel_left)
        # The P matrices refer to the rectified size; a resized copy of the drive gets scaled.
        camera = kitti_camera(calib, *calib["image_size_wh"])
        if (w, h) != calib["image_size_wh"]:
            camera = camera.resized(w, h)
        sample = StereoSample(left=left, right=right, camera=camera, source_id=self.ids[index],
                              meta={"dataset": "kitti_raw", "left_path": str(left_path),
                                    "camera_source": "calib"})
        if self.with_depth:
            velo = velodyne_path_for(left_path)
            points = read_velodyne(velo)
            depth = velodyne_depth(points, calib, *calib["image_size_wh"], axis=self.gt_depth)
            if (w, h) != calib["image_size_wh"]:
                # nearest, values unchanged: depth does not scale with the image
                depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST_EXACT)
            sample.depth_m = depth
            sample.valid = depth > 0
            # f * B over the same axis, as the authors' training labels
            # (transformation_svs_end2end.m: disparity from the Velodyne x)
            sample.disparity_px = depth_to_disparity(depth, camera.fx, camera.baseline_m)
            sample.meta["velodyne_path"] = str(velo)
            sample.meta["gt_depth"] = self.gt_depth
        return sample
