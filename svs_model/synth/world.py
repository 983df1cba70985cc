"""What an SVS-Synth scene contains: primitives with materials, the sun and the sky.

Two generators, both pure functions of a numpy Generator:
- ``driving_world``: a road (lanes, lane marks, sidewalks), facades at the sides, cars,
  poles and trees, the camera a given height above the road (KITTI's: 1.65 m).
- ``flying_world``: random boxes and spheres floating in front of a textured plane
  (FlyingThings3D-like), with disparities spread like the driving world's at one width.
Every draw of the generators happens whatever the rendering options, so the geometry of a
seed never depends on them. Frame: the left camera's, level (x right, y down along
gravity, z forward; a pitched camera looks at it through rotated rays, see ``synth.rig``),
metres.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import numpy as np

from svs_model.camera import Camera
from svs_model.synth.raycast import Box, Cylinder, Plane, Sphere

GROUND_MAX_DEPTH_M = 1000.0  # the road ends here; beyond is sky


@dataclass
class Material:
    """How a surface looks. Colours are linear-ish RGB in [0, 1].

    kind: which texture function paints it (see ``synth_textures.ALBEDO``).
    scale: the pattern size in metres. contrast: texture amplitude.
    reflect / specular: mirror reflection and highlight strength, used when the rendering
        options enable reflective surfaces.
    smooth: this surface loses its texture when the options enable low-texture surfaces.
    offset: (2,) shift of the noise domain, so two objects never share a texture.
    obj_id: value in the object map (0 = background).
    """

    kind: str
    colors: np.ndarray
    scale: float = 1.0
    contrast: float = 0.3
    reflect: float = 0.0
    specular: float = 0.0
    smooth: bool = False
    offset: np.ndarray = field(default_factory=lambda: np.zeros(2, np.float32))
    params: dict = field(default_factory=dict)
    obj_id: int = 0


@dataclass
class World:
    mode: str
    primitives: list
    materials: list
    sun_dir: np.ndarray  # unit vector towards the sun
    ambient: float
    sun: float
    sky_zenith: np.ndarray
    sky_horizon: np.ndarray
    cloudiness: float
    ground_y: float = np.inf  # camera-frame y of the road plane (driving)
    road_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # camera <- road
    road_origin: np.ndarray = field(default_factory=lambda: np.zeros(3))  # camera position in the road frame

    def to_road(self, p_cam: np.ndarray) -> np.ndarray:
        """(N,3) camera-frame points -> road frame (x across, z along the road)."""
        return p_cam @ self.road_rotation + self.road_origin


def _rot_y(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random 3D rotation (from a random unit quaternion)."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, s, v), np.float32)


def _palette(rng: np.random.Generator, n: int = 3) -> np.ndarray:
    h = rng.random()
    return np.stack([_hsv(h + rng.uniform(-0.25, 0.25), rng.uniform(0.2, 0.9), rng.uniform(0.15, 0.95))
                     for _ in range(n)])


def _offset(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(0, 256, 2).astype(np.float32)


def _sun_and_sky(rng: np.random.Generator) -> dict:
    el, az = np.radians(rng.uniform(15, 65)), rng.uniform(0, 2 * np.pi)
    overcast = rng.random() < 0.35
    zenith = (np.array([0.72, 0.74, 0.78]) if overcast else np.array([0.30, 0.50, 0.85]))
    zenith = np.clip(zenith + rng.uniform(-0.06, 0.06, 3), 0, 1).astype(np.float32)
    horizon = np.clip(np.array([0.82, 0.85, 0.90]) + rng.uniform(-0.05, 0.05, 3), 0, 1).astype(np.float32)
    return dict(sun_dir=np.array([np.cos(el) * np.sin(az), -np.sin(el), np.cos(el) * np.cos(az)]),
                ambient=float(rng.uniform(0.35, 0.55)), sun=float(rng.uniform(0.45, 0.75) * (0.6 if overcast else 1.0)),
                sky_zenith=zenith, sky_horizon=horizon, cloudiness=float(rng.uniform(0.0, 0.3)))


# ----------------------------------------------------------------------------- driving

def _facade_material(rng: np.random.Generator) -> Material:
    style = rng.choice(["plaster", "brick", "panel"], p=[0.45, 0.3, 0.25])
    if style == "brick":
        wall = _hsv(rng.uniform(0.0, 0.08), rng.uniform(0.4, 0.7), rng.uniform(0.35, 0.6))
    elif style == "panel":
        wall = _hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.15), rng.uniform(0.45, 0.8))
    else:
        wall = _hsv(rng.uniform(0.05, 0.15), rng.uniform(0.05, 0.35), rng.uniform(0.55, 0.9))
    glass = _hsv(rng.uniform(0.5, 0.65), rng.uniform(0.1, 0.4), rng.uniform(0.08, 0.2))
    frame = _hsv(rng.uniform(0, 1), rng.uniform(0, 0.2), rng.uniform(0.2, 0.9))
    return Material(
        "facade", np.stack([wall, glass, frame]), scale=1.0,
        contrast=float(rng.uniform(0.15, 0.4)), reflect=0.75, specular=0.6,
        smooth=bool(rng.random() < 0.35), offset=_offset(rng),
        params=dict(style=str(style), win_dx=float(rng.uniform(2.2, 4.0)), win_dy=float(rng.uniform(2.8, 3.5)),
                    win_w=float(rng.uniform(0.35, 0.7)), win_h=float(rng.uniform(0.35, 0.6)),
                    win_u0=float(rng.uniform(0, 4)), shop=bool(rng.random() < 0.4)))


def _car_materials(rng: np.random.Generator, obj_id: int, facing_rear: bool,
                   length: float) -> tuple[Material, Material]:
    paint = (_hsv(0, 0, rng.choice([0.08, 0.5, 0.85])) if rng.random() < 0.5
             else _hsv(rng.uniform(0, 1), rng.uniform(0.4, 0.9), rng.uniform(0.25, 0.8)))
    glass = _hsv(rng.uniform(0.5, 0.65), 0.2, rng.uniform(0.05, 0.12))
    lights = np.array([0.8, 0.08, 0.05] if facing_rear else [0.95, 0.95, 0.85], np.float32)
    off = _offset(rng)
    body = Material("car_body", np.stack([paint, lights, glass]), contrast=0.04, reflect=0.3,
                    specular=0.9, offset=off, params=dict(length=length), obj_id=obj_id)
    cabin = Material("car_cabin", np.stack([paint, glass]), contrast=0.04, reflect=0.7,
                     specular=0.9, offset=off, obj_id=obj_id)
    return body, cabin


def driving_world(rng: np.random.Generator, camera_height_m: float) -> World:
    """A random street scene; the left camera sits ``camera_height_m`` above the road."""
    gy = float(camera_height_m)
    yaw = float(rng.uniform(-0.07, 0.07))
    lanes = int(rng.integers(2, 5))
    lane_w = float(rng.uniform(3.0, 3.7))
    half = lanes * lane_w / 2
    ego_lane = int(rng.integers(lanes))
    x_cam = -half + (ego_lane + 0.5) * lane_w + float(rng.uniform(-0.3, 0.3))
    sidewalk = float(rng.uniform(1.5, 4.0))
    rot = _rot_y(yaw)
    cam_road = np.array([x_cam, 0.0, 0.0])

    prims: list = []
    mats: list[Material] = []

    def add(prim, mat: Material) -> None:
        prims.append(prim)
        mats.append(mat)

    def box(center_road, half_size, yaw_local: float = 0.0) -> Box:
        c = rot.T @ (np.asarray(center_road, float) - cam_road)
        return Box(c, rot.T @ _rot_y(yaw_local), np.asarray(half_size, float))

    def point(p_road) -> np.ndarray:
        return rot.T @ (np.asarray(p_road, float) - cam_road)

    asphalt = float(rng.uniform(0.22, 0.38))
    ground = Material(
        "ground", np.stack([_hsv(0, 0, asphalt), _hsv(0.1, 0.05, rng.uniform(0.45, 0.65)),
                            _hsv(rng.uniform(0.18, 0.3), rng.uniform(0.3, 0.6), rng.uniform(0.2, 0.4)),
                            _hsv(0.13, 0.1, 0.85)]),
        contrast=float(rng.uniform(0.25, 0.5)), smooth=True, offset=_offset(rng),
        params=dict(half=half, lane_w=lane_w, lanes=lanes, sidewalk=sidewalk,
                    dash=float(rng.uniform(2.5, 4.0)), gap=float(rng.uniform(4.0, 8.0)),
                    mark_w=float(rng.uniform(0.1, 0.16)), patchiness=float(rng.uniform(0.3, 0.7)),
                    grass=bool(rng.random() < 0.5)))
    add(Plane(np.array([0.0, -1.0, 0.0]), -gy, GROUND_MAX_DEPTH_M), ground)

    for side in (-1, 1):
        if rng.random() < 0.85:
            z = float(rng.uniform(-15, -4))
            while z < 160:
                length = float(rng.uniform(6, 30))
                if rng.random() < 0.2:
                    z += float(rng.uniform(3, 20))
                    continue
                height, depth = float(rng.uniform(5, 24)), float(rng.uniform(6, 15))
                x_face = half + sidewalk + float(rng.uniform(0, 2.5))
                add(box([side * (x_face + depth / 2), gy - height / 2, z + length / 2],
                        [depth / 2, height / 2, length / 2]), _facade_material(rng))
                z += length + float(rng.uniform(0, 1.5)) * (rng.random() < 0.5)
    if rng.random() < 0.4:  # something closing the street far away
        zf, hf = float(rng.uniform(120, 260)), float(rng.uniform(8, 40))
        add(box([0.0, gy - hf / 2, zf + 10], [80.0, hf / 2, 10.0]), _facade_material(rng))

    footprints: list[tuple[float, float, float, float]] = []  # x, z, half width, half length

    def free(x: float, z: float, hw: float, hl: float) -> bool:
        if abs(x - x_cam) < hw + 1.2 and abs(z) < hl + 2.0:
            return False  # never on top of the cameras
        return all(abs(x - fx) > hw + fw + 0.4 or abs(z - fz) > hl + fl + 1.0
                   for fx, fz, fw, fl in footprints)

    n_cars, obj_id = int(rng.integers(2, 11)), 0
    for _ in range(n_cars):
        van = rng.random() < 0.15
        length = float(rng.uniform(4.8, 6.0) if van else rng.uniform(3.8, 4.8))
        width = float(rng.uniform(1.9, 2.1) if van else rng.uniform(1.6, 1.9))
        for _try in range(20):
            parked = rng.random() < 0.45
            if parked:
                s = -1 if rng.random() < 0.5 else 1
                x = s * (half - width / 2 - float(rng.uniform(0.15, 0.5)))
                z = float(rng.uniform(-3, 60))
            else:
                lane = int(rng.integers(lanes))
                x = -half + (lane + 0.5) * lane_w + float(rng.uniform(-0.4, 0.4))
                z = float(rng.uniform(5, 80))
            car_yaw = float(rng.normal(0, 0.04) + (rng.uniform(-0.5, 0.5) if parked and rng.random() < 0.1 else 0))
            if free(x, z, width / 2 + 0.3, length / 2 + 0.3):
                break
        else:
            continue
        footprints.append((x, z, width / 2, length / 2))
        obj_id += 1
        body, cabin = _car_materials(rng, obj_id, facing_rear=x >= x_cam - lane_w / 2, length=length)
        if van:
            h = float(rng.uniform(2.0, 2.6))
            add(box([x, gy - h / 2, z], [width / 2, h / 2, length / 2], car_yaw), body)
        else:
            hb, hc = float(rng.uniform(0.75, 0.95)), float(rng.uniform(0.45, 0.6))
            lc = length * float(rng.uniform(0.45, 0.6))
            add(box([x, gy - hb / 2, z], [width / 2, hb / 2, length / 2], car_yaw), body)
            shift = float(rng.uniform(-0.1, 0.3)) * length / 2
            cab_c = np.array([x, gy - hb - hc / 2, z]) + _rot_y(car_yaw) @ np.array([0.0, 0.0, shift])
            add(box(cab_c, [width / 2 - 0.08, hc / 2, lc / 2], car_yaw), cabin)

    for side in (-1, 1):
        z = float(rng.uniform(0, 15))
        while z < 160:
            h, r = float(rng.uniform(4, 9)), float(rng.uniform(0.05, 0.12))
            c = point([side * (half + 0.35), 0.0, z])
            add(Cylinder(np.array([c[0], c[2]]), r, gy - h, gy),
                Material("pole", np.stack([_hsv(0, 0, rng.uniform(0.3, 0.7))]), contrast=0.15,
                         reflect=0.15, specular=0.4, offset=_offset(rng)))
            z += float(rng.uniform(12, 35))
        if rng.random() < 0.6:
            z = float(rng.uniform(0, 10))
            while z < 120:
                x = side * (half + sidewalk * float(rng.uniform(0.5, 0.8)))
                trunk_h, trunk_r, crown_r = (float(rng.uniform(1.8, 3.2)), float(rng.uniform(0.1, 0.25)),
                                             float(rng.uniform(1.0, 2.6)))
                crown_h = max(trunk_h + 0.7 * crown_r, gy + 0.1 + crown_r + 0.3)
                c = point([x, 0.0, z])
                add(Cylinder(np.array([c[0], c[2]]), trunk_r, gy - crown_h, gy),
                    Material("bark", np.stack([_hsv(0.07, 0.5, rng.uniform(0.15, 0.35))]), scale=0.3,
                             contrast=0.5, offset=_offset(rng)))
                add(Sphere(point([x, gy - crown_h, z]), crown_r),
                    Material("foliage", np.stack([_hsv(rng.uniform(0.2, 0.35), rng.uniform(0.4, 0.8), rng.uniform(0.15, 0.4)),
                                                  _hsv(rng.uniform(0.15, 0.3), rng.uniform(0.3, 0.7), rng.uniform(0.35, 0.6))]),
                             scale=0.15, contrast=0.9, offset=_offset(rng)))
                z += float(rng.uniform(7, 18))

    return World("driving", prims, mats, ground_y=gy, road_rotation=rot.T, road_origin=cam_road,
                 **_sun_and_sky(rng))


# ----------------------------------------------------------------------------- flying

def _pattern_material(rng: np.random.Generator, size_m: float, obj_id: int) -> Material:
    return Material(
        "pattern", _palette(rng, 3), scale=size_m * float(rng.uniform(0.05, 0.35)),
        contrast=float(rng.uniform(0.3, 0.8)), reflect=0.5 if rng.random() < 0.25 else 0.0,
        specular=0.8, smooth=bool(rng.random() < 0.15), offset=_offset(rng),
        params=dict(pattern=int(rng.integers(4)), angle=float(rng.uniform(0, np.pi))), obj_id=obj_id)


def flying_world(rng: np.random.Generator, camera: Camera) -> World:
    """Random textured boxes and spheres in front of a tilted textured plane.

    Disparities (px at the camera's width W) are drawn uniformly in [~0.01 W, 0.09 W],
    about the span of the driving world (near road and cars ~0.06-0.08 W).
    """
    fb = camera.focal_baseline
    w = camera.width
    d_bg = float(rng.uniform(0.004, 0.02)) * w
    z_bg = fb / d_bg
    n = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), -1.0])
    n /= np.linalg.norm(n)
    prims: list = [Plane(n, float(n @ np.array([0.0, 0.0, z_bg])))]
    mats: list[Material] = [_pattern_material(rng, z_bg * 0.5, 0)]
    mats[0].smooth = False  # the background keeps its texture: it is most of the image
    for k in range(int(rng.integers(8, 21))):
        d = float(rng.uniform(1.3 * d_bg, 0.09 * w))
        z = fb / d
        u, v = rng.uniform(-0.1, 1.1) * w, rng.uniform(-0.1, 1.1) * camera.height
        center = np.array([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z])
        size = min(float(rng.uniform(0.06, 0.3)) * w * z / camera.fx, 0.8 * (z - 0.3))
        if rng.random() < 0.6:
            half = size / 2 * rng.uniform(0.3, 1.0, 3)
            prims.append(Box(center, random_rotation(rng), half))
        else:
            prims.append(Sphere(center, size / 2))
        mats.append(_pattern_material(rng, size, k + 1))
    return World("flying", prims, mats, **_sun_and_sky(rng))
