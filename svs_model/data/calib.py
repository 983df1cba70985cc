"""Calibration files of the datasets: KITTI raw (calib_cam_to_cam.txt + calib_velo_to_cam.txt,
also KITTI 2015's training/calib_cam_to_cam/*.txt), the KITTI object format (calib.txt with
P0..P3, R0_rect, Tr_velo_to_cam), Middlebury 2014 (calib.txt), and SVS-Synth's camera.json.

Every failure is an ``SVSError`` naming the file (and the key when one is missing)."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

from svs_model.camera import Camera
from svs_model.errors import SVSError

RAW_CAM_TO_CAM = "calib_cam_to_cam.txt"
RAW_VELO_TO_CAM = "calib_velo_to_cam.txt"


def read_key_values(path: str | os.PathLike, separator: str = ":") -> dict[str, str]:
    """Lines ``key<separator> value`` as a dict of stripped strings (blank lines skipped)."""
    path = Path(path)
    if not path.is_file():
        raise SVSError(f"{path}: calibration file not found")
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as e:
        raise SVSError(f"{path}: cannot read calibration file ({e})") from None
    out: dict[str, str] = {}
    for line in text.splitlines():
        if separator in line:
            key, value = line.split(separator, 1)
            out[key.strip()] = value.strip()
    return out


def _matrix(kv: dict[str, str], key: str, shape: tuple[int, int], path: Path) -> np.ndarray:
    """Parse ``kv[key]`` as a row-major float64 matrix of ``shape``."""
    if key not in kv:
        raise SVSError(f"{path}: calibration key {key!r} is missing")
    try:
        values = np.array([float(x) for x in kv[key].split()], dtype=np.float64)
    except ValueError:
        raise SVSError(f"{path}: calibration key {key!r} is not a list of numbers") from None
    if values.size != shape[0] * shape[1]:
        raise SVSError(f"{path}: calibration key {key!r} has {values.size} values, "
                       f"expected {shape[0] * shape[1]}")
    return values.reshape(shape)


def _image_size(values, path: Path, key: str) -> tuple[int, int]:
    """(w, h) from two numbers that must be finite, positive whole pixel counts."""
    w, h = (float(v) for v in values)
    if not (np.isfinite(w) and np.isfinite(h)) or round(w) < 1 or round(h) < 1:
        raise SVSError(f"{path}: calibration key {key!r} must be a positive image size, got {w:g} {h:g}")
    return int(round(w)), int(round(h))


def check_camera(cam: Camera, source: str) -> Camera:
    """Refuse a camera whose numbers would turn depth into NaN, inf or 0 (the rules of
    ``svs_model.camera.check_camera``); returns ``cam``."""
    from svs_model.camera import check_camera as check_numbers

    check_numbers(cam.fx, cam.baseline_m, fy=cam.fy, cx=cam.cx, cy=cam.cy, width=cam.width,
                  height=cam.height, source=source)
    return cam


def _pad4(m: np.ndarray) -> np.ndarray:
    """3x3 or 3x4 -> 4x4 homogeneous (bottom row 0 0 0 1)."""
    out = np.eye(4)
    out[: m.shape[0], : m.shape[1]] = m
    return out


def _resolve_raw_files(date_dir_or_file: str | os.PathLike) -> tuple[Path, Path]:
    p = Path(date_dir_or_file)
    if p.is_dir():
        return p / RAW_CAM_TO_CAM, p / RAW_VELO_TO_CAM
    if not p.exists():
        raise SVSError(f"{p}: calibration folder or file not found")
    return p, p.parent / RAW_VELO_TO_CAM


def read_kitti_cam_to_cam(path: str | os.PathLike) -> dict:
    """KITTI raw / KITTI 2015 ``calib_cam_to_cam`` file.

    Returns:
        P_rect_02, P_rect_03: (3, 4) float64 rectified projections of cameras 2 and 3.
        R_rect_00: (4, 4) float64 rectifying rotation of camera 0, padded.
        image_size_wh: (w, h) of the rectified images (S_rect_02).
    """
    path = Path(path)
    kv = read_key_values(path)
    size = _matrix(kv, "S_rect_02", (1, 2), path)[0]
    return {
        "P_rect_02": _matrix(kv, "P_rect_02", (3, 4), path),
        "P_rect_03": _matrix(kv, "P_rect_03", (3, 4), path),
        "R_rect_00": _pad4(_matrix(kv, "R_rect_00", (3, 3), path)),
        "image_size_wh": _image_size(size, path, "S_rect_02"),
    }


def read_kitti_raw_calib(date_dir_or_file: str | os.PathLike) -> dict:
    """KITTI raw drive calibration: a date folder holding calib_cam_to_cam.txt and
    calib_velo_to_cam.txt, or the path of calib_cam_to_cam.txt (velo file beside it).

    Returns the keys of :func:`read_kitti_cam_to_cam` plus ``Tr_velo_to_cam`` (4, 4) float64.
    """
    cam_file, velo_file = _resolve_raw_files(date_dir_or_file)
    calib = read_kitti_cam_to_cam(cam_file)
    kv = read_key_values(velo_file)
    rt = np.hstack([_matrix(kv, "R", (3, 3), velo_file), _matrix(kv, "T", (3, 1), velo_file)])
    calib["Tr_velo_to_cam"] = _pad4(rt)
    return calib


def read_kitti_object_calib(calib_txt: str | os.PathLike) -> dict:
    """KITTI object-format calib.txt (P0..P3, R0_rect, Tr_velo_to_cam), same keys as
    :func:`read_kitti_raw_calib`; ``image_size_wh`` is None (the file does not hold it)."""
    path = Path(calib_txt)
    kv = read_key_values(path)
    return {
        "P_rect_02": _matrix(kv, "P2", (3, 4), path),
        "P_rect_03": _matrix(kv, "P3", (3, 4), path),
        "R_rect_00": _pad4(_matrix(kv, "R0_rect", (3, 3), path)),
        "Tr_velo_to_cam": _pad4(_matrix(kv, "Tr_velo_to_cam", (3, 4), path)),
        "image_size_wh": None,
    }


_MB_MATRIX = re.compile(r"^\[(.*)\]$")


def read_middlebury_calib(calib_txt: str | os.PathLike) -> dict:
    """Middlebury 2014 calib.txt.

    Returns:
        cam0 (3, 3) float64 (and cam1 when present), baseline_m (the file's mm / 1000),
        doffs (px, x-offset of the principal points: depth = baseline * f / (d + doffs)),
        width, height, ndisp (ints).
    """
    path = Path(calib_txt)
    kv = read_key_values(path, separator="=")
    out: dict = {}
    for cam in ("cam0", "cam1"):
        if cam not in kv:
            if cam == "cam0":
                raise SVSError(f"{path}: calibration key 'cam0' is missing")
            continue
        m = _MB_MATRIX.match(kv[cam])
        rows = m.group(1).replace(";", " ") if m else ""
        out[cam] = _matrix({cam: rows}, cam, (3, 3), path)
    for key, cast in (("doffs", float), ("baseline", float), ("width", int), ("height", int),
                      ("ndisp", int)):
        if key not in kv:
            raise SVSError(f"{path}: calibration key {key!r} is missing")
        try:
            value = float(kv[key])
        except ValueError:
            raise SVSError(f"{path}: calibration key {key!r} is not a number") from None
        if not np.isfinite(value) or (cast is int and value < 1):
            raise SVSError(f"{path}: calibration key {key!r} must be a finite "
                           f"{'positive whole number' if cast is int else 'number'}, got {kv[key]}")
        out[key] = int(value) if cast is int else value
    out["baseline_m"] = out.pop("baseline") / 1000.0
    return out


# A rectified pair: both projections K [I | t] with one K (no rotation, no skew), the two
# centres apart along x only. KITTI's own files offset the cameras by 3 mm vertically
# (0.5 % of the baseline) and share K to all printed digits.
RECTIFIED_K_RTOL = 1e-4
RECTIFIED_OFFSET_SHARE = 0.05  # vertical / depth offset of the two centres, as a share of the baseline


def check_rectified(calib: dict) -> None:
    """SVSError unless P_rect_02 / P_rect_03 describe a rectified pair (``RECTIFIED_*``) and
    R_rect_00, when present, is a rotation (KITTI raw's is not the identity: it rectifies
    camera 0's frame, which the Velodyne projection uses)."""
    p2, p3 = calib["P_rect_02"], calib["P_rect_03"]
    for name, p in (("P_rect_02", p2), ("P_rect_03", p3)):
        k = p[:, :3]
        if not (np.allclose(k[2], [0, 0, 1], atol=RECTIFIED_K_RTOL) and abs(k[1, 0]) <= RECTIFIED_K_RTOL * k[0, 0]
                and abs(k[0, 1]) <= RECTIFIED_K_RTOL * k[0, 0]):
            raise SVSError(f"calibration {name}: not a rectified projection K [I | t] (its left 3x3 block "
                           f"{np.array2string(k, precision=4)} holds a rotation or skew): rectify the pair first")
    if not np.allclose(p2[:, :3], p3[:, :3], rtol=RECTIFIED_K_RTOL, atol=RECTIFIED_K_RTOL):
        raise SVSError("calibration P_rect_02 / P_rect_03: the two views have different intrinsics; "
                       "not a rectified pair")
    fx, fy = p2[0, 0], p2[1, 1]
    c2 = np.linalg.solve(p2[:, :3], p2[:, 3])  # K t: the centre offsets in metres (camera frame)
    c3 = np.linalg.solve(p3[:, :3], p3[:, 3])
    baseline = abs(c3[0] - c2[0])
    off_y, off_z = abs(c3[1] - c2[1]), abs(c3[2] - c2[2])
    if baseline > 0 and max(off_y, off_z) > RECTIFIED_OFFSET_SHARE * baseline:
        raise SVSError(f"calibration P_rect_02 / P_rect_03: the cameras are offset {off_y:.3g} m vertically "
                       f"and {off_z:.3g} m in depth for a {baseline:.3g} m baseline (at most "
                       f"{100 * RECTIFIED_OFFSET_SHARE:g} %): not a rectified pair (fx {fx:g}, fy {fy:g})")
    r = calib.get("R_rect_00")
    if r is not None:
        r3 = np.asarray(r, np.float64)[:3, :3]
        if not (np.isfinite(r3).all() and np.allclose(r3 @ r3.T, np.eye(3), atol=1e-3)
                and np.linalg.det(r3) > 0):
            raise SVSError("calibration R_rect_00: not a rotation matrix (R R^T != I or det <= 0)")


def kitti_focal_baseline(calib: dict) -> tuple[float, float]:
    """focal = P_rect_02[0, 0]; baseline = b3 - b2 with b_i = P_rect_0i[0, 3] / -P_rect_0i[0, 0]
    (paper Sec. 4.1). SVSError for an unrectified pair (``check_rectified``)."""
    p2, p3 = calib["P_rect_02"], calib["P_rect_03"]
    for name, p in (("P_rect_02", p2), ("P_rect_03", p3)):
        if not (np.isfinite(p).all() and p[0, 0] > 0):
            raise SVSError(f"calibration {name}: focal length must be finite and positive, "
                           f"got {p[0, 0]:g}" + ("" if np.isfinite(p).all() else " (NaN/inf entries)"))
    check_rectified(calib)
    b2 = p2[0, 3] / -p2[0, 0]
    b3 = p3[0, 3] / -p3[0, 0]
    return float(p2[0, 0]), float(b3 - b2)


def kitti_camera(calib: dict, width: int, height: int) -> Camera:
    """Left (camera 2) Camera from a KITTI calib dict whose P matrices refer to ``width`` x
    ``height`` images."""
    fx, baseline = kitti_focal_baseline(calib)
    p2 = calib["P_rect_02"]
    return Camera(fx=fx, fy=float(p2[1, 1]), cx=float(p2[0, 2]), cy=float(p2[1, 2]),
                  baseline_m=baseline, width=int(width), height=int(height))


def _kitti_camera_from_kv(path: Path, width: int | None, height: int | None) -> Camera:
    # Only the projections are needed for a camera: KITTI 2012's calib files hold P0..P3 only.
    kv = read_key_values(path)
    if "P_rect_02" in kv:
        calib = read_kitti_cam_to_cam(path)
        native = calib["image_size_wh"]
    else:
        calib = {"P_rect_02": _matrix(kv, "P2", (3, 4), path),
                 "P_rect_03": _matrix(kv, "P3", (3, 4), path)}
        if width is None or height is None:
            raise SVSError(f"{path}: object-format calib holds no image size; pass width and height")
        native = (width, height)
    cam = kitti_camera(calib, *native)
    return cam if width is None or height is None else _resize(cam, width, height)


def _resize(cam: Camera, width: int, height: int) -> Camera:
    check_camera(cam, "calibration")  # a zero native size would divide by zero here
    return cam if (cam.width, cam.height) == (width, height) else cam.resized(width, height)


def read_camera_json(path: str | os.PathLike) -> Camera:
    """SVS-Synth's camera.json: {"fx", "fy", "cx", "cy", "baseline_m", "width", "height"}."""
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SVSError(f"{path}: camera file not found") from None
    except RecursionError:  # json's parser recurses per bracket: 100k nested brackets
        raise SVSError(f"{path}: cannot parse camera JSON (nested too deeply)") from None
    except (OSError, ValueError) as e:
        raise SVSError(f"{path}: cannot parse camera JSON ({str(e)[:200]})") from None
    keys = ("fx", "fy", "cx", "cy", "baseline_m", "width", "height")
    if not isinstance(d, dict):
        raise SVSError(f"{path}: camera JSON must be an object with keys {', '.join(keys)}")
    for k in keys:
        if k not in d:
            raise SVSError(f"{path}: calibration key {k!r} is missing")
        if not isinstance(d[k], (int, float)) or isinstance(d[k], bool):
            raise SVSError(f"{path}: calibration key {k!r} is not a number")
        if isinstance(d[k], int) and abs(d[k]) > 10**15:  # float() of a 400-digit integer overflows
            raise SVSError(f"{path}: calibration key {k!r} is not a plausible number ({len(str(d[k]))} digits)")
    return Camera(fx=float(d["fx"]), fy=float(d["fy"]), cx=float(d["cx"]), cy=float(d["cy"]),
                  baseline_m=float(d["baseline_m"]), width=int(d["width"]), height=int(d["height"]))


def camera_from_calib(path: str | os.PathLike, width: int | None = None,
                      height: int | None = None) -> Camera:
    """Camera of the left view from any supported calibration, scaled to ``width`` x ``height``.

    ``path`` may be a KITTI raw date folder or calib_cam_to_cam file, a KITTI object / 2012
    calib.txt (its P matrices refer to the image itself, so width/height are required),
    a Middlebury calib.txt, or a camera.json.
    """
    p = Path(path)
    if p.is_dir():
        if (p / RAW_CAM_TO_CAM).is_file():
            p = p / RAW_CAM_TO_CAM
        elif (p / "calib.txt").is_file():
            p = p / "calib.txt"
        elif (p / "camera.json").is_file():
            p = p / "camera.json"
        else:
            raise SVSError(f"{p}: no {RAW_CAM_TO_CAM}, calib.txt or camera.json in this folder")
    if not p.is_file():
        raise SVSError(f"{p}: calibration file not found")
    try:
        cam = _camera_from_file(p, width, height)
    except SVSError as e:  # the checks below the readers do not know the file name
        msg = str(e)
        raise SVSError(msg if msg.startswith(str(p)) else f"{p}: {msg}") from None
    return check_camera(cam, str(p))


def _camera_from_file(p: Path, width: int | None, height: int | None) -> Camera:
    if p.suffix.lower() == ".json":
        cam = read_camera_json(p)
        return cam if width is None or height is None else _resize(cam, width, height)
    if re.search(r"^\s*cam0\s*=", p.read_text(encoding="utf-8", errors="replace"), re.M):
        mb = read_middlebury_calib(p)
        k = mb["cam0"]
        cam = Camera(fx=float(k[0, 0]), fy=float(k[1, 1]), cx=float(k[0, 2]), cy=float(k[1, 2]),
                     baseline_m=mb["baseline_m"], width=mb["width"], height=mb["height"])
        return cam if width is None or height is None else _resize(cam, width, height)
    kv = read_key_values(p)
    two_view = any(a in kv and b in kv for a, b in (("P1", "P2"), ("P1_roi", "P2_roi")))
    if two_view and "P0" not in kv and "P_rect_02" not in kv:
        return _two_view_camera_from_kv(kv, p, width, height)
    if "P_rect_02" in kv or "P2" in kv:
        return _kitti_camera_from_kv(p, width, height)
    raise SVSError(f"{p}: unknown calibration format (expected P_rect_02, P2, cam0 or a camera.json)")


def _two_view_camera_from_kv(kv: dict[str, str], path: Path, width: int | None, height: int | None) -> Camera:
    """A rectified two-camera calib.txt (Karlsruhe sequences: ``P1`` left, ``P2`` right).
    Its images are the rectified ROI crops, so ``P1_roi`` / ``P2_roi`` win when present;
    baseline = -P2[0, 3] / fx. The matrices refer to the image itself (no rescale)."""
    if width is None or height is None:
        raise SVSError(f"{path}: this calibration needs the image size")
    left_key, right_key = ("P1_roi", "P2_roi") if "P1_roi" in kv and "P2_roi" in kv else ("P1", "P2")
    p1, p2 = _matrix(kv, left_key, (3, 4), path), _matrix(kv, right_key, (3, 4), path)
    fx = float(p1[0, 0])
    baseline = -float(p2[0, 3]) / fx if fx else 0.0
    return Camera(fx=fx, fy=float(p1[1, 1]), cx=float(p1[0, 2]), cy=float(p1[1, 2]),
                  baseline_m=baseline, width=width, height=height)


def check_camera_choice(calib: str | os.PathLike | None, fx: float | None, fy: float | None,
                        cx: float | None, cy: float | None, baseline_m: float | None) -> bool:
    """Which camera options go together: --calib or intrinsics, and with intrinsics both --fx
    and --baseline. Returns whether intrinsics were given; SVSError otherwise."""
    explicit = any(v is not None for v in (fx, fy, cx, cy, baseline_m))
    if calib is not None and explicit:
        raise SVSError("give either --calib or --fx/--fy/--cx/--cy/--baseline, not both")
    if explicit and (fx is None or baseline_m is None):
        raise SVSError("--fx and --baseline must be given together (--fy, --cx, --cy default to "
                       "fx and the image centre)")
    return explicit


def camera_from_options(width: int, height: int, calib: str | os.PathLike | None = None,
                        fx: float | None = None, fy: float | None = None, cx: float | None = None,
                        cy: float | None = None, baseline_m: float | None = None) -> Camera | None:
    """The camera a command's ``--calib`` or ``--fx --fy --cx --cy --baseline`` name, for a
    ``width`` x ``height`` image; None when neither was given (the caller picks a default).

    With intrinsics, --fx and --baseline are required; --fy defaults to fx and --cx / --cy
    to the image centre (pixel centres at integers).
    """
    explicit = check_camera_choice(calib, fx, fy, cx, cy, baseline_m)
    if calib is not None:
        return camera_from_calib(calib, width, height)
    if not explicit:
        return None
    fy = fx if fy is None else fy
    if not all(np.isfinite(v) and v > 0 for v in (fx, fy, baseline_m)):
        raise SVSError("--fx, --fy and --baseline must be positive and finite")
    return check_camera(Camera(fx=fx, fy=fy, cx=(width - 1) / 2.0 if cx is None else cx,
                               cy=(height - 1) / 2.0 if cy is None else cy, baseline_m=baseline_m,
                               width=width, height=height), "--fx/--fy/--cx/--cy/--baseline")
