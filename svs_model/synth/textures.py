"""Procedural surface textures of SVS-Synth, defined in world space so both cameras see
the same surface pattern at the same 3D point.

Every pattern is box-filtered by the pixel footprint (metres covered by one pixel at the
hit), so far or grazing surfaces fade to their mean colour instead of aliasing
differently in the two views. ``ALBEDO[kind](material, world, surf, low_texture)``
returns per hit (albedo (N,3), reflect (N,), specular (N,)).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from svs_model.synth.world import Material, World

F32 = np.float32


@dataclass
class Surface:
    """Hits of one primitive: p (N,3) camera-frame points, uv (N,2) surface metres,
    normal (N,3), face (N,) int8, fp (N,) footprint metres (geometric mean of the pixel's
    across/along extents), fp_min (N,) footprint across the view (no slant), prim."""

    p: np.ndarray
    uv: np.ndarray
    normal: np.ndarray
    face: np.ndarray
    fp: np.ndarray
    fp_min: np.ndarray
    fp_max: np.ndarray
    prim: object


@lru_cache(maxsize=1)
def _table() -> np.ndarray:
    """256x256 random lattice values, padded to 257x257 (wrapped) so the +1 neighbours of
    any cell need no second wrap; flattened with row stride 257."""
    base = np.random.default_rng(20180618).random((256, 256), dtype=np.float32)
    return np.ascontiguousarray(np.pad(base, ((0, 1), (0, 1)), mode="wrap").ravel())


def value_noise(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Smooth value noise in [0, 1] on a unit lattice (period 256), mean 0.5."""
    t = _table()
    xf, yf = np.floor(x), np.floor(y)
    tx, ty = (x - xf).astype(F32), (y - yf).astype(F32)
    idx = (yf.astype(np.int32) & 255) * 257 + (xf.astype(np.int32) & 255)
    a, b = t.take(idx), t.take(idx + 1)
    c, d = t.take(idx + 257), t.take(idx + 258)
    sx = tx * tx * (F32(3) - F32(2) * tx)
    sy = ty * ty * (F32(3) - F32(2) * ty)
    ab = a + (b - a) * sx
    return ab + (c + (d - c) * sx - ab) * sy


