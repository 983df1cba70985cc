"""SVS-Synth: procedural stereo scenes with exact ground truth.

``render_scene(seed, width, height, mode)`` ray-casts a random world (``driving``: a
street seen from KITTI's camera, or from a rig drawn per scene; ``flying``:
FlyingThings3D-like floating shapes) into a rectified stereo pair, with depth and
disparity for both views, the left view's occlusion and object maps, and a simulated
Velodyne sweep. Imperfections real cameras have (noise, gain difference, blur,
low-texture and reflective surfaces) are on by default and each is a knob of
``SynthOptions``; none of them changes the ground truth.

Conventions: the left camera is the world origin (x right, y down, z forward, metres);
the right camera is translated by +baseline along x. A pitched rig (``synth.rig``) tilts
both cameras together about x, so the pair stays rectified and depth Z is camera z.
disparity_left(u, v) = fx * B / Z; the left pixel (u, v) shows up in the right view at
(u - disparity_left, v), and the right pixel (u, v) in the left view at
(u + disparity_right, v). Sky: depth inf, disparity 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from svs_model.camera import KITTI_CAMERA_HEIGHT_M, KITTI_SIZE_WH, Camera
from svs_model.data.sample import StereoSample
from svs_model.errors import SVSError
from svs_model.synth.lidar import AZIMUTH_HALF_RANGE_DEG, scan, tr_velo_to_cam
from svs_model.synth.raycast import PinholeRays, cast
from svs_model.synth.render import shade_view
from svs_model.synth.rig import Rig, flying_rig, resolve_rig
from svs_model.synth.world import World, driving_world, flying_world

MODES = ("driving", "flying")
# Seed ranges: training scenes use seeds below VAL_SEED_OFFSET, the held-out scenes of a
# training run start there, and evaluation's test scenes start at TEST_SEED_OFFSET.
VAL_SEED_OFFSET = 9_000_000
TEST_SEED_OFFSET = 10_000_000
OCCLUSION_REL_TOL = 1e-3  # a hit this much nearer than the point itself hides it


@dataclass(frozen=True)
class SynthOptions:
    """Imperfection knobs; the defaults make OpenCV BM/SGBM meet KITTI's difficulties.

    noise_sigma: Gaussian sensor noise, 8-bit levels (independent per camera and pixel).
    gain_diff: the right camera's gain is drawn in [1 - gain_diff, 1 + gain_diff].
    exposure_offset: the right camera's black level shift is drawn in +-, 8-bit levels.
    blur_sigma: Gaussian optics blur in pixels of the rendered image (both cameras).
    low_texture: smooth road patches and uniform walls (the sky is always plain).
    reflective: windows, car bodies and glass mirror a far skyline and show highlights,
        which differ between the two views.
    lidar: simulate the Velodyne sweep (training loops that do not need it can skip it).
    rig: the stereo rig (``synth.rig``): "kitti" (KITTI's camera, 1.65 m high, level: what
        evaluation scenes use), "varied" (a rig drawn per scene from its seed by
        ``sample_rig``: focal length, baseline, height, pitch, principal point) or a ``Rig``.
    """

    noise_sigma: float = 1.5
    gain_diff: float = 0.05
    exposure_offset: float = 3.0
    blur_sigma: float = 0.6
    low_texture: bool = True
    reflective: bool = True
    lidar: bool = True
    rig: str | Rig = "kitti"

    @classmethod
    def exact(cls, lidar: bool = True, rig: str | Rig = "kitti") -> SynthOptions:
        """Every imperfection off: images are the ideal rendering of the ground truth."""
        return cls(noise_sigma=0.0, gain_diff=0.0, exposure_offset=0.0, blur_sigma=0.0,
                   low_texture=False, reflective=False, lidar=lidar, rig=rig)


@dataclass
class SynthScene:
    """One rendered stereo frame with exact ground truth (see the module docstring).

    left, right: (H, W, 3) uint8 RGB. disparity_left, disparity_right: (H, W) float32 px,
    0 on sky. depth_left, depth_right: (H, W) float32 metres (camera z), inf on sky.
    occluded_left: (H, W) bool, True where the left pixel's 3D point is hidden from, or
    outside, the right camera. obj_map: (H, W) uint8 object instance id (> 0 on cars /
    floating objects). camera: the left camera (baseline inside). lidar_points: (N, 4)
    float32 x, y, z, reflectance in the Velodyne frame (x forward, y left, z up).
    tr_velo_to_cam: (4, 4) float64 Velodyne -> left camera frame (pitch included).
    rig: the rig it was seen through (also in ``meta["rig"]``, with ``meta["rig_source"]``).
    """

    left: np.ndarray
    right: np.ndarray
    disparity_left: np.ndarray
    disparity_right: np.ndarray
    depth_left: np.ndarray
    depth_right: np.ndarray
    occluded_left: np.ndarray
    obj_map: np.ndarray
    camera: Camera
    lidar_points: np.ndarray
    tr_velo_to_cam: np.ndarray
    seed: int = 0
    mode: str = "driving"
    meta: dict = field(default_factory=dict)
    rig: Rig | None = None


def flying_camera(width: int, height: int) -> Camera:
    """Square-pixel camera for the flying mode: KITTI's focal length and baseline scaled by
    width / 1242, so disparities in pixels match the driving mode at the same width."""
    return flying_rig(width, height).camera(width, height)


def _check_args(seed, width, height, mode) -> None:
    if mode not in MODES:
        raise SVSError(f"synth mode: expected one of {', '.join(MODES)}, got {mode!r}")
    for name, v in (("width", width), ("height", height)):
        if not isinstance(v, (int, np.integer)) or not 16 <= v <= 8192:
            raise SVSError(f"synth {name}: expected an integer in [16, 8192], got {v!r}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SVSError(f"synth seed: expected a non-negative integer, got {seed!r}")


def make_world(seed: int, camera: Camera, mode: str,
               camera_height_m: float = KITTI_CAMERA_HEIGHT_M) -> World:
    """The world of scene ``seed``: a street with the camera ``camera_height_m`` above the
    road (driving; its layout does not depend on the camera), or shapes placed in
    ``camera``'s view (flying)."""
    rng = np.random.default_rng(int(seed))
    if mode == "driving":
        return driving_world(rng, camera_height_m)
    return flying_world(rng, camera)


