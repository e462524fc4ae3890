"""The small real-time segmentation network that ``rtd train-segmenter`` trains (``RtdSegNet``).

Why a network of rtd's own: a well-kept library's model was the first choice (torchvision's LRASPP-MobileNetV3,
segmentation-models-pytorch). Both need torchvision, and the only torchvision wheels this project's package
index holds are built against CUDA torch: with rtd's CPU torch (2.13.0+cpu) ``import torchvision`` fails
(``operator torchvision::nms does not exist``), and taking CUDA torch instead would add gigabytes to every CI
run. So the network is written here, in about a hundred lines of plain ``torch.nn``, on the same design:

* a stem that embeds each 4x4 pixel block at once (a stride-4 convolution, as a vision transformer's patch
  embedding), then an encoder of strided 3x3 convolutions with batch norm and ReLU to 1/32 of the input;
* a lite reduced-ASPP head at 1/32 (LRASPP: a 1x1 branch gated by the global average, as in MobileNetV3's
  segmentation head);
* a decoder that upsamples by two at a time and adds the encoder's features of that scale (U-Net skips), so
  the robot's outline is placed at 1/4 of the input resolution, not at 1/8 as in LRASPP.

Its cost was chosen for the real-time budget: the network alone takes 23-31 ms for a stereo pair at 576x960 on
2 CPU cores (frozen TorchScript; the whole ``rtd segment`` call: ``python bench/segment.py``); a stride-2 stem
and decoder, tried first, took 120-220 ms, and a half-resolution outline branch on top of this one (a strided
3x3 convolution of the image added to the upsampled decoder) another 11-20 ms.

It takes the roboreg real-time convention's batch, ``(B, 3, H, W)`` float RGB in [0, 1] (``normalise=unit``),
``H`` and ``W`` multiples of 32, and returns logits ``(B, 1, H/4, W/4)`` (a sigmoid gives the robot's
probability); :mod:`tracking.segment.network` maps a strided output back to the image by its proportions.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as nnf

__all__ = ["ARCHITECTURE", "WIDTHS", "RtdSegNet"]

ARCHITECTURE = "rtd-segnet-1"
WIDTHS = (12, 16, 24, 32, 48)  # channels at 1/4, 1/8, 1/16, 1/32 (encoder) and of the head
PATCH = 4  # the stem's stride: each 4x4 pixel block is embedded at once
STRIDE = 32  # input sizes must be multiples of this
OUTPUT_STRIDE = 4


def _conv(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class _Up(nn.Module):
    """Upsample by two (bilinear), add the 1x1-projected skip of that scale, then a 3x3 convolution."""

    def __init__(self, c_in: int, c_skip: int, c_out: int) -> None:
        super().__init__()
        self.skip = nn.Sequential(nn.Conv2d(c_skip, c_in, 1, bias=False), nn.BatchNorm2d(c_in))
        self.conv = _conv(c_in, c_out)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = nnf.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        # annotated locals, not typing.cast (TorchScript compiles forward): nn.Module calls are typed as Any
        out: torch.Tensor = self.conv(nnf.relu(x + self.skip(skip)))
        return out


class RtdSegNet(nn.Module):
    """Robot-vs-background logits at a quarter of the input's resolution (see the module docstring). ``widths``:
    the channels at 1/4, 1/8, 1/16 and 1/32 of the input and of the head."""

    def __init__(self, widths: tuple[int, int, int, int, int] = WIDTHS) -> None:
        super().__init__()
        c4, c8, c16, c32, ch = widths
        self.widths = tuple(int(c) for c in widths)
        self.stem = nn.Sequential(  # each 4x4 pixel block at once (a patch embedding), then a 3x3
            nn.Conv2d(3, c4, PATCH, PATCH, bias=False), nn.BatchNorm2d(c4), nn.ReLU(inplace=True), _conv(c4, c4)
        )  # 1/4
        self.enc8 = nn.Sequential(_conv(c4, c8, stride=2), _conv(c8, c8))
        self.enc16 = nn.Sequential(_conv(c8, c16, stride=2), _conv(c16, c16))
        self.enc32 = nn.Sequential(_conv(c16, c32, stride=2), _conv(c32, c32), _conv(c32, c32, dilation=2))
        self.head = nn.Sequential(nn.Conv2d(c32, ch, 1, bias=False), nn.BatchNorm2d(ch), nn.ReLU(inplace=True))
        self.gate = nn.Conv2d(c32, ch, 1)
        self.up16 = _Up(ch, c16, c16)
        self.up8 = _Up(c16, c8, c8)
        self.up4 = _Up(c8, c4, c4)
        self.classifier = nn.Conv2d(c4, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s4 = self.stem(x)
        s8 = self.enc8(s4)
        s16 = self.enc16(s8)
        s32 = self.enc32(s16)
        y = self.head(s32) * torch.sigmoid(self.gate(nnf.adaptive_avg_pool2d(s32, 1)))
        y = self.up4(self.up8(self.up16(y, s16), s8), s4)
        logits: torch.Tensor = self.classifier(y)  # annotated: nn.Module calls are typed as Any
        return logits
