"""From a click to a pixel, and the readout of a pixel: a ray from the 3D view, a click on a
2D panel, or typed coordinates name a pixel (u, v) of the input; the readout lists every
method's disparity and depth there."""

from __future__ import annotations

import re

import numpy as np

from svs_model.camera import Camera
from svs_viz.frames import FrameResult

FRUSTUM_PLANE_M = 0.5       # distance of the frustum's image plane from the camera
PICK_ANGLE_RAD = 0.01       # a cloud point within ~0.6 degrees of the click ray is picked
# what the page's script writes into the pixel field on a panel click
PANEL_CLICK = re.compile(r"^panel:(?P<label>[^@]*)@(?P<x>-?\d+(\.\d+)?),(?P<y>-?\d+(\.\d+)?)"
                         r"/(?P<w>\d+)x(?P<h>\d+)(#\d+)?$")
WIPE = re.compile(r"^wipe:(?P<x>\d+(\.\d+)?)(#\d+)?$")
TYPED = re.compile(r"^\s*\(?\s*(?P<u>-?\d+(\.\d*)?)\s*[, ]\s*(?P<v>-?\d+(\.\d*)?)\s*\)?\s*$")


def pick_pixel(camera: Camera, points: np.ndarray, pixel_index: np.ndarray,
               ray_origin: np.ndarray, ray_direction: np.ndarray) -> tuple[int, int] | None:
    """The image pixel a click ray names: the frustum image if it hits it, else the
    nearest-to-camera cloud point within PICK_ANGLE_RAD of the ray; None when neither."""
    o = np.asarray(ray_origin, np.float64)
    d = np.asarray(ray_direction, np.float64)
    d = d / max(np.linalg.norm(d), 1e-12)
    if abs(d[2]) > 1e-9:
        t = (FRUSTUM_PLANE_M - o[2]) / d[2]
        if t > 0:
            p = o + t * d
            half_h = FRUSTUM_PLANE_M * camera.height / (2.0 * camera.fy)
            half_w = half_h * camera.width / camera.height
            u = (p[0] / half_w * 0.5 + 0.5) * camera.width
            v = (p[1] / half_h * 0.5 + 0.5) * camera.height
            if 0 <= u < camera.width and 0 <= v < camera.height:
                return int(u), int(v)
    if len(points) == 0:
        return None
    q = np.asarray(points, np.float64) - o
    along = q @ d
    perp = np.linalg.norm(q - along[:, None] * d, axis=1)
    ok = (along > 0) & (perp < PICK_ANGLE_RAD * np.maximum(along, 1e-6))
    if not ok.any():
        return None
    i = np.flatnonzero(ok)[np.argmin(along[ok])]
    v, u = divmod(int(pixel_index[i]), camera.width)
    return u, v


def parse_page_event(text: str) -> tuple[str, object]:
    """(kind, payload) of what the page script wrote: ("panel", text) a click on a map,
    ("hover", "panel:..." text) the mouse over one, ("wipe", fraction 0..1) a drag on the
    comparison; ("", None) for anything else (a hostile or garbled message is ignored)."""
    text = str(text)[:200].strip()
    if text.startswith("hover:"):
        rest = "panel:" + text[len("hover:"):]
        return ("hover", rest) if PANEL_CLICK.match(rest) else ("", None)
    if PANEL_CLICK.match(text):
        return "panel", text
    m = WIPE.match(text)
    if m is not None:
        return "wipe", min(1.0, max(0.0, float(m["x"])))
    return "", None


def parse_pixel_field(text: str, image_wh: tuple[int, int], display_wh: tuple[int, int],
                      ) -> tuple[int, int] | None:
    """The pixel (u, v) of the input named by the pixel field: "u, v" typed by the visitor,
    or a panel click "panel:LABEL@x,y/WxH" (x, y in the W x H panel image sent to the page,
    whose top display_wh[1] rows are the map). None when the text names no pixel (a click
    on a colour bar, outside the image, or unreadable text)."""
    w, h = image_wh
    m = PANEL_CLICK.match(text.strip())
    if m is not None:
        pw, ph = int(m["w"]), int(m["h"])
        x, y = float(m["x"]), float(m["y"])
        dw, dh = display_wh
        if pw <= 0 or ph <= 0:
            return None
        # the page sends coordinates in the image it was given (display size + colour bar)
        x_disp, y_disp = x * dw / pw, y * dw / pw
        if not (0 <= x_disp < dw and 0 <= y_disp < dh):
            return None
        return int(x_disp * w / dw), int(y_disp * h / dh)
    m = TYPED.match(text)
    if m is None:
        return None
    u, v = int(float(m["u"])), int(float(m["v"]))
    if 0 <= u < w and 0 <= v < h:
        return u, v
    return None


def crosshair(img: np.ndarray, u: float, v: float, image_wh: tuple[int, int]) -> np.ndarray:
    """A copy of display panel ``img`` with a cross-hair at input pixel (u, v)."""
    import cv2

    out = img.copy()
    scale = img.shape[1] / image_wh[0]   # panels keep the input's aspect: one scale
    x, y = int((u + 0.5) * scale), int((v + 0.5) * scale)
    for colour, t in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.line(out, (x - 9, y), (x - 3, y), colour, t)
        cv2.line(out, (x + 3, y), (x + 9, y), colour, t)
        cv2.line(out, (x, y - 9), (x, y - 3), colour, t)
        cv2.line(out, (x, y + 3), (x, y + 9), colour, t)
    return out


def pixel_table(result: FrameResult, u: int, v: int, shown: str) -> str:
    """Markdown: every method's disparity (px of the input) and depth (m) at (u, v)."""
    rows = ["| method | disparity (px) | depth (m) |", "|---|---:|---:|"]
    for m in result.methods:
        d = float(result.disparities[m][v, u])
        z = float(result.depth_m(m)[v, u])
        has = bool(result.valid[m][v, u])
        ztxt = "none" if np.isnan(z) else ("inf (sky)" if np.isinf(z) else f"{z:.2f}")
        dtxt = f"{d:.2f}" if has else "none"
        mark = " (shown)" if m == shown else ""
        rows.append(f"| {m}{mark} | {dtxt} | {ztxt} |")
    return "\n".join(rows)


def point_of_pixel(camera: Camera, u: int, v: int, depth_m: float) -> np.ndarray:
    """(3,) metres: the 3D point of pixel (u, v) at ``depth_m`` (as geometry.point_cloud)."""
    return np.array([(u - camera.cx) / camera.fx * depth_m,
                     (v - camera.cy) / camera.fy * depth_m, depth_m])


def segment(img: np.ndarray, a: tuple[int, int], b: tuple[int, int], image_wh: tuple[int, int],
            ) -> np.ndarray:
    """A copy of display panel ``img`` with the measured segment between input pixels a, b."""
    import cv2

    out = img.copy()
    scale = img.shape[1] / image_wh[0]
    pa, pb = [(int((u + 0.5) * scale), int((v + 0.5) * scale)) for u, v in (a, b)]
    for colour, t in (((0, 0, 0), 4), ((255, 220, 0), 2)):
        cv2.line(out, pa, pb, colour, t, cv2.LINE_AA)
    for p in (pa, pb):
        cv2.circle(out, p, 4, (255, 220, 0), -1, cv2.LINE_AA)
    return out