def _disparity(depth_m: np.ndarray, focal_baseline: float) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return (np.float32(focal_baseline) / depth_m).astype(np.float32)  # inf depth -> 0


def _occlusion(world: World, camera: Camera, depth_left: np.ndarray, disparity_left: np.ndarray,
               pitch_rad: float = 0.0) -> np.ndarray:
    """Cast from the right camera towards each left pixel's 3D point (it lies on the ray
    through right column u - d of the same row); anything nearer hides it."""
    h, w = depth_left.shape
    u_right = np.arange(w, dtype=np.float32)[None, :] - disparity_left
    dx = (u_right - np.float32(camera.cx)) / np.float32(camera.fx)
    slack = int(np.ceil(disparity_left.max())) + 1
    rays = PinholeRays(camera, [camera.baseline_m, 0.0, 0.0], dx_map=dx, col_slack=slack,
                       pitch_rad=pitch_rad)
    t, _ids, _w = cast(rays, world.primitives)
    finite = np.isfinite(depth_left)
    hidden = t < depth_left * np.float32(1 - OCCLUSION_REL_TOL) - np.float32(1e-3)
    outside = (u_right < 0) | (u_right > w - 1)
    return finite & (hidden | outside)


def _sensor(img: np.ndarray, rng: np.random.Generator, opts: SynthOptions, gain: np.ndarray,
            offset: float) -> np.ndarray:
    """Optics blur, gain/black level, noise, 8-bit quantisation: (H,W,3) float -> uint8."""
    if opts.blur_sigma > 0:
        img = cv2.GaussianBlur(img, (0, 0), opts.blur_sigma)
    img = img * gain.astype(np.float32) + np.float32(offset / 255.0)
    if opts.noise_sigma > 0:
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(opts.noise_sigma / 255.0)
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def render_scene(seed: int, width: int = KITTI_SIZE_WH[0], height: int = KITTI_SIZE_WH[1],
                 mode: str = "driving", options: SynthOptions | None = None) -> SynthScene:
    """Render scene ``seed`` at ``width`` x ``height`` (deterministic: same arguments, same
    arrays). The camera comes from ``options.rig`` (see ``synth.rig.resolve_rig``): by
    default KITTI's intrinsics scaled to the size (driving) or ``flying_camera`` (flying)."""
    _check_args(seed, width, height, mode)
    opts = options or SynthOptions()
    rig, rig_source = resolve_rig(opts.rig, int(seed), int(width), int(height), mode)
    camera = rig.camera(width, height)
    pitch = rig.pitch_rad
    world = make_world(seed, camera, mode, rig.height_m)
    fb = camera.focal_baseline
    focal_px = float(np.sqrt(camera.fx * camera.fy))

    views = {}
    for name, origin in (("left", [0.0, 0.0, 0.0]), ("right", [camera.baseline_m, 0.0, 0.0])):
        rays = PinholeRays(camera, origin, pitch_rad=pitch)
        t, ids, windows = cast(rays, world.primitives)
        img = shade_view(world, rays, t, ids, windows, focal_px, opts.low_texture, opts.reflective)
        views[name] = (t, ids, img)
    depth_left, ids_left, img_left = views["left"]
    depth_right, _ids_right, img_right = views["right"]
    disparity_left, disparity_right = _disparity(depth_left, fb), _disparity(depth_right, fb)
    occluded = _occlusion(world, camera, depth_left, disparity_left, pitch)
    obj_ids = np.array([min(m.obj_id, 255) for m in world.materials] + [0], np.uint8)
    obj_map = obj_ids[ids_left]  # id -1 (sky) picks the trailing 0

    sensor_rng = np.random.default_rng([int(seed), 1])
    gain = 1.0 + sensor_rng.uniform(-1, 1) * opts.gain_diff + sensor_rng.uniform(-0.01, 0.01, 3) * (opts.gain_diff > 0)
    offset = sensor_rng.uniform(-1, 1) * opts.exposure_offset
    left = _sensor(img_left, sensor_rng, opts, np.ones(3), 0.0)
    right = _sensor(img_right, sensor_rng, opts, gain, offset)
    lidar = scan(world, azimuth_half_range_deg=_lidar_half_range_deg(rig, width)) if opts.lidar \
        else np.zeros((0, 4), np.float32)
    tr = tr_velo_to_cam(rig.rotation() if pitch != 0.0 else None)
    return SynthScene(left, right, disparity_left, disparity_right, depth_left, depth_right,
                      occluded, obj_map, camera, lidar, tr, int(seed), mode,
                      meta={"right_gain": gain.tolist(), "right_offset": float(offset),
                            "rig": rig.to_dict(), "rig_source": rig_source},
                      rig=rig)


