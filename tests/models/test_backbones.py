"""Backbones: multi-scale shapes and strides, stage-by-stage use, checkpoints, config errors."""

from __future__ import annotations

import pytest
import torch

from gfexp.errors import UserError
from gfexp.models.backbones import ResNet18, ResNet34, TinyCNN, build_backbone
from gfexp.registry import BACKBONE


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One intra-op thread: as fast on these sizes, and no OpenMP spin-waits on contended CPUs."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_registered_names():
    assert {"resnet18", "resnet34", "tiny_cnn"} <= set(BACKBONE.names())


@pytest.mark.parametrize("cls", [ResNet18, TinyCNN])
@pytest.mark.parametrize("in_chans", [1, 3])
def test_four_stages_with_resnet_strides(cls, in_chans):
    net = cls(in_chans=in_chans).eval()
    x = torch.rand(2, in_chans, 64, 96)
    outs = net(x)
    assert len(outs) == 4 and net.out_strides == [4, 8, 16, 32]
    for out, c, s in zip(outs, net.out_channels, net.out_strides):
        assert out.shape == (2, c, 64 // s, 96 // s)
    # The stem + stages path the flatten backend uses is the same computation.
    y = net.stem(x)
    for stage, out in zip(net.stages, outs):
        y = stage(y)
        torch.testing.assert_close(y, out)


def test_resnet_parameter_counts_match_the_torchvision_layout():
    # torchvision resnet18 / resnet34 have 11,689,512 / 21,797,672 parameters with a
    # 512 x 1000 classifier (513,000); the backbones have no classifier.
    assert n_params(ResNet18()) == 11_689_512 - 513_000
    assert n_params(ResNet34()) == 21_797_672 - 513_000
    assert n_params(ResNet34(in_chans=1)) == 21_797_672 - 513_000 - 2 * 64 * 49


def test_load_checkpoint_adapts_the_first_conv(tmp_path):
    torch.manual_seed(0)
    src = ResNet18(in_chans=3)
    state = {f"module.{k}": v for k, v in src.state_dict().items()}
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)  # a classifier to drop
    path = tmp_path / "r18.pth"
    torch.save(state, path)
    grey = build_backbone("resnet18", {"checkpoint": str(path)}, in_chans=1, key="model.lidar_backbone")
    torch.testing.assert_close(grey.conv1.weight, src.conv1.weight.sum(1, keepdim=True))
    torch.testing.assert_close(grey.layer3[1].conv2.weight, src.layer3[1].conv2.weight)
    # A grey image seen by the RGB net and the same image as one channel give the same stem.
    src.eval(), grey.eval()
    x = torch.rand(1, 1, 32, 32)
    torch.testing.assert_close(grey.stem(x), src.stem(x.expand(1, 3, 32, 32)), rtol=1e-4, atol=1e-5)


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(UserError, match=r"model\.image_backbone\.params\.widht"):
        build_backbone("tiny_cnn", {"widht": 8}, in_chans=3, key="model.image_backbone")
    with pytest.raises(UserError, match=r"model\.image_backbone\.params\.width.*greater than or equal to 4"):
        build_backbone("tiny_cnn", {"width": 2}, in_chans=3, key="model.image_backbone")
    with pytest.raises(UserError, match=r"model\.image_backbone\.name.*resnet34"):
        build_backbone("resnet50", {}, in_chans=3, key="model.image_backbone")
    with pytest.raises(UserError, match="checkpoint file not found"):
        build_backbone("resnet18", {"checkpoint": str(tmp_path / "none.pth")}, in_chans=3, key="b")
