"""The stereo rig an SVS-Synth scene is seen through: intrinsics, baseline, mounting height
and pitch, either KITTI's (``kitti_rig``) or drawn per scene (``sample_rig``), so synthetic
training need not teach a single camera.

Frames. The world is built in the *level* frame: origin at the left camera's optical
centre, x right, y straight down (gravity), z forward along the road. The camera frame is
the level frame pitched about x: ``pitch_rad > 0`` tilts the camera DOWN (the optical axis
looks below the horizon, the horizon moves up in the image). Both cameras are pitched
together and the right one sits ``baseline_m`` along the shared x axis, so the pair stays
rectified: disparity = fx * baseline / depth, with depth the camera-frame z.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from svs_model.camera import (
    KITTI_BASELINE_M,
    KITTI_CAMERA_HEIGHT_M,
    KITTI_FX,
    KITTI_SIZE_WH,
    Camera,
    kitti_default_camera,
)
from svs_model.errors import SVSError

# Ranges of ``sample_rig``; each is what some camera people mount on a car or hold sees.
HFOV_DEG_RANGE = (55.0, 100.0)  # narrow automotive lenses .. wide dash cams / ZED (KITTI: 81 deg)
BASELINE_M_RANGE = (0.10, 0.80)  # ZED mini / phone-rig 0.1 m .. wide car rigs; KITTI 0.54 m
HEIGHT_M_RANGE = (1.2, 2.2)  # low hatchback roof / dash .. van or truck cab; KITTI 1.65 m
PITCH_DEG_MAX = 5.0  # mounting tolerance and a loaded car's nose-up / nose-down
CX_OFFSET_FRAC = 0.05  # principal point off the image centre, fraction of the width ...
CY_OFFSET_FRAC = 0.10  # ... and of the height (KITTI's cy sits 4 % of the height above it)
# The horizon row is kept in this band of the image height (0 = top) so every drawn rig
# sees road below it and sky or facades above it; a zero pitch always satisfies it.
HORIZON_ROW_FRAC = (0.3, 0.6)
PITCH_RAD_LIMIT = np.radians(30.0)  # explicit rigs beyond this are rejected as nonsense


@dataclass(frozen=True)
class Rig:
    """A rectified stereo rig at one render size.

    fx_px: horizontal focal length, pixels. fy_px: vertical focal length, pixels (None =
        square pixels, fy = fx; KITTI scaled to a non-native size is slightly non-square).
    cx_px, cy_px: principal point, pixels (pixel centres at integer coordinates).
    baseline_m: distance between the two optical centres, metres.
    height_m: left optical centre above the (flat) road, metres.
    pitch_rad: tilt about the camera x axis, radians, positive = looking down.
    """

    fx_px: float
    cx_px: float
    cy_px: float
    baseline_m: float
    height_m: float
    pitch_rad: float = 0.0
    fy_px: float | None = None

    def __post_init__(self) -> None:
        if self.fy_px is not None and self.fy_px == self.fx_px:  # one spelling of square pixels
            object.__setattr__(self, "fy_px", None)

    @property
    def fy(self) -> float:
        """The vertical focal length in pixels (``fx_px`` for square pixels)."""
        return self.fx_px if self.fy_px is None else self.fy_px

    def camera(self, width: int, height: int) -> Camera:
        """The left camera at ``width`` x ``height`` pixels (the baseline inside)."""
        return Camera(self.fx_px, self.fy, self.cx_px, self.cy_px, self.baseline_m, int(width), int(height))

    def rotation(self) -> np.ndarray:
        """(3, 3) level <- camera rotation: columns are the camera's x, y, z axes in the
        level frame (identity at zero pitch)."""
        c, s = np.cos(self.pitch_rad), np.sin(self.pitch_rad)
        return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])

    def down_in_camera(self) -> np.ndarray:
        """(3,) unit gravity direction in the camera frame: a road point P (camera frame,
        metres) satisfies P . down = height_m."""
        return np.array([0.0, np.cos(self.pitch_rad), np.sin(self.pitch_rad)])

    def horizon_row(self) -> float:
        """Image row (pixels) where the horizon of the flat road lies."""
        return float(self.cy_px - self.fy * np.tan(self.pitch_rad))

    def hfov_deg(self, width: int) -> float:
        """Horizontal field of view, degrees, of an image ``width`` pixels wide."""
        left, right = self.cx_px + 0.5, width - 0.5 - self.cx_px
        return float(np.degrees(np.arctan(left / self.fx_px) + np.arctan(right / self.fx_px)))

    def to_dict(self) -> dict:
        """Plain floats (JSON-able); ``fy_px`` is always filled in."""
        d = {k: float(v) for k, v in asdict(self).items() if v is not None}
        d["fy_px"] = float(self.fy)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Rig:
        return cls(**{k: float(d[k]) for k in ("fx_px", "cx_px", "cy_px", "baseline_m", "height_m",
                                               "pitch_rad", "fy_px") if k in d})

    def check(self) -> Rig:
        """Raise SVSError unless every field is finite and physically possible; returns self."""
        vals = asdict(self)
        if vals["fy_px"] is None:
            vals.pop("fy_px")
        for name, v in vals.items():
            if not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v):
                raise SVSError(f"synth rig {name}: expected a finite number, got {v!r}")
        for name in ("fx_px", "fy_px", "baseline_m", "height_m"):
            if name in vals and vals[name] <= 0:
                raise SVSError(f"synth rig {name}: expected > 0, got {vals[name]!r}")
        if abs(self.pitch_rad) > PITCH_RAD_LIMIT:
            raise SVSError(f"synth rig pitch_rad: expected within +-{PITCH_RAD_LIMIT:.3f}, got {self.pitch_rad!r}")
        return self


def kitti_rig(width: int = KITTI_SIZE_WH[0], height: int = KITTI_SIZE_WH[1]) -> Rig:
    """KITTI's rectified left camera (``kitti_default_camera``) scaled to the size, 1.65 m
    above the road, level: exactly the camera SVS-Synth's driving mode always used."""
    cam = kitti_default_camera(width, height)
    return Rig(cam.fx, cam.cx, cam.cy, cam.baseline_m, KITTI_CAMERA_HEIGHT_M, 0.0, fy_px=cam.fy)


