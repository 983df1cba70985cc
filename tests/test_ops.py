"""The custom ops against plain references: values, gradients, borders, memory, errors."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

from svs_model.errors import SVSError
from svs_model.ops import correlation1d, primitive_disparity, selection
from svs_model.ops import reference as ref

BENCH_TIMING = Path(__file__).resolve().parents[1] / "benchmarks" / "_timing.py"


def _grads(fn, inputs, grad_out):
    out = fn(*inputs)
    return out, torch.autograd.grad(out, inputs, grad_out)


def _leaf(*shape, dtype=torch.float64, seed=0, positive=False):
    gen = torch.Generator().manual_seed(seed)
    x = (
        torch.rand(*shape, generator=gen, dtype=dtype)
        if positive
        else torch.randn(*shape, generator=gen, dtype=dtype)
    )
    return x.requires_grad_()


def _saved_tensors(fn, *inputs):
    """Every tensor autograd packs for the backward pass of fn(*inputs)."""
    saved = []

    def pack(tensor):
        saved.append(tensor)
        return tensor

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        fn(*inputs)
    return saved


# ---------------------------------------------------------------- selection


@pytest.mark.parametrize("padding", ["zeros", "border"])
@pytest.mark.parametrize("num_disp,width", [(4, 6), (8, 5), (1, 3)])
def test_selection_gradcheck(padding, num_disp, width):
    prob = _leaf(2, num_disp, 3, width, positive=True, seed=1)
    image = _leaf(2, 3, 3, width, seed=2)
    assert torch.autograd.gradcheck(lambda p, i: selection(p, i, padding), (prob, image))


@pytest.mark.parametrize("padding", ["zeros", "border"])
def test_selection_matches_loop_and_einsum(padding):
    prob = (
        torch.softmax(_leaf(2, 9, 5, 17, dtype=torch.float32, seed=3), 1).detach().requires_grad_()
    )
    image = _leaf(2, 3, 5, 17, dtype=torch.float32, seed=4)
    grad_out = torch.randn(2, 3, 5, 17, generator=torch.Generator().manual_seed(5))
    out, grads = _grads(lambda p, i: selection(p, i, padding), (prob, image), grad_out)
    for reference in (ref.selection_loop, ref.selection_einsum):
        out_ref, grads_ref = _grads(
            lambda p, i, f=reference: f(p, i, padding), (prob, image), grad_out
        )
        torch.testing.assert_close(out, out_ref)
        for g, g_ref in zip(grads, grads_ref, strict=True):
            torch.testing.assert_close(g, g_ref)


def test_selection_one_hot_is_a_shift_with_the_chosen_padding():
    width, shift = 6, 2
    image = torch.arange(2 * width, dtype=torch.float64).view(1, 2, 1, width) + 1.0
    prob = torch.zeros(1, 4, 1, width, dtype=torch.float64)
    prob[:, shift] = 1.0
    zeros = selection(prob, image, "zeros")
    border = selection(prob, image, "border")
    assert torch.equal(zeros[..., : width - shift], image[..., shift:])
    assert torch.equal(
        zeros[..., width - shift :], torch.zeros(1, 2, 1, shift, dtype=torch.float64)
    )
    assert torch.equal(border[..., : width - shift], image[..., shift:])
    assert torch.equal(border[..., width - shift :], image[..., -1:].expand(1, 2, 1, shift))


def test_selection_border_gradient_lands_on_last_column():
    image = torch.ones(1, 1, 1, 4, dtype=torch.float64, requires_grad=True)
    prob = torch.zeros(1, 3, 1, 4, dtype=torch.float64)
    prob[:, 2] = 1.0  # every pixel reads column j + 2; columns 2, 3 read past the edge
    selection(prob, image, "border").sum().backward()
    assert image.grad.flatten().tolist() == [0.0, 0.0, 1.0, 3.0]
    image.grad = None
    selection(prob, image, "zeros").sum().backward()
    assert image.grad.flatten().tolist() == [0.0, 0.0, 1.0, 1.0]


def test_selection_accepts_non_contiguous_inputs():
    prob = torch.softmax(torch.randn(1, 5, 7, 4), 1).transpose(2, 3)  # (1, 5, 4, 7) strided
    image = torch.randn(1, 7, 4, 3).permute(0, 3, 2, 1)  # (1, 3, 4, 7) strided
    torch.testing.assert_close(selection(prob, image), ref.selection_loop(prob, image))


def test_selection_saves_only_its_inputs():
    prob = _leaf(1, 6, 4, 9, dtype=torch.float32, positive=True)
    image = _leaf(1, 3, 4, 9, dtype=torch.float32)
    saved = _saved_tensors(selection, prob, image)
    assert [tuple(t.shape) for t in saved] == [tuple(prob.shape), tuple(image.shape)]
    assert saved[0].data_ptr() == prob.data_ptr() and saved[1].data_ptr() == image.data_ptr()
    # the einsum reference, for contrast, keeps the (B, C, D, H, W) stack
    stack_numel = 3 * 6 * 4 * 9
    assert any(t.numel() >= stack_numel for t in _saved_tensors(ref.selection_einsum, prob, image))


def test_selection_peak_memory_is_about_one_probability_volume():
    spec = importlib.util.spec_from_file_location("bench_timing", BENCH_TIMING)
    timing = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = timing  # dataclasses look their module up there
    spec.loader.exec_module(timing)
    prob = torch.softmax(torch.randn(1, 32, 48, 96), 1).requires_grad_()
    image = torch.randn(1, 3, 48, 96, requires_grad=True)

    def forward_backward(fn):
        fn(prob, image).sum().backward()
        prob.grad = image.grad = None

    prob_bytes = prob.numel() * prob.element_size()
    ours = timing.peak_memory_bytes(lambda: forward_backward(selection))
    einsum = timing.peak_memory_bytes(lambda: forward_backward(ref.selection_einsum))
    assert ours <= 2 * prob_bytes  # grad_prob itself is one volume
    assert einsum >= 3 * prob_bytes  # the measurement does see the stack


def test_primitive_disparity_is_the_expectation():
    prob = torch.softmax(torch.randn(2, 7, 3, 5, dtype=torch.float64), 1)
    expected = sum(d * prob[:, d : d + 1] for d in range(7))
    torch.testing.assert_close(primitive_disparity(prob), expected)
    one_hot = torch.zeros(1, 7, 1, 1)
    one_hot[:, 4] = 1.0
    assert primitive_disparity(one_hot).item() == 4.0


@pytest.mark.parametrize(
    "prob,image,padding,match",
    [
        (torch.rand(1, 4, 3, 5), torch.rand(1, 3, 3, 6), "zeros", "must share B, H and W"),
        (torch.rand(2, 4, 3, 5), torch.rand(1, 3, 3, 5), "zeros", "must share B, H and W"),
        (torch.rand(1, 4, 3, 5), torch.rand(3, 3, 5), "zeros", "image must be 4-D"),
        (
            torch.ones(1, 4, 3, 5, dtype=torch.int64),
            torch.rand(1, 3, 3, 5),
            "zeros",
            "prob must be a floating-point",
        ),
        (torch.rand(1, 4, 3, 5), torch.rand(1, 3, 3, 5), "reflect", "padding must be one of"),
        (
            torch.rand(1, 4, 3, 5),
            torch.rand(1, 3, 3, 5, dtype=torch.float64),
            "zeros",
            "share dtype",
        ),
        (torch.rand(1, 0, 3, 5), torch.rand(1, 3, 3, 5), "zeros", "D >= 1"),
    ],
)
def test_selection_bad_inputs(prob, image, padding, match):
    with pytest.raises(SVSError, match=match):
        selection(prob, image, padding)


def test_primitive_disparity_bad_input():
    with pytest.raises(SVSError, match="primitive_disparity"):
        primitive_disparity(torch.ones(2, 3, dtype=torch.int32))


# ---------------------------------------------------------------- correlation


@pytest.mark.parametrize("symmetric", [True, False])
@pytest.mark.parametrize("tile", [None, 2, 3])
def test_correlation_gradcheck(symmetric, tile):
    left, right = _leaf(2, 3, 2, 7, seed=6), _leaf(2, 3, 2, 7, seed=7)
    assert torch.autograd.gradcheck(
        lambda a, b: correlation1d(a, b, 3, symmetric, tile=tile), (left, right)
    )


@pytest.mark.parametrize("symmetric", [True, False])
@pytest.mark.parametrize(
    "max_disp,width,tile", [(6, 20, None), (6, 20, 7), (3, 23, 5), (9, 4, None), (0, 5, 2)]
)
def test_correlation_matches_references(symmetric, max_disp, width, tile):
    left = _leaf(2, 8, 3, width, dtype=torch.float32, seed=8)
    right = _leaf(2, 8, 3, width, dtype=torch.float32, seed=9)
    num_disp = 2 * max_disp + 1 if symmetric else max_disp + 1
    grad_out = torch.randn(2, num_disp, 3, width, generator=torch.Generator().manual_seed(10))
    out, grads = _grads(
        lambda a, b: correlation1d(a, b, max_disp, symmetric, tile=tile), (left, right), grad_out
    )
    assert out.shape == (2, num_disp, 3, width)
    for reference in (ref.correlation_loop, ref.correlation_unfold, ref.correlation_bmm_plain):
        out_ref, grads_ref = _grads(
            lambda a, b, f=reference: f(a, b, max_disp, symmetric), (left, right), grad_out
        )
        torch.testing.assert_close(out, out_ref)
        for g, g_ref in zip(grads, grads_ref, strict=True):
            torch.testing.assert_close(g, g_ref)


@pytest.mark.parametrize("symmetric", [True, False])
def test_correlation_is_zero_exactly_where_the_shift_leaves_the_image(symmetric):
    width, max_disp = 9, 4
    ones = torch.ones(1, 5, 2, width)
    out = correlation1d(ones, 2 * ones, max_disp, symmetric, tile=4)
    d_min = -max_disp if symmetric else 0
    for k in range(out.shape[1]):
        d = d_min + k
        for j in range(width):
            expected = 2.0 if 0 <= j - d < width else 0.0
            assert out[0, k, :, j].tolist() == [expected, expected], (d, j)


def test_correlation_channel_k_is_displacement_d_min_plus_k():
    # right = left shifted right by 3 columns: right(j) = left(j - 3), so the match of
    # left column j sits at right column j + 3, i.e. j - d with d = -3
    left = torch.randn(1, 16, 2, 30, generator=torch.Generator().manual_seed(11))
    right = torch.zeros_like(left)
    right[..., 3:] = left[..., :-3]
    out = correlation1d(left, right, 5, symmetric=True)
    best = out[..., 5:25].argmax(dim=1)
    assert torch.all(best == 5 - 3)  # channel k = d - d_min = -3 + 5


def test_correlation_accepts_non_contiguous_inputs():
    left = torch.randn(1, 6, 10, 4).permute(0, 3, 1, 2)  # (1, 4, 6, 10) strided
    right = torch.randn(1, 4, 10, 6).transpose(2, 3)
    torch.testing.assert_close(correlation1d(left, right, 3), ref.correlation_loop(left, right, 3))


def test_correlation_saves_only_its_inputs():
    left, right = (
        _leaf(1, 4, 3, 12, dtype=torch.float32),
        _leaf(1, 4, 3, 12, dtype=torch.float32, seed=1),
    )
    saved = _saved_tensors(lambda a, b: correlation1d(a, b, 4), left, right)
    assert [t.data_ptr() for t in saved] == [left.data_ptr(), right.data_ptr()]


@pytest.mark.parametrize(
    "left,right,max_disp,match",
    [
        (torch.rand(1, 3, 4, 5), torch.rand(1, 3, 4, 6), 2, "must have the same shape"),
        (torch.rand(3, 4, 5), torch.rand(3, 4, 5), 2, "must be \\(B, C, H, W\\)"),
        (torch.ones(1, 3, 4, 5, dtype=torch.int32), torch.rand(1, 3, 4, 5), 2, "floating point"),
        (torch.rand(1, 3, 4, 5), torch.rand(1, 3, 4, 5), -1, "max_displacement must be >= 0"),
        (torch.rand(1, 3, 4, 5), torch.rand(1, 3, 4, 5), 2.5, "max_displacement must be an int"),
        (torch.rand(1, 3, 4, 5), torch.rand(1, 3, 4, 5).double(), 2, "share dtype"),
    ],
)
def test_correlation_bad_inputs(left, right, max_disp, match):
    with pytest.raises(SVSError, match=match):
        correlation1d(left, right, max_disp)
