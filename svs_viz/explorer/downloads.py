"""What the Download buttons send: each file goes through the same writer as the command
line's, into the server's private temp folder, then into memory and the browser."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from svs_model.errors import SVSError
from svs_viz.export import Cloud, depth_mesh, write_cloud, write_mesh
from svs_viz.frames import FrameResult

DOWNLOADS = {
    "ply": "cloud as shown (PLY)",
    "glb": "mesh of the depth grid (GLB)",
    "disparity_png": "disparity (KITTI 16-bit PNG)",
    "depth_png": "depth (16-bit PNG, mm)",
    "depth_npy": "depth (.npy, metres)",
    "intrinsics": "camera intrinsics (JSON, beside the above)",
    "depth_colour": "depth, coloured with its colour bar (PNG)",
    "disparity_colour": "disparity, coloured with its colour bar (PNG)",
    "side_view": "side view (PNG)",
    "bev_view": "bird's-eye view (PNG)",
    "prob_npz": "probability volume (.npz)",
}


def depth_png_mm(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) metres -> uint16 millimetres; 0 = no depth in the format's range (no estimate,
    +inf / sky, or beyond 65.534 m)."""
    z = np.asarray(depth_m, np.float64)
    ok = np.isfinite(z) & (z > 0) & (z * 1000.0 < 65534.5)
    return np.where(ok, np.round(np.where(ok, z, 0) * 1000.0), 0).astype(np.uint16)


def make_download(kind: str, folder: Path, slug: str, frame_name: str, result: FrameResult,
                  method: str, cloud: Cloud, depth_cap_m: float, edge: float,
                  max_entropy: float | None, camera_source: tuple[str, str] = ("assumed", ""),
                  scores: dict | None = None, ground=None) -> tuple[str, bytes]:
    """(file name, bytes) of download ``kind`` (a key of DOWNLOADS) for ``method`` of
    ``result``; ``cloud`` is the cloud as shown; ``camera_source``: (source, detail) of the
    frame's camera. The file is removed from ``folder``."""
    from svs_model.io_utils import save_npy, write_kitti_disparity

    res = result
    folder.mkdir(parents=True, exist_ok=True)
    if kind == "ply":
        path = write_cloud(folder / f"{slug}_cloud.ply", cloud)
    elif kind == "glb":
        keep = res.keep(method, edge, max_entropy)
        mesh = depth_mesh(res.depth_m(method), res.frame.camera, res.frame.image,
                          res.disparities[method], keep, depth_cap_m, edge, res.native_width(method))
        path = write_mesh(folder / f"{slug}_mesh.glb", mesh)
    elif kind == "disparity_png":
        path = folder / f"{slug}_disparity_x256.png"
        write_kitti_disparity(path, np.where(res.valid[method], res.disparities[method], 0.0))
    elif kind == "depth_png":
        import cv2

        path = folder / f"{slug}_depth_mm.png"
        if not cv2.imwrite(str(path), depth_png_mm(res.depth_m(method))):
            raise SVSError(f"{path.name}: cannot write the depth PNG")
    elif kind == "depth_npy":
        path = folder / f"{slug}_depth_m.npy"
        save_npy(path, res.depth_m(method).astype(np.float32))
    elif kind == "intrinsics":
        from svs_model.camera import ResolvedCamera, write_intrinsics_json

        path = write_intrinsics_json(folder / f"{frame_name}_intrinsics.json",
                                     ResolvedCamera(res.frame.camera, *camera_source))
    elif kind in ("depth_colour", "disparity_colour"):
        path = folder / f"{slug}_{kind.split('_')[0]}_colour.png"
        _write_rgb(path, colour_map_png(res, method, kind.split("_")[0], depth_cap_m))
    elif kind in ("side_view", "bev_view"):
        from svs_viz.explorer.geometry_views import bev_image, side_image

        gt = None
        if "ground truth" in res.disparities and method != "ground truth":
            gt_depth = res.depth_m("ground truth")
            from svs_model.geometry import point_cloud

            gt, _, _ = point_cloud(np.where(np.isfinite(gt_depth), gt_depth, 0.0), res.frame.camera,
                                   res.frame.image, depth_cap_m=depth_cap_m)
        path = folder / f"{slug}_{kind}.png"
        img = side_image(cloud.points, cloud.colours, depth_cap_m, ground, gt, (1200, 600)) \
            if kind == "side_view" else bev_image(cloud.points, depth_cap_m, gt, (1000, 1000))
        _write_rgb(path, img)
    elif kind == "prob_npz":
        pred = res.prediction
        path = folder / f"{frame_name}_prob_volume.npz"
        h, w = res.frame.image.shape[:2]
        np.savez_compressed(
            path, prob_volume=pred.prob_volume.astype(np.float16),
            disparity_px_of_channel=(np.arange(pred.num_disparities) * pred.px_per_channel).astype(np.float32),
            image_size_wh=np.array((w, h)), fx_px=res.frame.camera.fx,
            baseline_m=res.frame.camera.baseline_m, fy_px=res.frame.camera.fy,
            cx_px=res.frame.camera.cx, cy_px=res.frame.camera.cy, camera_source=camera_source[0])
    else:
        raise SVSError(f"unknown download {kind!r}")
    try:
        data = path.read_bytes()
    finally:
        path.unlink(missing_ok=True)
    return path.name, data


def colour_map_png(res: FrameResult, method: str, which: str, depth_cap_m: float) -> np.ndarray:
    """(H + bar, W, 3) uint8 RGB: ``method``'s depth or disparity at the image's full size,
    coloured as the page's map, with its colour bar in metres or pixels below."""
    from svs_viz.explorer.maps import (
        depth_map,
        depth_map_legend,
        depth_range_m,
        disparity_map,
        disparity_map_legend,
        disparity_range_px,
    )
    from svs_viz.panels import with_legend

    h, w = res.frame.image.shape[:2]
    if which == "depth":
        z = res.depth_m(method)
        near, far = depth_range_m(z, depth_cap_m)
        return with_legend(depth_map(z, near, far, depth_cap_m), depth_map_legend(w, near, far, depth_cap_m))
    top = disparity_range_px(res.disparities[method], res.valid[method], res.max_disparity_px)
    return with_legend(disparity_map(res.disparities[method], top, res.valid[method]),
                       disparity_map_legend(w, top))


def _write_rgb(path: Path, rgb: np.ndarray) -> None:
    from svs_model.io_utils import write_image_rgb

    write_image_rgb(path, rgb)
