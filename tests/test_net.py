"""The part network: shapes, head merging, rotation helpers, speed-relevant sizes."""

from __future__ import annotations

import pytest
import torch

from service.model import HEADS
from training.net import NetConfig, PartNet, ProbabilityNet, angular_error, rotation_bin


def _net(**kwargs) -> PartNet:
    torch.manual_seed(0)
    return PartNet(NetConfig(**({"in_channels": 6, "conv_channels": (4, 8), "hidden": 32} | kwargs))).eval()


def test_output_shapes_per_head():
    net = _net(heads=HEADS)
    out = net(torch.randn(3, 6, 96, 96))
    assert {k: tuple(v.shape) for k, v in out.items()} == {
        "object_class": (3, 8), "full_part": (3, 28), "reduced_part": (3, 16), "rotation": (3, 36),
    }  # fmt: skip
    assert tuple(_net(heads=("rotation",), rotation_bins=72)(torch.randn(1, 6, 96, 96))["rotation"].shape) == (1, 72)


def test_first_head_feeds_the_later_heads():
    net = _net(heads=("full_part", "rotation"), dropout=0.0)
    assert net.heads["rotation"][0].in_features == 32 + 28
    assert net.heads["full_part"][0].in_features == 32
    x = torch.randn(2, 6, 96, 96)
    base = net(x)["rotation"]
    with torch.no_grad():  # changing only the first head's output layer changes the rotation output
        net.heads["full_part"][-1].bias += torch.linspace(-3, 3, 28)
    assert not torch.allclose(net(x)["rotation"], base)


def test_regression_head_starts_at_90_degrees_and_exports_wrapped_degrees():
    net = _net(heads=("full_part", "rotation"), rotation_mode="regression")
    x = torch.randn(4, 6, 96, 96)
    assert torch.allclose(net(x)["rotation"], torch.full((4, 1), 90.0))
    with torch.no_grad():
        net.heads["rotation"][-1].bias.fill_(-30.0)
    full, rot = ProbabilityNet(net)(x)
    assert torch.allclose(rot, torch.full((4, 1), 330.0))
    assert torch.allclose(full.sum(1), torch.ones(4))


def test_angular_error_is_symmetric_and_wraps():
    a = torch.tensor([0.0, 350.0, 10.0, 180.0, 725.0])
    b = torch.tensor([10.0, 10.0, 350.0, 0.0, 0.0])
    assert torch.allclose(angular_error(a, b), torch.tensor([10.0, 20.0, 20.0, 180.0, 5.0]))
    assert torch.allclose(angular_error(b, a), angular_error(a, b))


def test_rotation_bins_cover_half_open_ranges():
    deg = torch.tensor([0.0, 9.999, 10.0, 359.9, 360.0, -5.0])
    assert rotation_bin(deg, 36).tolist() == [0, 0, 1, 35, 0, 35]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"heads": ()}, "at least one head"),
        ({"heads": ("full_part", "full_part")}, "distinct"),
        ({"heads": ("colour",)}, "distinct"),
        ({"rotation_mode": "quaternion"}, "rotation_mode"),
        ({"rotation_bins": 7}, "divide 360"),
    ],
)
def test_bad_configs_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        NetConfig(in_channels=6, **kwargs)
