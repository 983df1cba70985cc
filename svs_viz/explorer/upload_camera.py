"""The camera of an upload, and where it came from, in the order every command takes it
(docs/camera.md): the visitor's calibration file > the typed fx / baseline (or the command
line's --calib / --fx) > the photo's EXIF 35 mm-equivalent focal length > the assumed
camera (square pixels, KITTI's horizontal field of view)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from svs_model.camera import Camera, check_camera

FULL_FRAME_WIDTH_MM = 36.0

try:   # the one resolver of svs_model (issue 26); this module's own copy until it exists
    from svs_model.camera import ResolvedCamera, exif_focal_35mm, resolve_camera
except ImportError:  # pragma: no cover - replaced by the merge of the resolver
    ResolvedCamera = resolve_camera = exif_focal_35mm = None


@dataclass(frozen=True)
class _Resolved:
    camera: Camera
    source: Literal["calibration", "flags", "exif", "assumed"]
    detail: str


def _exif_focal_35mm(content: bytes) -> float | None:
    """The EXIF FocalLengthIn35mmFilm (tag 0xA405, mm) of an image's bytes, or None."""
    import io

    from PIL import Image

    try:
        with Image.open(io.BytesIO(content)) as im:
            exif = im.getexif()
            value = exif.get_ifd(0x8769).get(0xA405) or exif.get(0xA405)
    except Exception:  # noqa: BLE001 - no or broken EXIF: no focal length
        return None
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if 1.0 <= f <= 2000.0 else None


def resolve_upload_camera(width: int, height: int, calibration: tuple[str, bytes] | None,
                          typed: tuple[float, float] | None, spec, content: bytes | None,
                          scratch: Path):
    """(camera, source, detail) of a ``width`` x ``height`` upload; SVSError when the
    calibration or the typed numbers cannot give a usable depth.

    calibration: (file name, bytes) uploaded by the visitor; typed: (fx px, baseline m)
    from the page; spec: the command line's ``CameraSpec``; content: the image's bytes
    (for its EXIF)."""
    from svs_model.canonical import assumed_camera
    from svs_viz.explorer.state import calibration_camera
    from svs_viz.frames import CameraSpec
    from svs_viz.frames import resolve_camera as spec_camera

    make = ResolvedCamera or _Resolved
    if calibration is not None:
        camera = calibration_camera(*calibration, scratch, width, height)
        return make(camera, "calibration", f"from {calibration[0]}")
    if typed is not None:
        camera = spec_camera(CameraSpec(fx=typed[0], baseline_m=typed[1]), width, height)
        return make(camera, "flags", f"fx {typed[0]:g} px, baseline {typed[1]:g} m typed in the page")
    if spec.calib is not None or spec.explicit:
        camera = spec_camera(spec, width, height)
        check_camera(camera.fx, camera.baseline_m, names={"baseline_m": "baseline"})
        if spec.calib is not None:
            return make(camera, "calibration", f"from the command line's {Path(spec.calib).name}")
        return make(camera, "flags", "the command line's --fx / --baseline")
    reader = exif_focal_35mm or _exif_focal_35mm
    f35 = reader(content) if content is not None else None
    base = assumed_camera(width, height)
    if f35 is not None:
        fx = width * f35 / FULL_FRAME_WIDTH_MM
        camera = Camera(fx, fx, (width - 1) / 2.0, (height - 1) / 2.0, base.baseline_m, width, height)
        return make(camera, "exif", f"EXIF focal length {f35:g} mm (35 mm equivalent): fx {fx:.1f} px")
    return make(base, "assumed", "no calibration: square pixels and KITTI's field of view across "
                                 f"the width, fx {base.fx:.1f} px")
