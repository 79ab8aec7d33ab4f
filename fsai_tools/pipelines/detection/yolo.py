"""YOLOv5 (v6 layout) in plain torch, with the original's state_dict names.

Conv-BN-SiLU, C3, SPPF, a PAN neck and the anchor-based Detect head, at sizes n and s
(depth 0.33, width 0.25 / 0.50). ``model.{i}`` indexes the layers exactly as the original
``DetectionModel.model`` does, so an original checkpoint's weights load into it.
"""

from __future__ import annotations

import math
from typing import Any, cast

import torch
from torch import nn

ANCHORS = ((10, 13, 16, 30, 33, 23), (30, 61, 62, 45, 59, 119), (116, 90, 156, 198, 373, 326))
STRIDES = (8.0, 16.0, 32.0)
SIZES = {'n': (0.33, 0.25), 's': (0.33, 0.50)}

#: A layer: from (-1: the previous layer), repeats, module name, the module's own arguments.
LayerSpec = tuple[int | tuple[int, ...], int, str, tuple[Any, ...]]

# (from, repeats, module, args) as in yolov5s.yaml (v6.0+)
BACKBONE: list[LayerSpec]
HEAD: list[LayerSpec]
BACKBONE = [(-1, 1, 'Conv', (64, 6, 2, 2)), (-1, 1, 'Conv', (128, 3, 2)), (-1, 3, 'C3', (128,)),
            (-1, 1, 'Conv', (256, 3, 2)), (-1, 6, 'C3', (256,)), (-1, 1, 'Conv', (512, 3, 2)),
            (-1, 9, 'C3', (512,)), (-1, 1, 'Conv', (1024, 3, 2)), (-1, 3, 'C3', (1024,)),
            (-1, 1, 'SPPF', (1024, 5))]
HEAD = [(-1, 1, 'Conv', (512, 1, 1)), (-1, 1, 'Upsample', ()), ((-1, 6), 1, 'Concat', ()),
        (-1, 3, 'C3', (512, False)), (-1, 1, 'Conv', (256, 1, 1)), (-1, 1, 'Upsample', ()),
        ((-1, 4), 1, 'Concat', ()), (-1, 3, 'C3', (256, False)), (-1, 1, 'Conv', (256, 3, 2)),
        ((-1, 14), 1, 'Concat', ()), (-1, 3, 'C3', (512, False)), (-1, 1, 'Conv', (512, 3, 2)),
        ((-1, 10), 1, 'Concat', ()), (-1, 3, 'C3', (1024, False)), ((17, 20, 23), 1, 'Detect', ())]


def make_divisible(x: float, divisor: int = 8) -> int:
    """Channels rounded up to a multiple of divisor."""
    return int(math.ceil(x / divisor) * divisor)


class Conv(nn.Module):
    """Conv2d (no bias) + BatchNorm + SiLU."""

    def __init__(self, c1: int, c2: int, k: int = 1, s: int = 1, p: int | None = None) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, k // 2 if p is None else p, bias=False)
        self.bn = nn.BatchNorm2d(c2, eps=1e-3, momentum=0.03)
        self.act = nn.SiLU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y: torch.Tensor = self.act(self.bn(self.conv(x)))
        return y


