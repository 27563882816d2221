"""The augmenter networks: they generate augmentation parameters (colour scale/shift, affine
matrices) from the image and Gaussian noise; applying them is left to ``functional``."""

from __future__ import annotations

import torch
from torch import Tensor, nn


def _mlp(dims: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(a, b), nn.LeakyReLU(0.2)]
    return nn.Sequential(*layers)


class ColorAugmenter(nn.Module):
    """c_φ: a per-pixel MLP (1x1 convolutions) on the RGB values plus a global MLP on Gaussian
    noise, added as logits and squashed into a per-pixel, per-channel scale in
    ``1 ± strength/2`` and shift in ``±0.5``; optionally a global depth scale and shift.

    The last layers are zero-initialised, so at the start scale = 1 and shift = 0 exactly.

    Args:
        noise_dim: length of the noise vector.
        hidden: width of the per-pixel MLP.
        noise_hidden: width of the global MLP.
        strength: range of the colour scale, ``1 + strength·(σ − 0.5)``.
        depth_scale: range of the depth scale, ``1 + 2·depth_scale·(σ − 0.5)``; 0 turns the
            depth part off.
        depth_shift: range of the depth shift, ``2·depth_shift·(σ − 0.5)`` (depth units).
    """

    def __init__(self, *, noise_dim: int = 64, hidden: int = 32, noise_hidden: int = 128,
                 strength: float = 1.0, depth_scale: float = 0.0,
                 depth_shift: float = 0.0) -> None:
        super().__init__()
        self.noise_dim = noise_dim
        self.strength = strength
        self.depth_scale = depth_scale
        self.depth_shift = depth_shift
        self.pixel = nn.Sequential(
            nn.Conv2d(3, hidden, 1), nn.LeakyReLU(0.2),
            nn.Conv2d(hidden, hidden, 1), nn.LeakyReLU(0.2),
        )
        self.pixel_out = nn.Conv2d(hidden, 6, 1)
        self.noise = _mlp([noise_dim, noise_hidden, noise_hidden])
        self.noise_out = nn.Linear(noise_hidden, 6)
        self.depth_out = nn.Linear(noise_hidden, 2) if self.has_depth else None
        for layer in (self.pixel_out, self.noise_out, self.depth_out):
            if layer is not None:
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)

    @property
    def has_depth(self) -> bool:
        return self.depth_scale > 0 or self.depth_shift > 0

    def forward(self, rgb: Tensor, noise: Tensor) -> tuple[Tensor, Tensor, Tensor | None,
                                                           Tensor | None]:
        """Parameters for a batch.

        Args:
            rgb: (N, 3, H, W) in [0, 1].
            noise: (N, noise_dim) standard normal.

        Returns:
            scale (N, 3, H, W), shift (N, 3, H, W), and depth scale and shift (N, 1, 1, 1) each,
            or None, None when the depth part is off.
        """
        # Centre the input so the first layer sees zero-mean values.
        local = self.pixel_out(self.pixel(rgb * 2.0 - 1.0))
        feat = self.noise(noise)
        glob = self.noise_out(feat)[:, :, None, None]
        s_logit, t_logit = (local + glob).chunk(2, dim=1)
        scale = 1.0 + self.strength * (torch.sigmoid(s_logit) - 0.5)
        shift = torch.sigmoid(t_logit) - 0.5
        if self.depth_out is None:
            return scale, shift, None, None
        d = self.depth_out(feat)[:, :, None, None]
        d_scale = 1.0 + 2.0 * self.depth_scale * (torch.sigmoid(d[:, :1]) - 0.5)
        d_shift = 2.0 * self.depth_shift * (torch.sigmoid(d[:, 1:]) - 0.5)
        return scale, shift, d_scale, d_shift


class GeometricAugmenter(nn.Module):
    """g_φ: an MLP from Gaussian noise to a 2x3 affine matrix ``I + strength·(σ(·) − 0.5)``
    (each entry within ``±strength/2`` of the identity). Zero-initialised output layer: the
    identity at the start.

    Args:
        noise_dim: length of the noise vector.
        hidden: width of the MLP.
        strength: docs/method.md §5's 0.5.
    """

    def __init__(self, *, noise_dim: int = 64, hidden: int = 128, strength: float = 0.5) -> None:
        super().__init__()
        self.noise_dim = noise_dim
        self.strength = strength
        self.body = _mlp([noise_dim, hidden, hidden])
        self.out = nn.Linear(hidden, 6)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        self.register_buffer("identity", torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
                             persistent=False)

    def forward(self, noise: Tensor) -> Tensor:
        """(N, noise_dim) noise to (N, 2, 3) affine matrices (normalised coordinates)."""
        raw = self.out(self.body(noise)).view(-1, 2, 3)
        return self.identity + self.strength * (torch.sigmoid(raw) - 0.5)
