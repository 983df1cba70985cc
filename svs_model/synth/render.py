"""Shading of SVS-Synth hits: Lambert sun + ambient on the world-space albedo, a sky at
infinity, and (optionally) view-dependent mirror reflections of a distant skyline plus
specular highlights, which differ between the two cameras as on real glass and paint."""

from __future__ import annotations

import numpy as np

from svs_model.synth.raycast import RayGrid
from svs_model.synth.textures import ALBEDO, F32, Surface, fbm, pulse, value_noise
from svs_model.synth.world import World


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def sky_color(world: World, d: np.ndarray) -> np.ndarray:
    """Sky radiance (N,3) for unit directions d (N,3): depends on the direction only, so
    it is identical in both views (disparity 0)."""
    el = np.clip(-d[:, 1], 0, 1)
    base = world.sky_horizon + (world.sky_zenith - world.sky_horizon) * np.sqrt(el)[:, None]
    k = F32(1.0) / (el + F32(0.12))
    cloud = fbm(d[:, 0] * k * F32(1.5) + F32(40), d[:, 2] * k * F32(1.5), np.full(len(d), F32(0.002)), 3)
    cover = np.clip((cloud - F32(0.5)) * F32(4), 0, 1) * F32(world.cloudiness)
    return (base + (F32(0.95) - base) * cover[:, None]).astype(F32)


def env_color(world: World, r: np.ndarray) -> np.ndarray:
    """What a mirror shows along unit directions r (N,3): a far skyline of blocks with
    lit windows above a dark ground, and the sky above it; all at infinity."""
    el = -r[:, 1]
    az = np.arctan2(r[:, 0], r[:, 2])
    block = np.floor(az * F32(9))
    skyline = F32(0.03) + F32(0.35) * value_noise(block + F32(0.5), np.full(len(r), F32(3.5)))
    fp = np.full(len(r), F32(0.02))
    lit = pulse(az * F32(70), 1.0, 0.45, fp) * pulse(el * F32(70), 1.0, 0.5, fp)
    building = (F32(0.25) + F32(0.45) * value_noise(block + F32(0.5), np.full(len(r), F32(9.5))))[:, None]
    building = building * (F32(0.75) + F32(0.5) * lit)[:, None]
    ground = (F32(0.12) + F32(0.1) * value_noise(az * F32(30), el * F32(30)))[:, None]
    out = np.repeat(np.where((el < 0)[:, None], ground, building).astype(F32), 3, axis=1)
    open_sky = el >= skyline
    out[open_sky] = sky_color(world, r[open_sky])
    return out


def light(world: World, albedo: np.ndarray, reflect: np.ndarray, specular: np.ndarray,
          normal: np.ndarray, view: np.ndarray, reflective: bool) -> np.ndarray:
    """Radiance (N,3) of hits seen along unit rays ``view`` (N,3) (camera -> point)."""
    sun = world.sun_dir.astype(F32)
    ndl = np.clip(normal @ sun, 0, 1)
    color = albedo * (F32(world.ambient) + F32(world.sun) * ndl)[:, None]
    if not reflective:
        return color
    shiny = (reflect > 0) | (specular > 0)
    if not shiny.any():
        return color
    n, v = normal[shiny], view[shiny]
    cos = np.clip(-(n * v).sum(1), 0, 1)
    fresnel = F32(0.35) + F32(0.65) * (F32(1) - cos) ** 5
    kr = (reflect[shiny] * fresnel)[:, None]
    mirror = v + F32(2) * cos[:, None] * n
    half = _unit(sun[None, :] - v)
    hl = np.clip((n * half).sum(1), 0, 1) ** 60 * specular[shiny] * F32(world.sun * 1.5)
    color[shiny] = color[shiny] * (F32(1) - kr) + env_color(world, mirror) * kr + hl[:, None]
    return color


def surfaces(world: World, rays: RayGrid, t: np.ndarray, ids: np.ndarray, windows: list,
             focal_px: float):
    """Yield (k, window, mask, Surface, view) for each primitive's hits in a cast.

    ``mask`` selects the primitive's hits inside its window; ``view`` (N,3) are the unit
    ray directions; footprints come from the ray length and ``focal_px``.
    """
    o = rays.origin.astype(F32)
    for k, prim in enumerate(world.primitives):
        win = windows[k]
        if win is None:
            continue
        r0, r1, c0, c1 = win
        mask = ids[r0:r1, c0:c1] == k
        if not mask.any():
            continue
        shape = (r1 - r0, c1 - c0)
        d = np.stack([np.broadcast_to(a, shape)[mask] for a in rays.sub(win)], axis=1)
        tk = t[r0:r1, c0:c1][mask]
        p = o + tk[:, None] * d
        normal, uv, face = prim.surface(p)
        dn = np.linalg.norm(d, axis=1)
        view = d / dn[:, None]
        cos = (normal * view).sum(1)
        normal = np.where((cos > 0)[:, None], -normal, normal).astype(F32)  # face the viewer
        dist = tk * dn
        fp_min = dist / F32(focal_px)
        fp_max = fp_min / np.maximum(np.abs(cos), F32(0.02))
        surf = Surface(p.astype(F32), uv.astype(F32), normal, face, np.sqrt(fp_min * fp_max),
                       fp_min, fp_max, prim)
        yield k, win, mask, surf, view.astype(F32)


def shade_view(world: World, rays: RayGrid, t: np.ndarray, ids: np.ndarray, windows: list,
               focal_px: float, low_texture: bool, reflective: bool) -> np.ndarray:
    """(H, W, 3) float32 radiance in [0, ~1] of one camera's cast."""
    img = np.empty(rays.shape + (3,), F32)
    sky = ids < 0
    if sky.any():
        d = np.stack([np.broadcast_to(a, rays.shape)[sky] for a in (rays.dx, rays.dy, rays.dz)], axis=1)
        img[sky] = sky_color(world, _unit(d))
    for k, (r0, r1, c0, c1), mask, surf, view in surfaces(world, rays, t, ids, windows, focal_px):
        mat = world.materials[k]
        albedo, reflect, spec = ALBEDO[mat.kind](mat, world, surf, low_texture)
        img[r0:r1, c0:c1][mask] = light(world, albedo, reflect, spec, surf.normal, view, reflective)
    return img


def reflectance(world: World, ids: np.ndarray) -> np.ndarray:
    """LiDAR intensity in [0, 1] per hit id (-1 = miss -> 0): the mean of the material's
    base colour (texture detail is below the beam's footprint anyway)."""
    base = np.array([float(np.mean(m.colors[0])) for m in world.materials] + [0.0], np.float32)
    return base[ids]
