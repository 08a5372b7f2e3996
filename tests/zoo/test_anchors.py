"""GPN anchors and the box coder on hand-made cases."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from graspnet_planar.errors import ConfigError  # noqa: E402
from model_zoo.dgcan.anchors import (  # noqa: E402
    base_anchors,
    decode_boxes,
    encode_boxes,
    grid_anchors,
    inside_image,
)


def test_base_anchors_have_the_size_as_area_and_ratio_h_over_w():
    a = base_anchors([32, 64], [0.5, 1.0, 2.0])
    assert a.shape == (6, 4)
    w, h = a[:, 2] - a[:, 0], a[:, 3] - a[:, 1]
    torch.testing.assert_close(w * h, torch.tensor([32.0**2] * 3 + [64.0**2] * 3))
    torch.testing.assert_close(h / w, torch.tensor([0.5, 1.0, 2.0, 0.5, 1.0, 2.0]))
    # size-major order, centred on the origin
    torch.testing.assert_close(a[1], torch.tensor([-16.0, -16.0, 16.0, 16.0]))
    torch.testing.assert_close(a[:, :2] + a[:, 2:], torch.zeros(6, 2))
    # ratio 0.5 is a wide box: 32/√0.5 = 45.25 px wide, 22.6 px high
    assert w[0].item() == pytest.approx(32 / math.sqrt(0.5))


def test_grid_anchors_sit_at_feature_cell_centres_in_row_column_anchor_order():
    anchors = grid_anchors((2, 3), 16, [32], [1.0, 2.0])
    assert anchors.shape == (2 * 3 * 2, 4)
    centres = 0.5 * (anchors[:, :2] + anchors[:, 2:])
    # cell (row 0, col 0) covers pixels 0..15: centre 7.5; anchors of one cell are adjacent
    torch.testing.assert_close(centres[0], torch.tensor([7.5, 7.5]))
    torch.testing.assert_close(centres[1], torch.tensor([7.5, 7.5]))
    torch.testing.assert_close(centres[2], torch.tensor([23.5, 7.5]))  # next column
    torch.testing.assert_close(centres[6], torch.tensor([7.5, 23.5]))  # next row
    torch.testing.assert_close(anchors[0], torch.tensor([-8.5, -8.5, 23.5, 23.5]))


def test_inside_image_border_rule():
    boxes = torch.tensor([[-0.5, -0.5, 9.5, 9.5], [-1.0, 0, 5, 5], [0, 0, 9.6, 5]])
    assert inside_image(boxes, (10, 10), 0).tolist() == [True, False, False]
    assert inside_image(boxes, (10, 10), 1).tolist() == [True, True, True]
    assert inside_image(boxes, (10, 10), -1).tolist() == [True, True, True]


def test_box_coder_hand_made_and_round_trip():
    ref = torch.tensor([[0.0, 0.0, 10.0, 20.0]])
    target = torch.tensor([[5.0, 0.0, 15.0, 40.0]])  # shifted by half a width, twice as high
    deltas = encode_boxes(ref, target)
    torch.testing.assert_close(deltas, torch.tensor([[0.5, 0.5, 0.0, math.log(2.0)]]))
    torch.testing.assert_close(decode_boxes(ref, deltas), target)
    g = torch.Generator().manual_seed(0)
    ref = torch.rand(100, 2, generator=g) * 100
    ref = torch.cat([ref, ref + 1 + torch.rand(100, 2, generator=g) * 50], dim=1)
    target = torch.rand(100, 2, generator=g) * 100
    target = torch.cat([target, target + 1 + torch.rand(100, 2, generator=g) * 50], dim=1)
    torch.testing.assert_close(decode_boxes(ref, encode_boxes(ref, target)), target, atol=1e-4, rtol=1e-5)


def test_bad_anchor_settings_are_config_errors():
    with pytest.raises(ConfigError, match="positive"):
        base_anchors([32, 0], [1.0])
    with pytest.raises(ConfigError, match="non-empty"):
        base_anchors([], [1.0])
