"""GRoI-Net targets: hand-made encodings and encode → decode round trips in every depth mode."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from graspnet_planar.errors import ConfigError  # noqa: E402
from model_zoo.dgcan.targets import DEPTH_MODES, GraspCoder, sample_depth  # noqa: E402


def random_case(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    u1 = torch.rand(n, generator=g, dtype=torch.float64) * 100
    v1 = torch.rand(n, generator=g, dtype=torch.float64) * 60
    rois = torch.stack([u1, v1, u1 + 5 + 40 * torch.rand(n, generator=g), v1 + 5 + 30 * torch.rand(n, generator=g)], 1)
    grasps = torch.stack(
        [
            rois[:, 0] + (rois[:, 2] - rois[:, 0]) * torch.rand(n, generator=g),
            rois[:, 1] + (rois[:, 3] - rois[:, 1]) * torch.rand(n, generator=g),
            0.35 + 0.3 * torch.rand(n, generator=g),
            5 + 50 * torch.rand(n, generator=g),
            3 + 20 * torch.rand(n, generator=g),
            (torch.rand(n, generator=g) - 0.5) * math.pi,
            torch.rand(n, generator=g),
        ],
        1,
    )
    ref = 0.3 + 0.4 * torch.rand(n, generator=g, dtype=torch.float64)
    return grasps, rois, ref


def test_hand_made_regression_targets():
    coder = GraspCoder("regression")
    rois = torch.tensor([[0.0, 0.0, 20.0, 10.0]])
    grasp = torch.tensor([[12.0, 6.0, 0.515, 40.0, 5.0, math.pi / 4, 0.7]])
    t, cls = coder.encode(grasp, rois, torch.tensor([0.5]))
    assert cls is None
    # (Δu/w, Δv/h) = (0.1, 0.1) → /0.1; t_d = 15 mm → /10 mm; log 2 and log 0.5 → /0.2; sin 90°, cos 90°
    expected = torch.tensor([[1.0, 1.0, 1.5, math.log(2) / 0.2, math.log(0.5) / 0.2, 1.0, 0.0]])
    torch.testing.assert_close(t, expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("mode", DEPTH_MODES)
def test_round_trip(mode):
    grasps, rois, ref = random_case()
    coder = GraspCoder(mode, bins=40, bin_range=(0.3, 0.7))
    t, cls = coder.encode(grasps, rois, ref)
    assert t.shape == (64, coder.num_regression)
    depth_map = 0.3 + 0.4 * torch.rand(80, 150, dtype=torch.float64)
    logits = None
    if mode == "classification":
        assert cls is not None and cls.min() >= 0 and cls.max() < 40
        logits = torch.nn.functional.one_hot(cls, 40).to(torch.float64)
    back = coder.decode(t, rois, ref, depth_logits=logits, depth_map=depth_map)
    # the 5-D part comes back exactly (θ in the canonical range)
    torch.testing.assert_close(back[:, [0, 1, 3, 4]], grasps[:, [0, 1, 3, 4]])
    torch.testing.assert_close(back[:, 5], grasps[:, 5])
    assert (back[:, 5] >= -math.pi / 2).all() and (back[:, 5] < math.pi / 2).all()
    if mode == "regression":
        torch.testing.assert_close(back[:, 2], grasps[:, 2])
    elif mode == "classification":
        assert (back[:, 2] - grasps[:, 2]).abs().max() <= 0.005 + 1e-9  # half a 10 mm bin
    else:
        expected = sample_depth(depth_map, grasps[:, 0], grasps[:, 1]) + 0.02
        torch.testing.assert_close(back[:, 2], expected)


def test_angles_fold_into_the_canonical_range():
    coder = GraspCoder("regression")
    rois = torch.tensor([[0.0, 0.0, 10.0, 10.0]] * 3)
    grasps = torch.tensor([[5, 5, 0.5, 8, 4, t, 1.0] for t in (math.pi / 2, -math.pi / 2, math.pi)])
    t, _ = coder.encode(grasps, rois, torch.full((3,), 0.5))
    back = coder.decode(t, rois, torch.full((3,), 0.5))
    assert (back[:, 5] >= -math.pi / 2).all() and (back[:, 5] < math.pi / 2).all()
    # the same jaw as the input: equal modulo π (±π/2 are one angle; float rounding picks either end)
    diff = torch.remainder(back[:, 5] - grasps[:, 5] + math.pi / 2, math.pi) - math.pi / 2
    assert diff.abs().max() < 1e-5


def test_depth_classes_cover_the_range_and_clamp_outside():
    coder = GraspCoder("classification", bins=4, bin_range=(0.4, 0.6))
    d = torch.tensor([0.1, 0.4, 0.449, 0.451, 0.599, 0.9])
    assert coder.depth_class(d).tolist() == [0, 0, 0, 1, 3, 3]
    torch.testing.assert_close(coder.bin_centres(), torch.tensor([0.425, 0.475, 0.525, 0.575]))


def test_sample_depth_uses_the_nearest_pixel_and_clamps():
    depth = torch.arange(12.0).reshape(3, 4)
    u = torch.tensor([0.0, 1.4, 1.6, -5.0, 10.0])
    v = torch.tensor([0.0, 0.0, 1.0, 2.0, 9.0])
    assert sample_depth(depth, u, v).tolist() == [0.0, 1.0, 6.0, 8.0, 11.0]


def test_bad_settings_are_config_errors():
    with pytest.raises(ConfigError, match="regression, classification, center"):
        GraspCoder("bins")
    with pytest.raises(ConfigError, match="7 positive"):
        GraspCoder(stds=(1, 1))
    with pytest.raises(ConfigError, match="max > min"):
        GraspCoder("classification", bin_range=(0.7, 0.3))
    with pytest.raises(ConfigError, match="logits"):
        GraspCoder("classification").decode(torch.zeros(1, 6), torch.tensor([[0.0, 0, 5, 5]]), torch.zeros(1))
