"""ResNet-18/50: torchvision's parameter counts and names, widths, input channels, feature strides."""

from __future__ import annotations

import pytest
import torch

from bevdriver.resnet import resnet18, resnet50


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)  # OpenMP spin-waits make 2 threads on a busy 2-core machine far slower
    yield
    torch.set_num_threads(old)


def _count(m: torch.nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())


def test_parameter_counts_match_torchvision():
    assert _count(resnet18()) == 11_689_512
    assert _count(resnet50()) == 25_557_032


def test_torchvision_names():
    r18, r50 = resnet18().state_dict(), resnet50().state_dict()
    for k in ("conv1.weight", "bn1.running_mean", "layer1.1.conv2.weight", "layer2.0.downsample.0.weight",
              "layer4.1.bn2.num_batches_tracked", "fc.weight", "fc.bias"):
        assert k in r18, k
    for k in ("layer1.0.downsample.1.running_var", "layer3.5.conv3.weight", "layer4.2.bn3.bias"):
        assert k in r50, k
    assert r50["layer4.2.conv3.weight"].shape == (2048, 512, 1, 1)
    assert len(r18) == 122 and len(r50) == 320  # torchvision's state_dict sizes


def test_width_channels_and_strides():
    m = resnet18(num_classes=0, in_channels=3, width=0.25).eval()
    assert m.fc is None and m.channels == (16, 32, 64, 128)
    feats = m.features(torch.randn(2, 3, 96, 128))
    assert [tuple(f.shape) for f in feats] == [(2, 16, 24, 32), (2, 32, 12, 16), (2, 64, 6, 8), (2, 128, 3, 4)]
    assert resnet50(num_classes=0).channels == (256, 512, 1024, 2048)
    out = resnet18(num_classes=10, width=0.5)(torch.randn(1, 3, 64, 64))
    assert out.shape == (1, 10) and torch.isfinite(out).all()
