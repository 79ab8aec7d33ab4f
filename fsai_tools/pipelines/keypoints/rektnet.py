"""RekTNet (MIT Driverless): 80x80 cone crop in, 7 keypoint heatmaps and their soft-argmax out.

Layout and state_dict names as the original ``KeypointNet``: a 7x7 conv (3 -> 16) with batch
norm and ReLU, four residual blocks 16 -> 16 -> 32 -> 64 -> 128 (a dilated 3x3 conv, a 3x3
conv, a 1x1 conv shortcut, each with batch norm), and a 1x1 conv to 7 maps. Every stride is 1,
so the maps are 80x80; each is softmaxed over all its pixels and its expectation taken against
``linspace(0, (W-1)/W, W)``, giving (x, y) in [0, 79/80] of the crop. Keypoint order: top,
mid_L_top, mid_R_top, mid_L_bot, mid_R_bot, bot_L, bot_R.
"""

from __future__ import annotations

import torch
from torch import nn

from fsai_tools.cones import KEYPOINT_NAMES as KPT_NAMES

__all__ = ['INPUT_SIZE', 'KPT_NAMES', 'RekTNet', 'ResBlock', 'soft_argmax']
INPUT_SIZE = 80


class ResBlock(nn.Module):
    """Dilated 3x3 conv + BN + ReLU, 3x3 conv + BN, plus a 1x1 conv + BN shortcut, then ReLU."""

    def __init__(self, c1: int, c2: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c1, c2, 3, 1, padding=2, dilation=2)
        self.bn1 = nn.BatchNorm2d(c2)
        self.conv2 = nn.Conv2d(c2, c2, 3, 1, padding=1)
        self.bn2 = nn.BatchNorm2d(c2)
        self.shortcut_conv = nn.Conv2d(c1, c2, 1, 1)
        self.shortcut_bn = nn.BatchNorm2d(c2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.bn2(self.conv2(torch.relu(self.bn1(self.conv1(x)))))
        return torch.relu(y + self.shortcut_bn(self.shortcut_conv(x)))


def soft_argmax(logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(b, k, h, w) logits -> heatmaps softmaxed over each map and (b, k, 2) expected (x, y)."""
    b, k, h, w = logits.shape
    hm = torch.softmax(logits.reshape(b, k, h * w), -1).reshape(b, k, h, w)
    xs = torch.linspace(0, (w - 1) / w, w, device=logits.device, dtype=logits.dtype)
    ys = torch.linspace(0, (h - 1) / h, h, device=logits.device, dtype=logits.dtype)
    x = (hm.sum(2) * xs).sum(-1)
    y = (hm.sum(3) * ys).sum(-1)
    return hm, torch.stack([x, y], -1)


class RekTNet(nn.Module):
    """The keypoint network; ``forward`` returns (heatmaps, points), ``logits`` the raw maps."""

    def __init__(self, num_kpt: int = 7) -> None:
        super().__init__()
        self.num_kpt = num_kpt
        self.conv = nn.Conv2d(3, 16, 7, 1, padding=3)
        self.bn = nn.BatchNorm2d(16)
        self.res1 = ResBlock(16, 16)
        self.res2 = ResBlock(16, 32)
        self.res3 = ResBlock(32, 64)
        self.res4 = ResBlock(64, 128)
        self.out = nn.Conv2d(128, num_kpt, 1, 1)

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.relu(self.bn(self.conv(x)))
        y: torch.Tensor = self.out(self.res4(self.res3(self.res2(self.res1(x)))))
        return y

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return soft_argmax(self.logits(x))

    def fused(self) -> RekTNet:
        """A copy for inference: batch norms folded into their convs, channels-last weights."""
        import copy

        from fsai_tools.pipelines.detection.yolo import fuse_conv_bn

        m = copy.deepcopy(self).eval()
        pairs = [(m, 'conv', 'bn')] + [(getattr(m, f'res{i}'), c, b) for i in range(1, 5)
                                       for c, b in (('conv1', 'bn1'), ('conv2', 'bn2'),
                                                    ('shortcut_conv', 'shortcut_bn'))]
        for mod, c, b in pairs:
            setattr(mod, c, fuse_conv_bn(getattr(mod, c), getattr(mod, b)))
            setattr(mod, b, nn.Identity())
        # in place; torch's overloads of Module.to omit its documented memory_format keyword
        m.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        return m
