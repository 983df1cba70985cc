"""Training signals that need no ground truth (monodepth / Depth Hints style).

- ``warp_right_to_left``: the left view rebuilt from the right one through a left
  disparity (pixels): left(x, y) ~ right(x - d, y).
- ``photometric_error``: 0.85 x (1 - SSIM) / 2 + 0.15 x L1 per pixel (Godard et al. 2017).
- ``smoothness_loss``: edge-aware first-order smoothness of the mean-normalised disparity.
- ``lr_consistency_loss``: |d_left - d_right warped to the left|.
- ``depth_hints_mask``: keep a proxy label only where it rebuilds the left view better
  than the network's own disparity (Watson et al. 2019).

All images are (B, 3, H, W) in [0, 1]; all disparities (B, 1, H, W) in pixels of that image.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

SSIM_WEIGHT = 0.85


def warp_right_to_left(right: torch.Tensor, disparity_px: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample ``right`` at (x - d, y) with bilinear interpolation.

    Returns the warped image (B, C, H, W) and a (B, 1, H, W) mask of pixels whose source
    lies inside the right image.
    """
    b, _, h, w = right.shape
    xs = torch.arange(w, dtype=right.dtype, device=right.device).view(1, 1, w).expand(b, h, w)
    ys = torch.arange(h, dtype=right.dtype, device=right.device).view(1, h, 1).expand(b, h, w)
    x_src = xs - disparity_px[:, 0].to(right.dtype)
    # align_corners=True: -1 and 1 are the centres of the first and last pixel.
    grid = torch.stack((2 * x_src / max(w - 1, 1) - 1, 2 * ys / max(h - 1, 1) - 1), dim=-1)
    warped = F.grid_sample(right, grid, mode="bilinear", padding_mode="border", align_corners=True)
    inside = ((x_src >= 0) & (x_src <= w - 1)).unsqueeze(1)
    return warped, inside


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM on 3x3 windows (reflection padded), (B, C, H, W) -> (B, C, H, W)."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x ** 2
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y ** 2
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)
    den = (mu_x ** 2 + mu_y ** 2 + c1) * (sigma_x + sigma_y + c2)
    return num / den


def photometric_error(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, 1, H, W): 0.85 (1 - SSIM) / 2 + 0.15 |pred - target|, averaged over channels."""
    dssim = ((1 - ssim(pred, target)) / 2).clamp(0, 1).mean(1, keepdim=True)
    l1 = (pred - target).abs().mean(1, keepdim=True)
    return SSIM_WEIGHT * dssim + (1 - SSIM_WEIGHT) * l1


def reconstruction_loss(left: torch.Tensor, right: torch.Tensor, disparity_px: torch.Tensor) -> torch.Tensor:
    """Mean photometric error of the left view rebuilt from the right (scalar), over the
    pixels whose source lies inside the right view."""
    warped, inside = warp_right_to_left(right, disparity_px)
    err = photometric_error(warped, left)
    mask = inside.to(err.dtype)
    return (err * mask).sum() / mask.sum().clamp(min=1)


def smoothness_loss(disparity_px: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness: |d/dx d*| exp(-|d/dx I|) + the same in y, d* = d / mean(d)."""
    d = disparity_px / disparity_px.mean(dim=(2, 3), keepdim=True).clamp(min=1e-3)
    dx, dy = (d[..., :, 1:] - d[..., :, :-1]).abs(), (d[..., 1:, :] - d[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def lr_consistency_loss(disp_left_px: torch.Tensor, disp_right_px: torch.Tensor) -> torch.Tensor:
    """Mean |d_L(x) - d_R(x - d_L(x))| over pixels that land inside the right view."""
    warped, inside = warp_right_to_left(disp_right_px, disp_left_px)
    mask = inside.to(disp_left_px.dtype)
    return ((disp_left_px - warped).abs() * mask).sum() / mask.sum().clamp(min=1)


def depth_hints_mask(left: torch.Tensor, right: torch.Tensor, pred_px: torch.Tensor,
                     proxy_px: torch.Tensor, proxy_valid: torch.Tensor) -> torch.Tensor:
    """(B, 1, H, W) bool: proxy pixels whose reprojection error is below the prediction's
    (Depth Hints); computed without gradient."""
    with torch.no_grad():
        err_pred = photometric_error(warp_right_to_left(right, pred_px.detach())[0], left)
        err_proxy = photometric_error(warp_right_to_left(right, proxy_px)[0], left)
        return proxy_valid.bool() & (err_proxy < err_pred)
