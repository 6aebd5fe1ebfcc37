"""A random-weight MobileNetV2 gaze model laid out as MobileGaze publishes its ONNX files.

The backbone is the MobileNetV2 paper's (Sandler et al. 2018, Table 2: a 3x3 stem of 32,
seven stages of inverted residuals, a 1x1 of 1280), in plain torch. It has two 90-bin
heads, the horizontal one first, and it is exported as MobileGaze's exporter did before
February 2026: input ``input``, batch 1, outputs named ``pitch`` then ``yaw``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

STAGES: tuple[tuple[int, int, int, int], ...] = (
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
)
"""(expansion t, channels c, blocks n, first stride s) of each stage."""


def build_mobilenet_v2(bins: int = 90) -> Any:
    """MobileNetV2 with two heads of ``bins`` logits: (horizontal, vertical)."""
    import torch
    from torch import nn

    module: Any = nn.Module  # torch is not analysed (pyproject's mypy overrides)

    def conv(cin: int, cout: int, kernel: int, stride: int = 1, groups: int = 1) -> Any:
        return nn.Sequential(
            nn.Conv2d(cin, cout, kernel, stride, kernel // 2, groups=groups, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU6(inplace=True),
        )

    class InvertedResidual(module):  # type: ignore[misc]
        def __init__(self, cin: int, cout: int, stride: int, expand: int) -> None:
            super().__init__()
            hidden = cin * expand
            layers = [conv(cin, hidden, 1)] if expand != 1 else []
            layers += [
                conv(hidden, hidden, 3, stride, groups=hidden),
                nn.Conv2d(hidden, cout, 1, bias=False),
                nn.BatchNorm2d(cout),
            ]
            self.block = nn.Sequential(*layers)
            self.residual = stride == 1 and cin == cout

        def forward(self, x: Any) -> Any:
            return x + self.block(x) if self.residual else self.block(x)

    class MobileNetV2Gaze(module):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__()
            layers: list[Any] = [conv(3, 32, 3, 2)]
            channels = 32
            for expand, out, blocks, stride in STAGES:
                for index in range(blocks):
                    layers.append(
                        InvertedResidual(channels, out, stride if index == 0 else 1, expand)
                    )
                    channels = out
            layers.append(conv(channels, 1280, 1))
            self.features = nn.Sequential(*layers)
            self.horizontal = nn.Linear(1280, bins)
            self.vertical = nn.Linear(1280, bins)
            # He init by fan-in (a depthwise filter sees 9 inputs): with eval-mode batch norms
            # that normalise nothing, the activations then neither vanish nor explode.
            for module in self.modules():
                if isinstance(module, nn.Conv2d):
                    nn.init.kaiming_normal_(module.weight, mode="fan_in")

        def forward(self, x: Any) -> tuple[Any, Any]:
            pooled = torch.flatten(nn.functional.adaptive_avg_pool2d(self.features(x), 1), 1)
            return self.horizontal(pooled), self.vertical(pooled)

    return MobileNetV2Gaze()


def export_mobilegaze_like(path: Path, seed: int = 0) -> Path:
    """A random-weight MobileNetV2 gaze model at ``path``, with peaked bins (larger head
    weights, as trained ones have), in the published files' layout."""
    import warnings

    import torch

    torch.manual_seed(seed)
    model = build_mobilenet_v2().eval()
    with torch.no_grad():
        for head in (model.horizontal, model.vertical):
            head.weight.mul_(300.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the TorchScript exporter says it is legacy
            torch.onnx.export(
                model,
                (torch.zeros(1, 3, 448, 448),),
                str(path),
                input_names=["input"],
                output_names=["pitch", "yaw"],  # the trap: the first is the horizontal head
                opset_version=17,
                dynamo=False,
            )
    return path