def flying_rig(width: int, height: int) -> Rig:
    """The flying mode's fixed camera: square pixels, KITTI's focal length and baseline
    scaled by width / 1242 (disparities in pixels as in the driving mode), centred."""
    fx = KITTI_FX * width / KITTI_SIZE_WH[0]
    return Rig(fx, width / 2 - 0.5, height / 2 - 0.5, KITTI_BASELINE_M, KITTI_CAMERA_HEIGHT_M, 0.0, fy_px=fx)


def sample_rig(rng: np.random.Generator, width: int, height: int) -> Rig:
    """A random plausible rig for a ``width`` x ``height`` render (square pixels).

    Field of view uniform in HFOV_DEG_RANGE, baseline log-uniform in BASELINE_M_RANGE (so
    small baselines are common), height uniform in HEIGHT_M_RANGE, principal point uniform
    within CX/CY_OFFSET_FRAC of the centre, pitch uniform within +-PITCH_DEG_MAX among the
    pitches that keep the horizon row in HORIZON_ROW_FRAC.
    """
    hfov = np.radians(rng.uniform(*HFOV_DEG_RANGE))
    fx = (width / 2) / np.tan(hfov / 2)
    baseline = float(np.exp(rng.uniform(*np.log(BASELINE_M_RANGE))))
    cam_height = float(rng.uniform(*HEIGHT_M_RANGE))
    cx = (width - 1) / 2 + rng.uniform(-1, 1) * CX_OFFSET_FRAC * width
    cy = (height - 1) / 2 + rng.uniform(-1, 1) * CY_OFFSET_FRAC * height
    # horizon row = cy - fx tan(pitch): solve the band for tan(pitch)
    lo = max(-np.radians(PITCH_DEG_MAX), np.arctan((cy - HORIZON_ROW_FRAC[1] * height) / fx))
    hi = min(np.radians(PITCH_DEG_MAX), np.arctan((cy - HORIZON_ROW_FRAC[0] * height) / fx))
    pitch = float(rng.uniform(lo, hi))
    return Rig(float(fx), float(cx), float(cy), baseline, cam_height, pitch)


RIG_CHOICES = ("kitti", "varied")


def resolve_rig(choice: str | Rig, seed: int, width: int, height: int, mode: str) -> tuple[Rig, str]:
    """The rig scene ``seed`` is rendered with, and how it was chosen ("kitti", "varied",
    "explicit").

    "kitti": ``kitti_rig`` (driving) or ``flying_rig`` (flying), today's cameras. "varied":
    ``sample_rig`` from its own stream of the scene seed, so the world's layout does not
    depend on it. The flying world is built around the camera, so there the rig's height
    does not matter and its pitch is set to 0.
    """
    if isinstance(choice, Rig):
        rig, how = choice.check(), "explicit"
    elif choice == "kitti":
        rig, how = (kitti_rig(width, height) if mode == "driving" else flying_rig(width, height)), "kitti"
    elif choice == "varied":
        rig, how = sample_rig(np.random.default_rng([int(seed), 2]), width, height), "varied"
    else:
        raise SVSError(f"synth rig: expected one of {', '.join(RIG_CHOICES)} or a Rig, got {choice!r}")
    if mode != "driving" and rig.pitch_rad != 0.0:
        rig = Rig(rig.fx_px, rig.cx_px, rig.cy_px, rig.baseline_m, rig.height_m, 0.0, rig.fy_px)
    return rig, how


__all__ = ["BASELINE_M_RANGE", "CX_OFFSET_FRAC", "CY_OFFSET_FRAC", "HEIGHT_M_RANGE", "HFOV_DEG_RANGE",
           "HORIZON_ROW_FRAC", "PITCH_DEG_MAX", "RIG_CHOICES", "Rig", "flying_rig", "kitti_rig",
           "resolve_rig", "sample_rig"]
