"""The one camera resolver of every command (docs/camera.md): which camera a photo was
taken with, and where that answer came from.

Order: a calibration file > explicit --fx/--fy/--cx/--cy/--baseline > the EXIF 35 mm
equivalent focal length > the documented default (KITTI's horizontal field of view, square
pixels, KITTI's baseline). ``predict``, ``eval`` (where a dataset brings no camera),
``view``, ``log``, ``export``, ``demo``, the explorer's uploads and ``SVSPipeline`` all ask
``resolve_camera``; every output says ``ResolvedCamera.source``.
"""

from __future__ import annotations

import io
import json
import math
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from svs_model.camera.pinhole import (
    KITTI_BASELINE_M,
    KITTI_CX,
    KITTI_CY,
    KITTI_FX,
    KITTI_SIZE_WH,
    OPTION_NAMES,
    Camera,
    check_camera,
)
from svs_model.errors import SVSError

CameraSource = Literal["calibration", "flags", "exif", "assumed"]
CAMERA_SOURCES: tuple[CameraSource, ...] = ("calibration", "flags", "exif", "assumed")
# A 35 mm frame (36 x 24 mm) has a 43.27 mm diagonal: "35 mm equivalent" focal lengths are
# defined on the diagonal (CIPA DC-008, FocalLengthIn35mmFilm), so fx = f35 x diag_px / 43.27,
# which holds for any aspect ratio and either orientation.
FULL_FRAME_DIAGONAL_MM = math.hypot(36.0, 24.0)
# EXIF focal lengths outside this are not a lens (0 means "unknown" in EXIF).
EXIF_FOCAL_35MM_RANGE = (4.0, 2000.0)
ASSUMED_DETAIL = "KITTI's field of view across the width, square pixels, KITTI's baseline 0.533 m"


@dataclass(frozen=True)
class ResolvedCamera:
    """A camera and where it came from.

    camera: intrinsics (px) of the image as given, and the baseline (m).
    source: "calibration" (a file), "flags" (--fx/--baseline ...), "exif" (the photo's 35 mm
        equivalent focal length; baseline KITTI's), "assumed" (the documented default).
    detail: in words: the calib file's path, "--fx/--baseline", "EXIF 26 mm (35 mm equiv.)", ...
    """

    camera: Camera
    source: CameraSource
    detail: str

    @property
    def assumed(self) -> bool:
        """True when nothing about the photo's own camera was known (the default was taken)."""
        return self.source == "assumed"

    def resized(self, width: int, height: int) -> ResolvedCamera:
        """The same camera for the image resized to ``width`` x ``height``."""
        if (self.camera.width, self.camera.height) == (width, height):
            return self
        return replace(self, camera=self.camera.resized(width, height))

    def summary(self) -> str:
        """One line for a CLI summary or a log: ``camera: <source> (<detail>): fx ... px``."""
        c = self.camera
        return (f"camera: {self.source} ({self.detail}): fx {c.fx:.1f} fy {c.fy:.1f} px, principal "
                f"point ({c.cx:.1f}, {c.cy:.1f}), baseline {c.baseline_m:.3f} m at {c.width}x{c.height}")

    def to_dict(self) -> dict:
        """fx, fy, cx, cy (px), baseline_m, width, height, source, detail: the intrinsics
        JSON beside exported clouds and in the .npz side files."""
        return {**self.camera.to_dict(), "source": self.source, "detail": self.detail}


def assumed_camera(width: int, height: int) -> Camera:
    """The camera assumed for a photo without calibration, flags or EXIF focal: KITTI's field
    of view across the width, square pixels, the principal point where KITTI's sits
    (relative to the image size), KITTI's baseline."""
    s = width / KITTI_SIZE_WH[0]
    f = KITTI_FX * s
    return Camera(fx=f, fy=f, cx=KITTI_CX / KITTI_SIZE_WH[0] * width, cy=KITTI_CY / KITTI_SIZE_WH[1] * height,
                  baseline_m=KITTI_BASELINE_M, width=int(width), height=int(height))


def exif_camera(width: int, height: int, focal_35mm: float) -> Camera:
    """A photo's camera from its 35 mm equivalent focal length (mm): square pixels,
    fx = focal_35mm x diagonal_px / 43.27 mm, the principal point at the image centre, the
    baseline KITTI's (a photo has no second view)."""
    f = float(focal_35mm) * math.hypot(width, height) / FULL_FRAME_DIAGONAL_MM
    return Camera(fx=f, fy=f, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, baseline_m=KITTI_BASELINE_M,
                  width=int(width), height=int(height))