def _lidar_half_range_deg(rig: Rig, width: int) -> float:
    """The LiDAR's front sector: KITTI's +-50 degrees, widened (whole degrees, 2 of margin)
    when a wide rig sees farther to a side, so its depth covers the whole image."""
    edge = max(rig.cx_px + 0.5, width - 0.5 - rig.cx_px)
    return max(AZIMUTH_HALF_RANGE_DEG, float(np.ceil(np.degrees(np.arctan(edge / rig.fx_px)) + 2.0)))


def scene_to_sample(scene: SynthScene) -> StereoSample:
    """The scene as the record every reader returns (depth 0 / invalid on sky)."""
    valid = np.isfinite(scene.depth_left)
    return StereoSample(
        left=scene.left, right=scene.right,
        disparity_px=np.where(valid, scene.disparity_left, 0).astype(np.float32), valid=valid,
        depth_m=np.where(valid, scene.depth_left, 0).astype(np.float32),
        noc_mask=valid & ~scene.occluded_left, obj_map=scene.obj_map, camera=scene.camera,
        source_id=f"synth/{scene.mode}/{scene.seed}",
        meta={"dataset": "svs-synth", "mode": scene.mode, "seed": scene.seed, **scene.meta})


__all__ = ["SynthOptions", "SynthScene", "flying_camera", "render_scene",
           "scene_to_sample"]
