"""Image and LiDAR backbones in plain torch: ResNet-18/34 and a tiny CNN, four multi-scale stages.

timm needs torchvision, which does not import beside the CPU torch gfexp pins (docs/reference.md §7),
so the ResNets are written here. Module names follow torchvision's (`conv1`, `bn1`, `layer1`..
`layer4`), so an ImageNet state dict saved from torchvision or timm loads with `load_checkpoint`
(nothing downloads: the user gives a local path).

Every backbone exposes its stem and stages separately, because the `flatten` backend (TransFuser)
interleaves fusion blocks with the stages:

    x = backbone.stem(x)
    for stage in backbone.stages:
        x = stage(x)          # the i-th output, stride out_strides[i]

Shapes: input [B, in_chans, H, W]; output i is [B, out_channels[i], ceil(H / s_i), ceil(W / s_i)]
with strides s = (4, 8, 16, 32).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from pydantic import Field
from torch import nn

from gfexp.configbase import Strict, cite, parse_block
from gfexp.errors import UserError
from gfexp.registry import BACKBONE


@dataclass(frozen=True)
class BackboneSpec:
    """What a backbone hands to the fusion backend: channels and stride of each stage output."""

    out_channels: tuple[int, ...]
    out_strides: tuple[int, ...]


class Backbone(nn.Module):
    """Base of the multi-scale backbones: `stem` then `stages`, one output per stage."""

    stem: nn.Module
    stages: nn.ModuleList
    out_channels: list[int]
    out_strides: list[int]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """x [B, C, H, W] -> the 4 stage outputs [B, C_i, H / s_i, W / s_i]."""
        outs = []
        x = self.stem(x)
        for stage in self.stages:
            x = stage(x)
            outs.append(x)
        return outs

    def spec(self) -> BackboneSpec:
        return BackboneSpec(tuple(self.out_channels), tuple(self.out_strides))

    def load_checkpoint(self, path: str | Path) -> None:
        """No pretrained weights for this backbone; ResNet overrides this."""
        raise UserError("this backbone has no checkpoint format", key="model.backbone.params.checkpoint",
                        value=str(path))

    @classmethod
    def from_config(cls, params: dict, *, in_chans: int, key: str = "model.backbone.params") -> "Backbone":
        """Validate `params` with the class's pydantic model and build; errors name the key."""
        model = validate_params(cls.Params, params, key)
        fields = model.model_dump()
        checkpoint = fields.pop("checkpoint", None)
        net = cls(in_chans=in_chans, **fields)
        if checkpoint:
            net.load_checkpoint(checkpoint)
        return net


def validate_params(params_model: type[Strict], params: dict, key: str) -> Strict:
    """Run pydantic; turn its first error into a UserError naming the dotted key and the rule."""
    return parse_block(params_model, params, key=key)


# ---- ResNet ------------------------------------------------------------------------------------


class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual (He et al. 2016, the block of ResNet-18/34)."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class _Stem(nn.Module):
    """conv7x7/2 - BN - ReLU - maxpool3x3/2: stride 4. Holds no parameters itself (they live on the
    ResNet as conv1/bn1, so torchvision state dicts load unchanged)."""

    def __init__(self, net: "ResNet"):
        super().__init__()
        self._net = [net]  # a list, so the parent is not registered as a child module (no cycle)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n = self._net[0]
        if x.is_cuda or torch.is_grad_enabled():
            return n.maxpool(n.relu(n.bn1(n.conv1(x))))
        # CPU inference runs the stem channels-last: torch's NCHW max-pool kernel is not vectorised
        # and took ~110 ms of every backend's paper-preset inference (1 thread), channels-last
        # 15 ms; converting the 3-channel input and the pooled output costs less than the
        # difference (stem 159 -> 83 ms, loaded), and the output was bit-identical. (Training
        # keeps NCHW: the pool's backward routes ties, the ReLU's zeros, by index, which may differ
        # between the two kernels.)
        x = x.contiguous(memory_format=torch.channels_last)
        return n.maxpool(n.relu(n.bn1(n.conv1(x)))).contiguous()


