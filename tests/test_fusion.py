"""Tests of the fractal process (FP), FCF and stacking fusion against direct evaluations."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
import torch.nn.functional as F  # noqa: E402

from graspsel.models.fusion import (  # noqa: E402
    FractalCrossFusion,
    FractalProcess,
    StackingFusion,
    gaussian_box_filters,
    slope_weights,
)

SIZES = range(1, 7)
LOG_R = np.log2(np.arange(1, 7, dtype=np.float64))


def reference_kernel(r: int) -> np.ndarray:
    """The r x r normalised Gaussian (sigma r/2) times r², built independently in numpy."""
    t = np.arange(r, dtype=np.float64) - (r - 1) / 2.0
    g = np.exp(-(t**2) / (2.0 * (r / 2.0) ** 2))
    k = np.outer(g, g)
    return k / k.sum() * r * r


def reference_slope(x: np.ndarray) -> np.ndarray:
    """Paper eq. 1-3 evaluated directly: six separate "same" box filterings, then a
    per-pixel least-squares line fit of log2(ReLU(mass) + 1) against log2 r.

    Args:
        x: (B, C, H, W) float64.
    """
    b, c, h, w = x.shape
    flat = torch.from_numpy(x).reshape(b * c, 1, h, w)
    logs = []
    for r in SIZES:
        # "same" padding; even sizes pad one more pixel on the right and bottom.
        before, after = (r - 1) // 2, r // 2
        padded = F.pad(flat, (before, after, before, after))
        kernel = torch.from_numpy(reference_kernel(r))[None, None]
        mass = F.conv2d(padded, kernel).numpy().reshape(-1)
        logs.append(np.log2(np.maximum(mass, 0.0) + 1.0))
    design = np.stack([LOG_R, np.ones(6)], axis=1)  # X_r = slope * log2 r + intercept
    solution, *_ = np.linalg.lstsq(design, np.stack(logs), rcond=None)
    return solution[0].reshape(b, c, h, w)


def test_fusion_box_filters_are_scaled_gaussians_in_same_position():
    bank = gaussian_box_filters().double().numpy()
    assert bank.shape == (6, 1, 7, 7)
    for r in SIZES:
        kernel = bank[r - 1, 0]
        assert kernel.sum() == pytest.approx(r * r, rel=1e-6)
        # Output pixel sits at index 3 of the window; "same" puts (r-1)//2 before it.
        start = 3 - (r - 1) // 2
        np.testing.assert_allclose(
            kernel[start : start + r, start : start + r], reference_kernel(r), rtol=1e-6
        )
        outside = kernel.copy()
        outside[start : start + r, start : start + r] = 0.0
        assert not outside.any()


def test_fusion_slope_weights_give_the_least_squares_slope():
    w = slope_weights().numpy()
    centred = LOG_R - LOG_R.mean()
    assert (centred**2).sum() == pytest.approx(4.5697, abs=1e-4)
    assert w.sum() == pytest.approx(0.0, abs=1e-12)
    assert (w * LOG_R).sum() == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("shift", [0.0, -0.5])
def test_fusion_fp_slope_matches_direct_least_squares(shift):
    # shift < 0 puts negative values in, so the ReLU inside eq. 1 matters at some pixels.
    rng = np.random.default_rng(3)
    x = (rng.random((2, 3, 17, 23)) + shift) * rng.choice([1.0, 10.0, 200.0], size=(2, 3, 1, 1))
    fp = FractalProcess(3)
    got = fp.slope(torch.from_numpy(x).float()).double().numpy()
    expected = reference_slope(x)
    assert np.isfinite(expected).all()
    assert expected.std() > 0.05  # the reference is not trivially flat
    np.testing.assert_allclose(got, expected, atol=2e-4, rtol=1e-4)


@pytest.mark.parametrize("c", [0.5, 3.0, 255.0])
def test_fusion_constant_input_gives_the_analytic_slope(c):
    # Inside the image every box of a constant c holds mass c r², so
    # X_r = log2(c r² + 1) = log2 c + 2 log2 r + log2(1 + 1/(c r²)); the slope weights w_r
    # sum to 0 and give sum(w_r log2 r) = 1, so the slope is 2 + sum_r w_r log2(1 + 1/(c r²)):
    # a plane has dimension 2, less a correction that vanishes as c grows.
    w = slope_weights().numpy()
    r = np.arange(1, 7, dtype=np.float64)
    analytic = 2.0 + float((w * np.log2(1.0 + 1.0 / (c * r * r))).sum())
    x = torch.full((1, 3, 16, 16), c)
    slope = FractalProcess(3).slope(x).numpy()
    # The largest box reaches 3 pixels past the output pixel: the interior starts 3 in.
    np.testing.assert_allclose(slope[..., 3:-3, 3:-3], analytic, atol=1e-5)
    assert analytic < 2.0


def test_fusion_constant_input_slope_limits():
    fp = FractalProcess(3)
    assert fp.slope(torch.zeros(1, 3, 9, 9)).abs().max().item() == 0.0
    huge = fp.slope(torch.full((1, 3, 9, 9), 1e6))[..., 3:-3, 3:-3]
    torch.testing.assert_close(huge, torch.full_like(huge, 2.0), atol=1e-5, rtol=0)


def test_fusion_fp_forward_is_rescale_then_slope_then_batchnorm():
    torch.manual_seed(0)
    fp = FractalProcess(3)
    fp.bn.running_mean.uniform_(-1.0, 1.0)
    fp.bn.running_var.uniform_(0.5, 2.0)
    fp.eval()
    x = torch.randn(2, 3, 11, 13) * 5.0 + 2.0
    scaled = fp.rescale(x)
    assert torch.allclose(scaled.amin(dim=(2, 3)), torch.zeros(2, 3))
    assert torch.allclose(scaled.amax(dim=(2, 3)), torch.full((2, 3), 255.0))
    torch.testing.assert_close(fp(x), fp.bn(fp.slope(scaled)))


def test_fusion_fp_is_per_sample_and_affine_invariant():
    torch.manual_seed(1)
    fp = FractalProcess(3).eval()
    x = torch.randn(3, 3, 12, 10)
    together = fp(x)
    alone = torch.cat([fp(x[i : i + 1]) for i in range(3)])
    torch.testing.assert_close(together, alone)
    # A positive gain and an offset per sample and channel are undone by the rescaling.
    gain = torch.rand(3, 3, 1, 1) * 10.0 + 0.1
    torch.testing.assert_close(fp(gain * x - 4.0), together, atol=2e-4, rtol=1e-4)


def test_fusion_fp_constant_map_becomes_zero_not_nan():
    fp = FractalProcess(3).eval()
    out = fp(torch.full((2, 3, 8, 8), 7.0))
    # rescaled to 0 -> slope 0 -> BatchNorm with fresh statistics -> 0
    assert torch.equal(out, torch.zeros_like(out))


def test_fusion_fcf_shapes_and_gradients():
    torch.manual_seed(0)
    fcf = FractalCrossFusion(8)
    rgb = torch.randn(2, 8, 9, 7, requires_grad=True)
    depth = torch.randn(2, 8, 9, 7, requires_grad=True)
    out = fcf(rgb, depth)
    assert out.shape == (2, 8, 9, 7)
    out.square().mean().backward()
    for name, p in fcf.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    # Gradient reaches the fractal path's projections and the channel-weight MLP.
    assert fcf.project_rgb[0].weight.grad.abs().sum() > 0
    assert fcf.project_depth[0].weight.grad.abs().sum() > 0
    assert fcf.channel_mlp[0].weight.grad.abs().sum() > 0
    assert torch.isfinite(rgb.grad).all() and torch.isfinite(depth.grad).all()


def test_fusion_fcf_reduces_to_stacking_without_fractal_channels_and_weights():
    # FCF is a strict superset of stacking: with the fractal channels' weights zeroed and
    # every channel weight at 1, it must compute exactly the stacking fusion.
    torch.manual_seed(2)
    c = 6
    fcf = FractalCrossFusion(c).eval()
    stack = StackingFusion(c).eval()
    with torch.no_grad():
        fcf.channel_mlp[-1].weight.zero_()
        fcf.channel_mlp[-1].bias.fill_(60.0)  # sigmoid(60) == 1 in float32
        fcf.fuse[0].weight[:, 2 * c :] = 0.0
        stack.fuse[0].weight.copy_(fcf.fuse[0].weight[:, : 2 * c])
        for bn_f, bn_s in ((fcf.fuse[1], stack.fuse[1]),):
            bn_f.running_mean.uniform_(-1, 1)
            bn_s.running_mean.copy_(bn_f.running_mean)
    rgb, depth = torch.randn(2, c, 5, 8), torch.randn(2, c, 5, 8)
    torch.testing.assert_close(fcf(rgb, depth), stack(rgb, depth))
    with torch.no_grad():
        fcf.fuse[0].weight[:, 2 * c :] = 1.0
    assert not torch.allclose(fcf(rgb, depth), stack(rgb, depth))


def test_fusion_stacking_shape():
    out = StackingFusion(4)(torch.randn(2, 4, 3, 5), torch.randn(2, 4, 3, 5))
    assert out.shape == (2, 4, 3, 5)
    assert math.isfinite(out.sum().item())


def test_fusion_fp_nearly_flat_maps_are_not_stretched_to_full_range():
    # A map spanning far less than eps would otherwise turn rounding noise into texture.
    torch.manual_seed(3)
    fp = FractalProcess(3)
    x = (3.0 + 1e-5 * torch.randn(1, 3, 10, 10)).requires_grad_()
    scaled = fp.rescale(x)
    span = (x.amax(dim=(2, 3)) - x.amin(dim=(2, 3))).detach()
    torch.testing.assert_close(scaled.detach().amax(dim=(2, 3)), span / fp.eps * 255.0)
    # Away from the extreme pixels d(rescaled)/dx is 255 / max(span, eps): the gain is capped.
    scaled.sum().backward()
    assert x.grad.abs().median().item() == pytest.approx(255.0 / fp.eps, rel=1e-4)
