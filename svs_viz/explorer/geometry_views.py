"""2D views that show geometry: an orthographic side view (y-z: the road as a line at its
height), a bird's-eye view (x-z occupancy, coloured by height, with range rings), and the
error-by-distance plot of the scores' depth bins. Images are (H, W, 3) uint8 RGB."""

from __future__ import annotations

import cv2
import numpy as np

from svs_viz.explorer.measure import GroundPlane

VIEW_W, VIEW_H = 420, 210
MARGIN = 28
GT_RGB = (0, 170, 70)
RING_M = (10, 20, 40, 80)
METHOD_RGB = ((220, 60, 30), (40, 90, 220), (150, 60, 180), (230, 150, 20))


def _text(img, text, x, y, colour=(60, 60, 60), scale=0.36):
    cv2.putText(img, text, (int(x), int(y)), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def side_image(points: np.ndarray, colours: np.ndarray, depth_cap_m: float,
               ground: GroundPlane | None = None, gt_points: np.ndarray | None = None,
               size_wh: tuple[int, int] = (VIEW_W, VIEW_H)) -> np.ndarray:
    """Orthographic view from the left: z (m, ahead) to the right, -y (m, up) upwards; the
    camera at the left edge; the fitted ground plane's line dashed; GT points green."""
    w, h = size_wh
    img = np.full((h, w, 3), 250, np.uint8)
    z_max = float(depth_cap_m)
    y_lo, y_hi = -3.0, 0.25 * z_max / (w / h)   # metres below / above the camera shown
    sx = (w - 2 * MARGIN) / z_max
    sy = (h - 2 * MARGIN) / (y_hi - y_lo)
    scale = min(sx, sy * 4)   # vertical exaggeration at most 4x

    def px(z, up):
        return MARGIN + z * sx, h - MARGIN - (up - y_lo) * min(sy, scale)

    for z in range(0, int(z_max) + 1, 10):
        x, _ = px(z, 0)
        cv2.line(img, (int(x), MARGIN // 2), (int(x), h - MARGIN), (225, 225, 225), 1)
        _text(img, f"{z}", x - 6, h - 8)
    for cloud, col in ((points, None), (gt_points, GT_RGB)):
        if cloud is None or len(cloud) == 0:
            continue
        c = np.asarray(cloud, np.float32)
        keep = (c[:, 2] > 0) & (c[:, 2] <= z_max)
        x, y = px(c[keep, 2], -c[keep, 1])
        ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        xi, yi = x[ok].astype(int), y[ok].astype(int)
        img[yi, xi] = col if col is not None else np.asarray(colours)[keep][ok]
    x0, y0 = px(0, 0)
    cv2.circle(img, (int(x0), int(y0)), 4, (230, 60, 20), -1)
    if ground is not None:
        n = np.asarray(ground.normal)
        zs = np.array([0.0, z_max])
        ys = -(ground.offset_m + n[2] * zs) / n[1]   # the plane at x = 0
        (xa, ya), (xb, yb) = [px(z, -y) for z, y in zip(zs, ys, strict=False)]
        cv2.line(img, (int(xa), int(ya)), (int(xb), int(yb)), (40, 40, 200), 1, cv2.LINE_AA)
        _text(img, f"ground {ground.height_m:.2f} m below, pitch {ground.pitch_deg:+.1f} deg",
              MARGIN, 14, (40, 40, 200))
    _text(img, "z ahead (m)", w - 90, h - 8)
    return img


def bev_image(points: np.ndarray, depth_cap_m: float, gt_points: np.ndarray | None = None,
              size_wh: tuple[int, int] = (VIEW_W, VIEW_W)) -> np.ndarray:
    """Bird's-eye view: x (m, right) across, z (m, ahead) up the image, the camera at the
    bottom centre; each cell coloured by the highest point in it (turbo, -1 .. 3 m above
    the camera's height - 1.65 m); range rings at 10, 20, 40, 80 m; GT points green."""
    w, h = size_wh
    img = np.full((h, w, 3), 250, np.uint8)
    z_max = float(depth_cap_m)
    s = (h - MARGIN) / z_max
    cx, cy = w / 2.0, h - MARGIN / 2.0
    for r in RING_M:
        if r <= z_max:
            cv2.circle(img, (int(cx), int(cy)), int(r * s), (215, 215, 215), 1, cv2.LINE_AA)
            _text(img, f"{r} m", cx + r * s * 0.71 + 2, cy - r * s * 0.71)
    if len(points):
        c = np.asarray(points, np.float32)
        keep = (c[:, 2] > 0) & (c[:, 2] <= z_max)
        c = c[keep]
        x = (cx + c[:, 0] * s).astype(int)
        y = (cy - c[:, 2] * s).astype(int)
        ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        height = np.clip((-c[ok, 1] + 1.65 + 1.0) / 4.0, 0, 1)   # above the ground, -1 .. 3 m
        order = np.argsort(height)           # the highest point of a cell is drawn last
        lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1]
        img[y[ok][order], x[ok][order]] = lut[(height[order] * 255).astype(int)]
    if gt_points is not None and len(gt_points):
        g = np.asarray(gt_points, np.float32)
        g = g[(g[:, 2] > 0) & (g[:, 2] <= z_max)]
        x, y = (cx + g[:, 0] * s).astype(int), (cy - g[:, 2] * s).astype(int)
        ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        img[y[ok], x[ok]] = GT_RGB
    cv2.circle(img, (int(cx), int(cy)), 4, (230, 60, 20), -1)
    return img


def error_by_distance_plot(scores: dict, size_wh: tuple[int, int] = (VIEW_W, 190)) -> np.ndarray:
    """AbsRel against GT distance (the scores' ``bins``), one line per method; a note when
    the frame has no ground truth."""
    w, h = size_wh
    img = np.full((h, w, 3), 250, np.uint8)
    series = {m: s.get("bins") for m, s in scores.items() if s.get("bins")}
    if not series:
        _text(img, "no ground truth for this frame: no error by distance", 14, h // 2, scale=0.45)
        return img
    labels = list(next(iter(series.values())))
    top = max([b["abs_rel"] for bins in series.values() for b in bins.values()
               if b["abs_rel"] is not None] + [0.05])
    x0, x1, y0, y1 = 44, w - 12, 16, h - 34
    cv2.rectangle(img, (x0, y0), (x1, y1), (200, 200, 200), 1)
    xs = np.linspace(x0 + 20, x1 - 20, len(labels))
    for x, lab in zip(xs, labels, strict=False):
        _text(img, lab, x - 14, y1 + 14)
    _text(img, "GT distance (m)", (x0 + x1) / 2 - 40, h - 6)
    for frac in (0.0, 0.5, 1.0):
        y = y1 - frac * (y1 - y0)
        _text(img, f"{top * frac:.2f}", 4, y + 4)
    _text(img, "AbsRel", x0 + 4, y0 + 12)
    for i, (method, bins) in enumerate(series.items()):
        col = METHOD_RGB[i % len(METHOD_RGB)]
        pts = [(int(x), int(y1 - b["abs_rel"] / top * (y1 - y0)))
               for x, b in zip(xs, bins.values(), strict=False) if b["abs_rel"] is not None]
        for a, b in zip(pts, pts[1:], strict=False):
            cv2.line(img, a, b, col, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 3, col, -1, cv2.LINE_AA)
        _text(img, method[:22], x1 - 150, y0 + 14 + 13 * i, col)
    return img
