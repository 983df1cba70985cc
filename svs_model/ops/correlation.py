"""DispNetC's 1D correlation (kernel 1, stride 1) as tiled batched matrix products.

out[b, k, i, j] = mean_c left(b, c, i, j) * right(b, c, i, j - d), d = d_min + k,
zero where column j - d falls outside the image.

For one image row, left(:, j) . right(:, j') for all column pairs is one matrix product
(a bmm over the rows, reading the (B, C, H, W) tensors in place through strides); the
correlation is a band of K diagonals of it. Columns are cut into tiles of T, so each
product is T x (T + K - 1) (clipped to the image) instead of W x W. Product column
v = j' - (t0 - d_max) for a tile starting at t0; diagonal k then sits at
u * (Wt + 1) + (K - 1 - k), so an ``as_strided`` view with positive strides reads the band
in reversed-k order and one flip puts it right. Backward scatters the gradient into the
same band of a zero product and runs the two transposed products; it saves only
``left`` and ``right``, and its transients are one tile's product, O(H T (T + K)).
"""

from __future__ import annotations

import math

import torch
from torch.autograd.function import once_differentiable

from svs_model.errors import SVSError


def _check_inputs(left: torch.Tensor, right: torch.Tensor, max_displacement: int) -> None:
    for name, tensor in (("left", left), ("right", right)):
        if not isinstance(tensor, torch.Tensor):
            raise SVSError(
                f"correlation1d: {name} must be a torch.Tensor, got {type(tensor).__name__}"
            )
        if tensor.dim() != 4:
            raise SVSError(
                f"correlation1d: {name} must be (B, C, H, W), got shape {tuple(tensor.shape)}"
            )
        if not tensor.is_floating_point():
            raise SVSError(f"correlation1d: {name} must be floating point, got {tensor.dtype}")
    if left.shape != right.shape:
        raise SVSError(
            f"correlation1d: left {tuple(left.shape)} and right {tuple(right.shape)} "
            "must have the same shape"
        )
    if left.dtype != right.dtype or left.device != right.device:
        raise SVSError(
            f"correlation1d: left ({left.dtype}, {left.device}) and right ({right.dtype}, "
            f"{right.device}) must share dtype and device"
        )
    if isinstance(max_displacement, bool) or not isinstance(max_displacement, int):
        raise SVSError(f"correlation1d: max_displacement must be an int, got {max_displacement!r}")
    if max_displacement < 0:
        raise SVSError(f"correlation1d: max_displacement must be >= 0, got {max_displacement}")


def default_tile(width: int, num_disp: int) -> int:
    """Tile width T: about max(K, 32) columns, equal tiles, one tile for narrow rows."""
    num_tiles = max(1, round(width / max(num_disp, 32)))
    return math.ceil(width / num_tiles)


class _Tile:
    """Column bookkeeping for one tile: output columns [start, stop), and the clipped
    right columns [lo, hi) it reads, found at product columns [lo - origin, hi - origin)."""

    def __init__(self, start: int, stop: int, width: int, d_min: int, d_max: int) -> None:
        self.start, self.stop = start, stop
        self.cols = stop - start
        self.window = self.cols + d_max - d_min  # Wt = T + K - 1
        self.origin = start - d_max  # right column of product column 0
        self.lo, self.hi = max(0, self.origin), min(width, self.origin + self.window)
        self.clipped = self.lo != self.origin or self.hi != self.origin + self.window

    def product_cols(self, product: torch.Tensor) -> torch.Tensor:
        return product[..., self.lo - self.origin : self.hi - self.origin]

    def band(self, product: torch.Tensor, num_disp: int) -> torch.Tensor:
        """(H, T, Wt) contiguous -> (K, H, T) view, channel order reversed (d_max first)."""
        return product.as_strided(
            (num_disp, product.shape[0], self.cols),
            (1, self.cols * self.window, self.window + 1),
            product.storage_offset(),
        )


def _tiles(width: int, tile: int, d_min: int, d_max: int) -> list[_Tile]:
    return [
        _Tile(start, min(start + tile, width), width, d_min, d_max)
        for start in range(0, width, tile)
    ]


class _Buffers:
    """One zeroed product buffer per tile geometry, reused across tiles and batch items.

    Fresh large allocations cost page faults on first touch (~0.3 ms per MB here), so
    tiles of the same shape and clipping share a buffer: the regions a tile leaves at zero
    are the same for all of them.
    """

    def __init__(self, like: torch.Tensor, always_zero: bool) -> None:
        self.like = like
        self.always_zero = always_zero  # backward: off-band entries must read zero
        self.cache: dict[tuple[int, int, int], torch.Tensor] = {}

    def get(self, height: int, t: _Tile) -> torch.Tensor:
        key = (t.cols, t.lo - t.origin, t.hi - t.origin)
        if key not in self.cache:
            alloc = self.like.new_zeros if t.clipped or self.always_zero else self.like.new_empty
            self.cache[key] = alloc(height, t.cols, t.window)
        return self.cache[key]


