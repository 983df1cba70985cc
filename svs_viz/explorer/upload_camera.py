"""The camera of an upload, and where it came from, in the order every command takes it
(``svs_model.camera.resolve_camera``, docs/camera.md): the visitor's calibration file > the
typed fx / baseline (or the command line's --calib / --fx) > the photo's EXIF 35 mm
equivalent focal length > the assumed camera."""

from __future__ import annotations

from pathlib import Path

from svs_model.camera import ResolvedCamera, exif_focal_35mm, resolve_camera


def resolve_upload_camera(width: int, height: int, calibration: tuple[str, bytes] | None,
                          typed: tuple[float, float] | None, spec, content: bytes | None,
                          scratch: Path) -> ResolvedCamera:
    """The ResolvedCamera of a ``width`` x ``height`` upload; SVSError when the calibration
    or the typed numbers cannot give a usable depth.

    calibration: (file name, bytes) uploaded by the visitor; typed: (fx px, baseline m)
    from the page; spec: the command line's ``CameraSpec``; content: the image's bytes
    (for its EXIF)."""
    from svs_viz.explorer.state import calibration_camera

    if calibration is not None:
        camera = calibration_camera(*calibration, scratch, width, height)
        return ResolvedCamera(camera, "calibration", f"from {calibration[0]}")
    if typed is not None:
        r = resolve_camera(width, height, fx=typed[0], baseline_m=typed[1])
        return ResolvedCamera(r.camera, "flags", f"fx {typed[0]:g} px, baseline {typed[1]:g} m typed in the page")
    if spec.calib is not None or spec.explicit:
        r = resolve_camera(width, height, calib=spec.calib, fx=spec.fx, fy=spec.fy, cx=spec.cx, cy=spec.cy,
                           baseline_m=spec.baseline_m)
        where = f"the command line's {Path(spec.calib).name}" if spec.calib is not None else \
            f"the command line's {r.detail}"
        return ResolvedCamera(r.camera, r.source, where)
    return resolve_camera(width, height, exif_focal_35mm=exif_focal_35mm(content) if content else None)