def exif_focal_35mm(path_or_bytes: str | os.PathLike | bytes) -> float | None:
    """The EXIF FocalLengthIn35mmFilm (mm) of an image file or its bytes; None when absent,
    zero, implausible (outside ``EXIF_FOCAL_35MM_RANGE``) or unreadable. Reads the header only."""
    import warnings

    from PIL import Image

    src = io.BytesIO(path_or_bytes) if isinstance(path_or_bytes, (bytes, bytearray)) else path_or_bytes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # DecompressionBombWarning: the pixels are not decoded
        limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None
        try:
            with Image.open(src) as im:
                exif = im.getexif()
                value = exif.get_ifd(0x8769).get(0xA405)  # Exif IFD: FocalLengthIn35mmFilm
        except Exception:  # noqa: BLE001 - any header PIL cannot parse has no usable EXIF
            return None
        finally:
            Image.MAX_IMAGE_PIXELS = limit
    try:
        f = float(value)
    except (TypeError, ValueError, OverflowError):
        return None
    lo, hi = EXIF_FOCAL_35MM_RANGE
    return f if lo <= f <= hi else None


def resolve_camera(width: int, height: int, *, calib: str | os.PathLike | None = None,
                   fx: float | None = None, fy: float | None = None, cx: float | None = None,
                   cy: float | None = None, baseline_m: float | None = None,
                   exif_focal_35mm: float | None = None) -> ResolvedCamera:
    """The camera of a ``width`` x ``height`` image (px): ``calib`` (a calibration file or
    folder, scaled to the image) > the flags (--fx and --baseline together; --fy defaults to
    fx, --cx / --cy to the image centre) > ``exif_focal_35mm`` (mm) > ``assumed_camera``.

    Every camera passes ``check_camera`` (finite, plausible focal, baseline and principal
    point). Raises SVSError for --calib with flags, --fx without --baseline, or a bad camera.
    """
    from svs_model.data.calib import camera_from_calib, check_camera_choice

    if width < 1 or height < 1:
        raise SVSError(f"image size must be positive, got {width}x{height}")
    explicit = check_camera_choice(calib, fx, fy, cx, cy, baseline_m)
    if calib is not None:
        return ResolvedCamera(camera_from_calib(calib, width, height), "calibration", str(calib))
    if explicit:
        given = "/".join(OPTION_NAMES[k] for k, v in (("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy),
                                                        ("baseline_m", baseline_m)) if v is not None)
        fy = fx if fy is None else fy
        cx = (width - 1) / 2.0 if cx is None else cx
        cy = (height - 1) / 2.0 if cy is None else cy
        check_camera(fx, baseline_m, fy=fy, cx=cx, cy=cy, width=width, height=height, names=OPTION_NAMES)
        camera = Camera(fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy), baseline_m=float(baseline_m),
                        width=int(width), height=int(height))
        return ResolvedCamera(camera, "flags", given)
    if exif_focal_35mm is not None:
        camera = exif_camera(width, height, exif_focal_35mm)
        check_camera(camera.fx, camera.baseline_m, fy=camera.fy, width=width, height=height, source="EXIF")
        return ResolvedCamera(camera, "exif", f"EXIF {exif_focal_35mm:g} mm (35 mm equiv.), KITTI baseline")
    return ResolvedCamera(assumed_camera(width, height), "assumed", ASSUMED_DETAIL)


def write_intrinsics_json(path: str | os.PathLike, resolved: ResolvedCamera) -> Path:
    """Write ``resolved.to_dict()`` (fx, fy, cx, cy, baseline_m, width, height, source,
    detail) as JSON at ``path``, atomically; returns the path. The file beside every
    exported cloud and explorer download; ``svs predict --calib`` reads it back as a
    camera.json."""
    from svs_model.io_utils import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(resolved.to_dict(), indent=1) + "\n", encoding="utf-8")
    return path


def intrinsics_path(cloud_path: str | os.PathLike) -> Path:
    """The intrinsics JSON beside an exported file: ``cloud.ply`` -> ``cloud.intrinsics.json``."""
    p = Path(cloud_path)
    return p.with_name(f"{p.stem}.intrinsics.json")