class _Correlation1d(torch.autograd.Function):
    @staticmethod
    def forward(ctx, left, right, d_min: int, d_max: int, tile: int):
        ctx.save_for_backward(left, right)
        ctx.geometry = (d_min, d_max, tile)
        batch, chans, height, width = left.shape
        num_disp = d_max - d_min + 1
        reverse = torch.arange(num_disp - 1, -1, -1, device=left.device)
        out = left.new_empty(batch, num_disp, height, width)
        buffers = _Buffers(left, always_zero=False)
        for b in range(batch):
            left_rows = left[b].transpose(0, 1)  # (H, C, W) strided view, no copy
            right_rows = right[b].transpose(0, 1)
            for t in _tiles(width, tile, d_min, d_max):
                product = buffers.get(height, t)
                lhs = left_rows[:, :, t.start : t.stop].transpose(1, 2)  # (H, T, C)
                rhs = right_rows[:, :, t.lo : t.hi]  # (H, C, hi - lo)
                # beta=0 overwrites in place (bmm(out=) into a column slice would copy)
                t.product_cols(product).baddbmm_(lhs, rhs, beta=0.0, alpha=1.0 / chans)
                band = t.band(product, num_disp)
                torch.index_select(band, 0, reverse, out=out[b, :, :, t.start : t.stop])
        return out

    @staticmethod
    @once_differentiable  # hand-written, in-place backward: no double backward
    def backward(ctx, grad_out):
        left, right = ctx.saved_tensors
        d_min, d_max, tile = ctx.geometry
        batch, chans, height, width = left.shape
        num_disp = d_max - d_min + 1
        reverse = torch.arange(num_disp - 1, -1, -1, device=left.device)
        tiles = _tiles(width, tile, d_min, d_max)
        need_left, need_right = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        grad_left = grad_right = None
        if need_left:
            grad_left = left.new_empty(left.shape)
        if need_right:
            # one tile covers every right column; several overlap and accumulate
            grad_right = (
                right.new_empty(right.shape) if len(tiles) == 1 else right.new_zeros(right.shape)
            )
        buffers = _Buffers(grad_out, always_zero=True)
        for b in range(batch):
            left_rows = left[b].transpose(0, 1)
            right_rows = right[b].transpose(0, 1)
            for t in tiles:
                # off-band entries stay zero; the band is overwritten for every tile
                grad_product = buffers.get(height, t)
                band = t.band(grad_product, num_disp)
                torch.index_select(grad_out[b, :, :, t.start : t.stop], 0, reverse, out=band)
                grad_view = t.product_cols(grad_product)  # (H, T, hi - lo)
                if need_left:
                    target = grad_left[b].transpose(0, 1)[:, :, t.start : t.stop]
                    target.baddbmm_(
                        right_rows[:, :, t.lo : t.hi],
                        grad_view.transpose(1, 2),
                        beta=0.0,
                        alpha=1.0 / chans,
                    )
                if need_right:
                    target = grad_right[b].transpose(0, 1)[:, :, t.lo : t.hi]
                    target.baddbmm_(
                        left_rows[:, :, t.start : t.stop],
                        grad_view,
                        beta=0.0 if len(tiles) == 1 else 1.0,
                        alpha=1.0 / chans,
                    )
        return grad_left, grad_right, None, None, None


def correlation1d(
    left: torch.Tensor,
    right: torch.Tensor,
    max_displacement: int = 40,
    symmetric: bool = True,
    tile: int | None = None,
) -> torch.Tensor:
    """1D (horizontal) correlation of two feature maps, normalised by the channel count.

    Args:
        left, right: (B, C, H, W) feature maps of the left and right views.
        max_displacement: largest |d| in columns.
        symmetric: displacements -max..+max (K = 2 max + 1, the authors') or 0..max
            (K = max + 1).
        tile: columns per matrix-product tile (performance only; default ~K).

    Returns:
        (B, K, H, W); channel k is displacement d = d_min + k and holds
        mean_c left(c, i, j) * right(c, i, j - d), zero where j - d is outside [0, W).
    """
    _check_inputs(left, right, max_displacement)
    d_min = -max_displacement if symmetric else 0
    num_disp = max_displacement - d_min + 1
    if torch.onnx.is_in_onnx_export():  # (before the tiling: traced sizes are tensors)
        return correlation1d_export_form(left, right, max_displacement, symmetric)
    width = left.shape[-1]
    if tile is None:
        tile = default_tile(width, num_disp)
    elif not isinstance(tile, int) or tile < 1:
        raise SVSError(f"correlation1d: tile must be a positive int, got {tile!r}")
    return _Correlation1d.apply(left, right, d_min, max_displacement, min(tile, width))


def correlation1d_export_form(
    left: torch.Tensor, right: torch.Tensor, max_displacement: int = 40, symmetric: bool = True
) -> torch.Tensor:
    """The same correlation from standard operators only (Transpose, MatMul, Gather, Mul),
    what ``correlation1d`` runs while ``torch.onnx.export`` traces it.

    Shapes as ``correlation1d``: (B, C, H, W) twice -> (B, K, H, W). Per image row one
    W x W product of all column pairs (a batched MatMul over B x H rows), then the band of
    K diagonals gathered by constant indices and zeroed where j - d leaves the image. K
    shifted products would be cheaper in arithmetic but are ~3K small memory-bound
    operators: 3x (tiny) to 12x (paper) slower in ONNX Runtime. Forward only.
    """
    batch, chans, height, width = left.shape
    # the spatial size is fixed per exported file: Python ints make the indices constants
    chans, width = int(chans), int(width)
    d_min = -max_displacement if symmetric else 0
    disps = torch.arange(d_min, max_displacement + 1, device=left.device)
    cols = torch.arange(width, device=left.device)
    src = cols[:, None] - disps[None, :]  # (W, K): right column j - d
    valid = ((src >= 0) & (src < width)).to(left.dtype)
    flat = (cols[:, None] * width + src.clamp(0, width - 1)).reshape(-1)
    products = torch.matmul(left.permute(0, 2, 3, 1), right.permute(0, 2, 1, 3)) * (1.0 / chans)
    band = products.reshape(batch, height, width * width).index_select(2, flat)
    band = band.reshape(batch, height, width, -1) * valid  # (B, H, W, K)
    return band.permute(0, 3, 1, 2)