class ResNet(Backbone):
    """ResNet with BasicBlocks; `layers` blocks per stage, widths 64/128/256/512."""

    class Params(Strict):
        # local ImageNet state dict (torchvision/timm key names)
        checkpoint: str | None = Field(None, json_schema_extra=cite(
            "gfexp: None, random init (no download here); TransFuser and the released code start the image "
            "ResNet34 from timm's ImageNet weights, the LiDAR one from scratch (encoder/sensor_backbone.py@53df1b3)"))

    WIDTHS = (64, 128, 256, 512)

    def __init__(self, *, in_chans: int = 3, layers: tuple[int, int, int, int] = (2, 2, 2, 2)):
        super().__init__()
        self.conv1 = nn.Conv2d(in_chans, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.stem = _Stem(self)
        cin = 64
        for i, (n, w) in enumerate(zip(layers, self.WIDTHS)):
            blocks = [BasicBlock(cin, w, 1 if i == 0 else 2)] + [BasicBlock(w, w) for _ in range(n - 1)]
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
            cin = w
        self.stages = [self.layer1, self.layer2, self.layer3, self.layer4]  # plain list: no double registration
        self.out_channels = list(self.WIDTHS)
        self.out_strides = [4, 8, 16, 32]
        self.in_chans = in_chans

    def load_checkpoint(self, path: str | Path) -> None:
        """Load a local ImageNet state dict; the classifier (`fc.*`) is dropped.

        A 3-channel first conv is adapted to `in_chans` the usual way (timm `adapt_input_conv`):
        summed over RGB for 1 channel, else repeated and rescaled.
        """
        path = Path(path)
        if not path.is_file():
            raise UserError("checkpoint file not found", key="model.backbone.params.checkpoint", value=str(path))
        state = torch.load(path, map_location="cpu", weights_only=True)
        state = state.get("state_dict", state)
        state = {k.removeprefix("module."): v for k, v in state.items() if not k.startswith(("fc.", "module.fc."))}
        w = state.get("conv1.weight")
        if w is not None and w.shape[1] != self.in_chans:
            state["conv1.weight"] = _adapt_input_conv(w, self.in_chans)
        missing, unexpected = self.load_state_dict(state, strict=False)
        if missing or unexpected:
            raise UserError(f"checkpoint does not fit: missing {missing[:4]}, unexpected {unexpected[:4]}",
                            key="model.backbone.params.checkpoint", value=str(path))


def _adapt_input_conv(w: torch.Tensor, in_chans: int) -> torch.Tensor:
    """[O, 3, k, k] -> [O, in_chans, k, k] keeping the response to a grey input."""
    if in_chans == 1:
        return w.sum(dim=1, keepdim=True)
    reps = -(-in_chans // w.shape[1])
    return w.repeat(1, reps, 1, 1)[:, :in_chans] * (w.shape[1] / in_chans)


@BACKBONE.register("resnet18")
class ResNet18(ResNet):
    def __init__(self, *, in_chans: int = 3):
        super().__init__(in_chans=in_chans, layers=(2, 2, 2, 2))


@BACKBONE.register("resnet34")
class ResNet34(ResNet):
    def __init__(self, *, in_chans: int = 3):
        super().__init__(in_chans=in_chans, layers=(3, 4, 6, 3))


# ---- tiny CNN ----------------------------------------------------------------------------------


def _conv_bn(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


@BACKBONE.register("tiny_cnn")
class TinyCNN(Backbone):
    """A few strided 3x3 convs, for the CPU presets: out strides stem_stride x (1, 2, 4, 8).

    With the ResNet strides (stem 4: 4/8/16/32) a 64-cell LiDAR grid ends in 2 x 2 cells, so flatten
    has 4 tokens and its BEV map is upsampled from 2 x 2: blind by construction. The `small` preset
    uses stem 1, which gives the paper preset's last-stage sizes (8 x 8 LiDAR cells, 8 x 14 per view)
    on the tiny sensors.
    """

    class Params(Strict):
        width: int = Field(16, ge=4, le=256, json_schema_extra=cite(
            "gfexp: channels of stage 1, doubled per stage up to 4x; a CPU stand-in for ResNet34"))
        stem_stride: Literal[1, 2, 4] = Field(4, json_schema_extra=cite(
            "gfexp: 4 gives the ResNet strides; the small preset uses 1 for the paper's token grids (docs/data.md)"))

    def __init__(self, *, in_chans: int = 3, width: int = 16, stem_stride: int = 4):
        super().__init__()
        widths = [width, 2 * width, 4 * width, 4 * width]
        self.stem = nn.Sequential(_conv_bn(in_chans, width, 2 if stem_stride >= 2 else 1),
                                  _conv_bn(width, width, 2 if stem_stride == 4 else 1))
        cins = [width] + widths[:-1]
        self.stages = nn.ModuleList(
            [_conv_bn(cins[0], widths[0], 1)] + [_conv_bn(ci, co, 2) for ci, co in zip(cins[1:], widths[1:])]
        )
        self.out_channels = widths
        self.out_strides = [stem_stride * f for f in (1, 2, 4, 8)]


def build_backbone(name: str, params: dict | None, *, in_chans: int, key: str) -> Backbone:
    """Look up `name` in the BACKBONE registry and build it from `params` (errors name `key`)."""
    cls = BACKBONE.get(name, key=f"{key}.name")
    return cls.from_config(params or {}, in_chans=in_chans, key=f"{key}.params")
