"""The paper's Table V regression baseline: a ResNet that maps an RGB-D frame straight to the
two collar grasp points and their outward directions, with no segmentation and no selection
rule (registered as ``grasp_regressor``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from graspsel.models._registry import register_model

# Default network input (H, W): a quarter of the sensor's pixels. The regression looks at the
# whole frame once; the collar spans ~60x80 px of a 480x640 frame, ~30x40 here.
DEFAULT_INPUT_SIZE = (240, 320)
# Per side: (u, v) in 0..1 of the frame's width and height, then the unit outward direction
# (k_cos, k_sin) of SPEC §2.4.
OUTPUTS_PER_SIDE = 4
# Depth normalisation of the depth channel (metres); the trainer sets it from the training
# frames. Holes (0 m) become 0 after normalising, i.e. the mean depth.
DEFAULT_DEPTH_MEAN = 1.0
DEFAULT_DEPTH_STD = 0.5
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class GraspRegressor(nn.Module):
    """ResNet on a 4-channel RGB-D input that regresses one grasp per collar side.

    ``forward(rgb01, depth_m)`` takes ``(N, 3, h, w)`` RGB in 0..1 and ``(N, 1, h, w)`` depth in
    metres (0 = hole) at ``input_size`` and returns ``(N, 2, 4)``: for the left and the right
    grasp, the pixel ``(u, v)`` as a share of the frame's width and height (sigmoid, so it lies
    in the frame) and the unit outward image direction ``(k_cos, k_sin)``.

    Args:
        backbone: a torchvision ResNet name (``resnet18`` or ``resnet34``), random init.
        input_size: (h, w) the frame is resized to before the network.
        depth_mean: metres subtracted from valid depth.
        depth_std: metres the depth is divided by.
    """

    def __init__(self, backbone: str = "resnet18", input_size: Sequence[int] = DEFAULT_INPUT_SIZE,
                 depth_mean: float = DEFAULT_DEPTH_MEAN,
                 depth_std: float = DEFAULT_DEPTH_STD) -> None:
        super().__init__()
        import torchvision

        builders = {"resnet18": torchvision.models.resnet18,
                    "resnet34": torchvision.models.resnet34}
        if backbone not in builders:
            raise ValueError(f"backbone must be one of {sorted(builders)}, got {backbone!r}")
        size = tuple(int(s) for s in input_size)
        if len(size) != 2 or min(size) < 32:
            raise ValueError(f"input_size must be (h, w) with both at least 32, got {input_size}")
        if not depth_std > 0:
            raise ValueError(f"depth_std must be positive, got {depth_std}")
        net = builders[backbone](weights=None)
        # RGB-D in one stem: the depth channel gets its own filters next to the colour ones.
        net.conv1 = nn.Conv2d(4, 64, kernel_size=7, stride=2, padding=3, bias=False)
        net.fc = nn.Linear(net.fc.in_features, 2 * OUTPUTS_PER_SIDE)
        # Start near the frame's centre, pointing outwards to each side, not at a corner.
        with torch.no_grad():
            net.fc.weight.mul_(0.01)
            net.fc.bias.copy_(torch.tensor([0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0]))
        self.net = net
        self.input_size = size
        self.register_buffer("rgb_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("rgb_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))
        self.register_buffer("depth_stats", torch.tensor([float(depth_mean), float(depth_std)]))

    def forward(self, rgb: Tensor, depth: Tensor) -> Tensor:
        if rgb.ndim != 4 or rgb.shape[1] != 3:
            raise ValueError(f"rgb must be (N, 3, h, w), got {tuple(rgb.shape)}")
        if depth.shape != (rgb.shape[0], 1, *rgb.shape[2:]):
            raise ValueError(f"depth must be (N, 1, h, w) like rgb, got {tuple(depth.shape)}")
        x_rgb = (rgb - self.rgb_mean) / self.rgb_std
        valid = depth > 0
        x_d = torch.where(valid, (depth - self.depth_stats[0]) / self.depth_stats[1],
                          torch.zeros_like(depth))
        out = self.net(torch.cat([x_rgb, x_d], dim=1)).view(-1, 2, OUTPUTS_PER_SIDE)
        uv = torch.sigmoid(out[..., :2])
        direction = nn.functional.normalize(out[..., 2:], dim=-1, eps=1e-6)
        return torch.cat([uv, direction], dim=-1)


@register_model
def grasp_regressor(*, backbone: str = "resnet18",
                    input_size: Sequence[int] = DEFAULT_INPUT_SIZE,
                    depth_mean: float = DEFAULT_DEPTH_MEAN,
                    depth_std: float = DEFAULT_DEPTH_STD) -> GraspRegressor:
    """The Table V regression baseline (:class:`GraspRegressor`).

    Args:
        backbone: ``resnet18`` (default) or ``resnet34``, randomly initialised.
        input_size: (h, w) network input; frames are resized to it.
        depth_mean: depth normalisation mean, metres.
        depth_std: depth normalisation standard deviation, metres.
    """
    return GraspRegressor(backbone=backbone, input_size=tuple(input_size),
                          depth_mean=depth_mean, depth_std=depth_std)


def frame_tensors(rgb: np.ndarray, depth_m: np.ndarray,
                  input_size: Sequence[int]) -> tuple[Tensor, Tensor]:
    """One frame as the network's input tensors, resized to ``input_size``.

    RGB is area-averaged; depth takes the nearest pixel, so a hole never blends into valid
    depth (as graspsel's paired transforms do).

    Args:
        rgb: ``uint8 (H, W, 3)``.
        depth_m: ``float32 (H, W)`` metres, 0 = hole.
        input_size: (h, w).
    """
    import cv2

    h, w = (int(s) for s in input_size)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
    if depth_m.shape != rgb.shape[:2]:
        raise ValueError(f"depth is {depth_m.shape} but rgb is {rgb.shape[:2]}")
    small = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    d = cv2.resize(np.ascontiguousarray(depth_m, np.float32), (w, h),
                   interpolation=cv2.INTER_NEAREST)
    rgb_t = torch.from_numpy(small).permute(2, 0, 1).float().div_(255.0)
    return rgb_t, torch.from_numpy(d)[None]


def predict_tuples(model: GraspRegressor, rgb: np.ndarray,
                   depth_m: np.ndarray) -> list[tuple[float, float, float, float]]:
    """The model's two grasps for one frame as ``(u, v, k_cos, k_sin)`` in the frame's pixels,
    left first.

    Args:
        model: a :class:`GraspRegressor` (put in eval mode here).
        rgb: ``uint8 (H, W, 3)``.
        depth_m: ``float32 (H, W)`` metres, 0 = hole.
    """
    height, width = depth_m.shape
    rgb_t, d_t = frame_tensors(rgb, depth_m, model.input_size)
    model.eval()
    with torch.inference_mode():
        out = model(rgb_t[None], d_t[None])[0].double().numpy()
    return [(float(np.clip(o[0] * width, 0, width - 1)), float(np.clip(o[1] * height, 0,
                                                                          height - 1)),
             float(o[2]), float(o[3])) for o in out]


def regressed_grasps(model: GraspRegressor, rgb: np.ndarray, depth_m: np.ndarray, *,
                     camera: Any = None, T_base_camera: Any = None,
                     search_radius: int = 3) -> list[Any]:
    """The model's grasps as ``graspsel.Grasp`` poses (``graspsel.grasp_at`` at its pixels).

    A side whose pixel has no valid depth within ``search_radius`` gives no grasp, as a robot
    driver would refuse it; so the list holds 0-2 grasps, left first.

    Args:
        model: a :class:`GraspRegressor`.
        rgb: ``uint8 (H, W, 3)``.
        depth_m: ``float32 (H, W)`` metres, 0 = hole.
        camera: ``graspsel.Camera`` for 3-D poses (None: pixel grasps only).
        T_base_camera: 4x4 optical frame -> base (None: the default).
        search_radius: pixels searched for depth where the 4-neighbours have none.
    """
    from graspsel import grasp_at

    grasps = []
    for side, (u, v, dc, ds) in zip(("left", "right"), predict_tuples(model, rgb, depth_m)):
        g = grasp_at(depth_m, round(u), round(v), (dc, ds), camera=camera,
                     T_base_camera=T_base_camera, side=side, search_radius=search_radius)
        if g is not None:
            grasps.append(g)
    return grasps
