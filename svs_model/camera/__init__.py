"""The camera: the pinhole stereo ``Camera`` (``pinhole``) and the one resolver of every
command (``resolve``: calibration > flags > EXIF > assumed)."""

from svs_model.camera.pinhole import (
    BASELINE_RANGE_M,
    FOCAL_BASELINE_RANGE,
    FOCAL_RANGE_PX,
    KITTI_BASELINE_M,
    KITTI_CAMERA_HEIGHT_M,
    KITTI_CX,
    KITTI_CY,
    KITTI_FX,
    KITTI_FY,
    KITTI_SIZE_WH,
    OPTION_NAMES,
    PRINCIPAL_POINT_LIMIT_PX,
    PRINCIPAL_POINT_MARGIN,
    Camera,
    check_camera,
    kitti_default_camera,
)
from svs_model.camera.resolve import (
    CAMERA_SOURCES,
    CameraSource,
    ResolvedCamera,
    assumed_camera,
    exif_camera,
    exif_focal_35mm,
    intrinsics_path,
    resolve_camera,
    write_intrinsics_json,
)

__all__ = ["BASELINE_RANGE_M", "CAMERA_SOURCES", "FOCAL_BASELINE_RANGE", "FOCAL_RANGE_PX", "KITTI_BASELINE_M",
           "KITTI_CAMERA_HEIGHT_M", "KITTI_CX", "KITTI_CY", "KITTI_FX", "KITTI_FY", "KITTI_SIZE_WH",
           "OPTION_NAMES", "PRINCIPAL_POINT_LIMIT_PX",
           "PRINCIPAL_POINT_MARGIN", "Camera", "CameraSource", "ResolvedCamera",
           "assumed_camera", "check_camera", "exif_camera", "exif_focal_35mm", "intrinsics_path",
           "kitti_default_camera", "resolve_camera", "write_intrinsics_json"]