def fuse_conv_bn(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> nn.Conv2d:
    """A conv with the batch norm folded in (for inference)."""
    mean, var = bn.running_mean, bn.running_var
    if mean is None or var is None:
        raise ValueError('fuse_conv_bn: the batch norm keeps no running statistics')
    # torch types ConvNd's sizes as tuple[int, ...]; a Conv2d's are pairs
    k, s, d = (cast(tuple[int, int], v) for v in (conv.kernel_size, conv.stride, conv.dilation))
    pad = cast('str | tuple[int, int]', conv.padding)
    fused = nn.Conv2d(conv.in_channels, conv.out_channels, k, s, pad, d, conv.groups, bias=True)
    assert fused.bias is not None                  # made with bias=True
    scale = bn.weight / torch.sqrt(var + bn.eps)
    fused.weight.data = conv.weight.data * scale.view(-1, 1, 1, 1)
    b = conv.bias.data if conv.bias is not None else torch.zeros_like(mean)
    fused.bias.data = (b - mean) * scale + bn.bias
    return fused.requires_grad_(False)


class _FusedConv(nn.Module):
    def __init__(self, conv: nn.Conv2d, act: nn.Module) -> None:
        super().__init__()
        self.conv, self.act = conv, act

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y: torch.Tensor = self.act(self.conv(x))
        return y


class Bottleneck(nn.Module):
    """1x1 then 3x3 conv, with a residual when shapes allow."""

    def __init__(self, c1: int, c2: int, shortcut: bool = True, e: float = 0.5) -> None:
        super().__init__()
        c_ = int(c2 * e)
        self.cv1 = Conv(c1, c_, 1, 1)
        self.cv2 = Conv(c_, c2, 3, 1)
        self.add = shortcut and c1 == c2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y: torch.Tensor = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C3(nn.Module):
    """CSP bottleneck with 3 convolutions."""

    def __init__(self, c1: int, c2: int, n: int = 1, shortcut: bool = True, e: float = 0.5) -> None:
        super().__init__()
        c_ = int(c2 * e)
        self.cv1 = Conv(c1, c_, 1, 1)
        self.cv2 = Conv(c1, c_, 1, 1)
        self.cv3 = Conv(2 * c_, c2, 1)
        self.m = nn.Sequential(*(Bottleneck(c_, c_, shortcut, e=1.0) for _ in range(n)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y: torch.Tensor = self.cv3(torch.cat((self.m(self.cv1(x)), self.cv2(x)), 1))
        return y


class SPPF(nn.Module):
    """Spatial pyramid pooling, fast."""

    def __init__(self, c1: int, c2: int, k: int = 5) -> None:
        super().__init__()
        c_ = c1 // 2
        self.cv1 = Conv(c1, c_, 1, 1)
        self.cv2 = Conv(c_ * 4, c2, 1, 1)
        self.m = nn.MaxPool2d(kernel_size=k, stride=1, padding=k // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.cv1(x)
        y1 = self.m(x)
        y2 = self.m(y1)
        y: torch.Tensor = self.cv2(torch.cat((x, y1, y2, self.m(y2)), 1))
        return y


class Concat(nn.Module):
    """Concatenate along channels."""

    def forward(self, xs: list[torch.Tensor]) -> torch.Tensor:
        return torch.cat(xs, 1)


class Detect(nn.Module):
    """Anchor-based head: per level a 1x1 conv to na * (nc + 5); decoded as YOLOv5 does."""

    anchors: torch.Tensor        # (nl, na, 2) a buffer, registered in __init__

    def __init__(self, nc: int, ch: tuple[int, ...]) -> None:
        super().__init__()
        self.nc, self.no, self.nl, self.na = nc, nc + 5, len(ANCHORS), len(ANCHORS[0]) // 2
        self.m = nn.ModuleList(nn.Conv2d(c, self.no * self.na, 1) for c in ch)
        a = torch.tensor(ANCHORS, dtype=torch.float32).view(self.nl, -1, 2)
        self.stride = torch.tensor(STRIDES)     # an attribute, not in the state_dict (as upstream)
        # stored divided by stride, as the original does (m.anchors /= m.stride)
        self.register_buffer('anchors', a / self.stride.view(-1, 1, 1))

    def forward(self, xs: list[torch.Tensor]) -> list[torch.Tensor]:
        """Raw maps per level: (b, na, h, w, no)."""
        out = []
        for i, x in enumerate(xs):
            y = self.m[i](x)
            b, _, h, w = y.shape
            out.append(y.view(b, self.na, self.no, h, w).permute(0, 1, 3, 4, 2).contiguous())
        return out

    def decode(self, raw: list[torch.Tensor]) -> torch.Tensor:
        """(b, n, 5 + nc): cx, cy, w, h in input pixels, objectness, class probabilities."""
        z = []
        for i, y in enumerate(raw):
            b, na, h, w, no = y.shape
            yv, xv = torch.meshgrid(torch.arange(h, device=y.device),
                                    torch.arange(w, device=y.device), indexing='ij')
            grid = torch.stack((xv, yv), 2).view(1, 1, h, w, 2).to(y.dtype) - 0.5
            stride = STRIDES[i]
            anchor_grid = (self.anchors[i] * stride).view(1, na, 1, 1, 2).to(y.dtype)
            s = y.sigmoid()
            xy = (s[..., :2] * 2 + grid) * stride
            wh = (s[..., 2:4] * 2) ** 2 * anchor_grid
            z.append(torch.cat((xy, wh, s[..., 4:]), -1).view(b, -1, no))
        return torch.cat(z, 1)


class YOLOv5(nn.Module):
    """The detection model; ``model`` is the layer list with the original indices."""

    def __init__(self, nc: int = 5, size: str = 's') -> None:
        super().__init__()
        if size not in SIZES:
            raise ValueError(f'YOLOv5 size {size!r}: choose n or s')
        gd, gw = SIZES[size]
        self.nc, self.size = nc, size
        layers: list[nn.Module] = []
        chans: list[int] = []          # output channels of each layer
        self.froms: list[int | tuple[int, ...]] = []

        def ch(j: int, i: int) -> int:
            return (3 if i == 0 else chans[i - 1]) if j == -1 else chans[j]

        for i, (f, n, name, args) in enumerate(BACKBONE + HEAD):
            n = max(round(n * gd), 1) if n > 1 else n
            c_in = [ch(j, i) for j in ((f,) if isinstance(f, int) else f)]
            m: nn.Module
            if name in ('Conv', 'C3', 'SPPF'):
                c1, c2 = c_in[0], make_divisible(args[0] * gw, 8)
                m = (Conv(c1, c2, *args[1:]) if name == 'Conv' else
                     C3(c1, c2, n, *args[1:]) if name == 'C3' else SPPF(c1, c2, *args[1:]))
            elif name == 'Upsample':
                m, c2 = nn.Upsample(None, 2, 'nearest'), c_in[0]
            elif name == 'Concat':
                m, c2 = Concat(), sum(c_in)
            else:
                m, c2 = Detect(nc, tuple(c_in)), 0
            layers.append(m)
            chans.append(c2)
            self.froms.append(f)
        self.model = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Raw head outputs per level (for the loss)."""
        # a layer's output is a tensor, Concat's input and Detect's output lists of them
        y: Any = x
        saved: list[Any] = []
        for m, f in zip(self.model, self.froms):
            if isinstance(f, tuple):
                y = [y if j == -1 else saved[j] for j in f]
            y = m(y)
            saved.append(y)
        out: list[torch.Tensor] = y
        return out

    @property
    def head(self) -> Detect:
        """The Detect head, the last layer."""
        # nn.Sequential's items are typed Module; __init__ ends the list with Detect
        return cast(Detect, self.model[-1])

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """Decoded predictions (b, n, 5 + nc)."""
        return self.head.decode(self.forward(x))

    def fused(self) -> YOLOv5:
        """A copy for inference: every Conv-BN folded into one conv, channels-last weights."""
        import copy

        m = copy.deepcopy(self).eval()
        for mod in list(m.modules()):
            for name, child in list(mod.named_children()):
                if isinstance(child, Conv):
                    setattr(mod, name, _FusedConv(fuse_conv_bn(child.conv, child.bn), child.act))
        # channels-last convolutions are about 20 % faster on CPU; inputs may stay as they are
        # in place; torch's overloads of Module.to omit its documented memory_format keyword
        m.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        return m