def cell_hash(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """A random value in [0, 1) per integer lattice cell (e.g. one per brick)."""
    return _table().take(((np.asarray(j, np.int64) * 97 + 13) & 255) * 257 + (np.asarray(i, np.int64) & 255))


def fbm(x: np.ndarray, y: np.ndarray, fp: np.ndarray, octaves: int = 4, gain: float = 0.5) -> np.ndarray:
    """Fractal value noise in [0, 1], mean 0.5; ``fp`` is the pixel footprint in lattice
    units: each octave fades out between 0.25 and 0.5 cycles per pixel."""
    out = np.zeros(np.shape(x), F32)
    norm = 0.0
    for k in range(octaves):
        s = 2.0 ** k
        amp = gain ** k
        norm += amp
        w = np.clip(F32(2.0) - F32(4.0 * s) * fp, 0, 1)
        if not w.any():
            break
        out += F32(amp) * w * (value_noise(x * F32(s) + F32(19.1 * k), y * F32(s) + F32(7.3 * k)) - F32(0.5))
    return F32(0.5) + out / F32(norm)


def band(x: np.ndarray, width: float, fp: np.ndarray) -> np.ndarray:
    """Box-filtered coverage of the band |x| < width / 2 by a pixel of footprint ``fp``."""
    fp = np.maximum(fp, F32(1e-6))
    half = F32(width / 2)
    cover = np.minimum(x + fp / 2, half) - np.maximum(x - fp / 2, -half)
    return np.clip(cover / fp, 0, 1)


def pulse(x: np.ndarray, period: float, width: float, fp: np.ndarray) -> np.ndarray:
    """Coverage of stripes of ``width`` centred on multiples of ``period``; fades to the
    mean coverage where the footprint nears the period (no aliasing)."""
    d = (np.mod(x / F32(period) + F32(0.5), F32(1.0)) - F32(0.5)) * F32(period)
    sharp = band(d, width, fp)
    blend = np.clip(fp / F32(period) * 2 - F32(0.5), 0, 1)
    return sharp + (F32(width / period) - sharp) * blend


def _mix(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Per-hit blend of colours a, b ((3,) or (N,3)) with weights w (N,)."""
    return a + (b - a) * w[:, None]


def _shade(color: np.ndarray, n: np.ndarray, contrast: float) -> np.ndarray:
    """color (3,) or (N,3) modulated by noise n in [0, 1]."""
    return color * (F32(1.0) + F32(2.0 * contrast) * (n - F32(0.5)))[:, None]


def _zeros(n: int) -> np.ndarray:
    return np.zeros(n, F32)


# ----------------------------------------------------------------------------- kinds

def _ground(m: Material, world: World, s: Surface, low: bool):
    q = world.to_road(s.p).astype(F32)
    xr, zr = q[:, 0], q[:, 2]
    ax = np.abs(xr)
    pr = m.params
    half, sidewalk = pr["half"], pr["sidewalk"]
    out = np.empty((len(xr), 3), F32)
    zones = np.searchsorted(np.array([half, half + 0.2, half + sidewalk], F32), ax, side="right")
    for zone in range(4):
        sel = zones == zone
        if not sel.any():
            continue
        out[sel] = _GROUND_ZONES[zone](m, xr[sel], zr[sel], s.fp[sel], s.fp_min[sel], s.fp_max[sel], low)
    return out, _zeros(len(xr)), _zeros(len(xr))


def _road(m: Material, xr, zr, fp, fpx, fpz, low: bool):
    pr = m.params
    half, lane_w = pr["half"], pr["lane_w"]
    x, z = xr + m.offset[0], zr + m.offset[1]
    grain = fbm(x * F32(6), z * F32(6), fp * F32(6), 4)
    stain = fbm(x * F32(0.2), z * F32(0.2), fp * F32(0.2), 2)
    contrast = np.full(len(x), F32(m.contrast))
    if low and m.smooth:  # fresh, smooth asphalt patches: almost no texture
        patch = value_noise(x * F32(0.03) + F32(3.7), z * F32(0.03))
        smooth = np.clip((patch - F32(0.62 - 0.2 * pr["patchiness"])) * 10, 0, 1)
        contrast *= F32(1.0) - F32(0.94) * smooth
    road = m.colors[0] * ((F32(1) + F32(2) * contrast * (grain - F32(0.5))) * (F32(0.85) + F32(0.3) * stain))[:, None]
    inner = pulse(xr + F32(half), lane_w, pr["mark_w"], fpx) * (np.abs(xr) < half - lane_w / 2)
    inner *= pulse(z, pr["dash"] + pr["gap"], pr["dash"], fpz)
    edge = band(np.abs(xr) - F32(half - 0.3), pr["mark_w"], fpx)
    mark = np.clip(inner + edge, 0, 1) * (F32(0.75) + F32(0.5) * grain)
    return _mix(road, m.colors[3], np.clip(mark, 0, 1))


def _curb(m: Material, xr, zr, fp, fpx, fpz, low: bool):
    n = fbm(xr * F32(5) + m.offset[0], zr * F32(5), fp * F32(5), 3)
    return _shade(m.colors[1] * F32(1.2), n, 0.15)


def _sidewalk(m: Material, xr, zr, fp, fpx, fpz, low: bool):
    x, z = xr + m.offset[0], zr + m.offset[1]
    tiles = 1 - 0.5 * np.maximum(pulse(x, 0.5, 0.02, fp), pulse(z, 0.5, 0.02, fp))
    return _shade(m.colors[1], fbm(x * F32(3), z * F32(3), fp * F32(3), 3), 0.2) * tiles[:, None]


def _verge(m: Material, xr, zr, fp, fpx, fpz, low: bool):
    x, z = xr + m.offset[0], zr + m.offset[1]
    if m.params["grass"]:
        return _shade(m.colors[2], fbm(x * F32(4), z * F32(4), fp * F32(4), 4), 0.6)
    return _shade(m.colors[1] * F32(0.8), fbm(x * F32(8), z * F32(8), fp * F32(8), 3), 0.4)


_GROUND_ZONES = (_road, _curb, _sidewalk, _verge)


def _facade(m: Material, world: World, s: Surface, low: bool):
    pr = m.params
    n = len(s.p)
    u = s.uv[:, 0] + m.offset[0]
    h = F32(world.ground_y) - s.p[:, 1]
    fp = s.fp
    wall_c, glass_c = m.colors[0], m.colors[1]
    plain = low and m.smooth  # a uniform wall: the low-texture case
    if plain:
        wall = _shade(wall_c, fbm(u * F32(0.5), h * F32(0.5), fp * F32(0.5), 2), 0.03)
        win = _zeros(n)
    else:
        if pr["style"] == "brick":
            row = np.floor(h / F32(0.075))
            col = np.floor(u / F32(0.24) + F32(0.5) * (row % 2))
            fade = np.clip(F32(2) - fp / F32(0.04), 0, 1)
            var = F32(1) + (cell_hash(col, row) - F32(0.5)) * F32(0.35) * fade
            mortar = np.maximum(pulse(h, 0.075, 0.012, fp), pulse(u + F32(0.12) * (row % 2), 0.24, 0.012, fp))
            wall = _mix(wall_c * var[:, None], np.array([0.7, 0.68, 0.62], F32), mortar)
            wall = _shade(wall, fbm(u * F32(4), h * F32(4), fp * F32(4), 3), m.contrast * 0.5)
        elif pr["style"] == "panel":
            seams = np.maximum(pulse(u, 1.5, 0.03, fp), pulse(h, 1.2, 0.03, fp))
            wall = _shade(wall_c, fbm(u * F32(2), h * F32(2), fp * F32(2), 4), m.contrast)
            wall = wall * (F32(1) - F32(0.4) * seams)[:, None]
        else:
            wall = _shade(wall_c, fbm(u * F32(1.5), h * F32(1.5), fp * F32(1.5), 5), m.contrast)
        dx, dy = pr["win_dx"], pr["win_dy"]
        win = pulse(u - F32(pr["win_u0"]), dx, dx * pr["win_w"], fp)
        win = win * pulse(h - F32(dy * 0.55), dy, dy * pr["win_h"], fp) * (h > dy * 0.8)
        if pr["shop"]:
            shop = band(h - F32(1.6), 2.2, fp) * pulse(u - F32(pr["win_u0"]), 2 * dx, 1.6 * dx, fp)
            win = np.maximum(win, shop)
        win = win * (s.face != 1)
    albedo = wall.astype(F32)
    w = win > 0
    if w.any():  # glass only where there are windows
        glass = _shade(glass_c, fbm(u[w] * F32(3), h[w] * F32(3), fp[w] * F32(3), 2), 0.3)
        albedo[w] = _mix(wall[w], glass, win[w])
    roof = s.face == 1
    albedo[roof] = F32(0.25)
    return albedo.astype(F32), F32(m.reflect) * win, F32(m.specular) * win


def _car_body(m: Material, world: World, s: Surface, low: bool):
    half = s.prim.half.astype(F32)
    u, v = s.uv[:, 0], s.uv[:, 1]
    fp = s.fp
    paint = _shade(m.colors[0], fbm(u * F32(2) + m.offset[0], v * F32(2), fp * F32(2), 3), m.contrast)
    dark = np.array([0.05, 0.05, 0.05], F32)
    side = s.face == 0
    ends = s.face == 2
    # sides: wheels touching the road and a dark sill; ends: lamps, plate, bumper
    wheel_r = F32(min(0.33, half[1] * 0.8))
    wz = F32(half[2] - 0.85)
    wy = half[1] - wheel_r
    r_front = np.hypot(u - wz, v - wy)
    r_back = np.hypot(u + wz, v - wy)
    tire = np.maximum(band(r_front, 2 * wheel_r, fp), band(r_back, 2 * wheel_r, fp)) * side
    rim = np.maximum(band(r_front, wheel_r, fp), band(r_back, wheel_r, fp)) * side
    sill = band(v - half[1], 0.24, fp)
    ly = -half[1] + F32(0.22)
    lamps = band(np.abs(u) - (half[0] - F32(0.25)), 0.3, fp) * band(v - ly, 0.14, fp) * ends
    plate = band(u, 0.52, fp) * band(v - (ly + F32(0.3)), 0.12, fp) * ends
    albedo = _mix(paint, dark, np.maximum(tire, sill * (s.face != 1)))
    albedo = _mix(albedo, np.array([0.55, 0.55, 0.57], F32), rim)
    albedo = _mix(albedo, m.colors[1], lamps)
    albedo = _mix(albedo, np.array([0.9, 0.9, 0.85], F32), plate)
    paint_w = F32(1) - np.maximum(np.maximum(tire, sill), np.maximum(lamps, plate))
    return albedo.astype(F32), F32(m.reflect) * paint_w, F32(m.specular) * (F32(0.3) + F32(0.7) * paint_w)


def _car_cabin(m: Material, world: World, s: Surface, low: bool):
    half = s.prim.half.astype(F32)
    u, v = s.uv[:, 0], s.uv[:, 1]
    fp = s.fp
    side, ends = s.face == 0, s.face == 2
    width_u = np.where(side, half[2], half[0])
    sill = np.clip(band(np.abs(v) - half[1], 0.16, fp) + band(np.abs(u) - width_u, 0.24, fp), 0, 1)
    pillar = band(u, 0.12, fp) * side
    frame = np.maximum(sill, pillar)
    frame = np.where(side | ends, frame, F32(1.0))
    glass = _shade(m.colors[1], fbm(u * F32(5) + m.offset[0], v * F32(5), fp * F32(5), 2), 0.15)
    paint = _shade(m.colors[0], fbm(u * F32(2) + m.offset[0], v * F32(2), fp * F32(2), 3), m.contrast)
    albedo = _mix(glass, paint, frame)
    return albedo.astype(F32), F32(m.reflect) * (F32(1) - frame) + F32(0.3) * frame, np.full(len(u), F32(m.specular))


def _pole(m: Material, world: World, s: Surface, low: bool):
    u, v = s.uv[:, 0] + m.offset[0], s.uv[:, 1]
    n = fbm(u * F32(8), v * F32(1.5), s.fp * F32(8), 4)
    return _shade(m.colors[0], n, m.contrast), np.full(len(u), F32(m.reflect)), np.full(len(u), F32(m.specular))


def _bark(m: Material, world: World, s: Surface, low: bool):
    u, v = s.uv[:, 0] + m.offset[0], s.uv[:, 1]
    k = F32(1 / m.scale)
    n = fbm(u * k * F32(4), v * k, s.fp * k * F32(4), 5)
    return _shade(m.colors[0], n, m.contrast), _zeros(len(u)), _zeros(len(u))


def _foliage(m: Material, world: World, s: Surface, low: bool):
    u, v = s.uv[:, 0] + m.offset[0], s.uv[:, 1] + m.offset[1]
    k = F32(1 / m.scale)
    n = fbm(u * k, v * k, s.fp * k, 5, gain=0.6)
    clumps = fbm(u * k * F32(0.1), v * k * F32(0.1), s.fp * k * F32(0.1), 2)
    w = np.clip((n - F32(0.5)) * F32(3 * m.contrast) + F32(0.5), 0, 1)
    albedo = _mix(m.colors[0], m.colors[1], w) * (F32(0.7) + F32(0.6) * clumps)[:, None]
    return albedo.astype(F32), _zeros(len(u)), _zeros(len(u))


def _pattern(m: Material, world: World, s: Surface, low: bool):
    n_hits = len(s.p)
    k = F32(1 / m.scale)
    c, sn = np.cos(m.params["angle"]), np.sin(m.params["angle"])
    u = s.uv[:, 0] + s.face * F32(37.0)
    v = s.uv[:, 1] + s.face * F32(11.0)
    a = (u * F32(c) - v * F32(sn)) * k + m.offset[0]
    b = (u * F32(sn) + v * F32(c)) * k + m.offset[1]
    fpk = s.fp * k
    c0, c1, c2 = m.colors
    if low and m.smooth:
        albedo = _shade(c0, fbm(a * F32(0.3), b * F32(0.3), fpk * F32(0.3), 2), 0.03)
        return albedo.astype(F32), F32(m.reflect) * np.ones(n_hits, F32), F32(m.specular) * np.ones(n_hits, F32)
    kind = m.params["pattern"]
    if kind == 0:
        w = np.clip((fbm(a, b, fpk, 5) - F32(0.5)) * F32(4) + F32(0.5), 0, 1)
    elif kind == 1:
        w = pulse(a, 1.0, 0.5, fpk)
    elif kind == 2:
        sa, sb = pulse(a, 1.0, 0.5, fpk), pulse(b, 1.0, 0.5, fpk)
        w = sa * (1 - sb) + sb * (1 - sa)
    else:
        w = np.clip((value_noise(a * F32(2), b * F32(2)) - F32(0.55)) * F32(8), 0, 1)
        w = w + (F32(0.5) - w) * np.clip(fpk * F32(4) - F32(1), 0, 1)
    albedo = _mix(c0, c1, w)
    detail = fbm(a * F32(6), b * F32(6), fpk * F32(6), 4)
    albedo = _mix(albedo, c2, np.clip((detail - F32(0.5)) * F32(2 * m.contrast) + F32(0.2), 0, 1))
    return albedo.astype(F32), np.full(n_hits, F32(m.reflect)), np.full(n_hits, F32(m.specular))


ALBEDO = {
    "ground": _ground, "facade": _facade, "car_body": _car_body, "car_cabin": _car_cabin,
    "pole": _pole, "bark": _bark, "foliage": _foliage, "pattern": _pattern,
}
