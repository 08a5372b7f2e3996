"""Score-aware assignment and sampling (hand-made cases) and GPN proposals."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from graspnet_planar.errors import ConfigError  # noqa: E402
from model_zoo.dgcan import gpn as gpn_module  # noqa: E402
from model_zoo.dgcan.gpn import GraspProposalNetwork, assign, sample  # noqa: E402

B = torch.tensor


def boxes(*rows):
    return torch.tensor(rows, dtype=torch.float32)


# anchors and ground truths with IoUs worked out by hand
ANCHORS = boxes(
    [0, 0, 10, 10],  # 0
    [100, 100, 110, 110],  # 1: far from everything → negative
    [0, 0, 10, 5],  # 2: best IoU 50/90 (gt 1) → ignored at (0.7, 0.3)
    [50, 0, 60, 10],  # 3
)
GT = boxes(
    [0, 0, 10, 10],  # 0: IoU 1 with anchor 0
    [0, 0, 10, 9],  # 1: IoU 0.9 with anchor 0
    [0, 0, 9, 10],  # 2: IoU 0.9 with anchor 0
    [50, 0, 60, 8],  # 3: IoU 0.8 with anchor 3
)


def test_score_aware_assignment_takes_the_highest_score_over_the_threshold():
    scores = B([0.2, 0.9, 0.9, 0.5])
    a = assign(ANCHORS, GT, scores, pos_iou=0.7, neg_iou=0.3)
    assert a.label.tolist() == [1, 0, -1, 1]
    # anchor 0: gts 0, 1, 2 are over 0.7; 1 and 2 tie on score 0.9 with the same IoU → first of them
    assert a.matched.tolist() == [1, -1, -1, 3]
    torch.testing.assert_close(a.max_iou, B([1.0, 0.0, 5 / 9, 0.8]))
    # the plain rule takes the highest IoU instead
    plain = assign(ANCHORS, GT, None, pos_iou=0.7, neg_iou=0.3, score_aware=False)
    assert plain.matched.tolist() == [0, -1, -1, 3]


def test_score_ties_are_broken_by_iou():
    gt = boxes([0, 0, 10, 9], [0, 0, 10, 8], [0, 0, 10, 10])  # IoU 0.9, 0.8, 1.0 with anchor 0
    a = assign(ANCHORS[:1], gt, B([0.5, 0.5, 0.4]), pos_iou=0.7, neg_iou=0.3)
    assert a.matched.tolist() == [0]


def test_threshold_is_strict():
    a = assign(ANCHORS[2:3], GT[:1], B([1.0]), pos_iou=0.5, neg_iou=0.5)
    assert a.label.tolist() == [-1]  # IoU exactly 0.5 is neither over the positive nor under the negative one


def test_low_quality_matches_claim_the_best_anchor_of_each_ground_truth():
    anchors = boxes([0, 0, 10, 10], [0, 0, 20, 20], [40, 0, 50, 10])
    gt = boxes([0, 0, 10, 20], [42, 0, 52, 10])  # IoU 0.5 with anchors 0 and 1; 8/12 with anchor 2
    scores = B([0.3, 0.6])
    a = assign(anchors, gt, scores, pos_iou=0.7, neg_iou=0.3, min_pos_iou=0.5, low_quality=True)
    # gt 0's best IoU (0.5) is reached by anchors 0 and 1: both claimed; gt 1's best is anchor 2
    assert a.label.tolist() == [1, 1, 1]
    assert a.matched.tolist() == [0, 0, 1]
    # under min_pos_iou nothing is claimed
    strict = assign(anchors, gt, scores, pos_iou=0.7, neg_iou=0.3, min_pos_iou=0.7, low_quality=True)
    assert strict.label.tolist() == [-1, -1, -1]


def test_low_quality_claims_compete_by_score():
    anchors = boxes([0, 0, 10, 10], [100, 100, 101, 101])
    gt = boxes([0, 0, 10, 6], [0, 0, 6, 10])  # both IoU 0.6 with anchor 0, which is each one's best
    a = assign(anchors, gt, B([0.2, 0.8]), pos_iou=0.7, neg_iou=0.3, min_pos_iou=0.5, low_quality=True)
    assert a.matched.tolist() == [1, -1]
    assert a.label.tolist() == [1, 0]


def test_chunked_assignment_equals_one_piece(monkeypatch):
    g = torch.Generator().manual_seed(3)
    xy = torch.rand(300, 2, generator=g) * 100
    anchors = torch.cat([xy, xy + 5 + torch.rand(300, 2, generator=g) * 30], dim=1)
    xy = torch.rand(40, 2, generator=g) * 100
    gt = torch.cat([xy, xy + 5 + torch.rand(40, 2, generator=g) * 30], dim=1)
    scores = torch.randint(1, 11, (40,), generator=g).float() / 10
    whole = assign(anchors, gt, scores, pos_iou=0.5, neg_iou=0.3, min_pos_iou=0.2, low_quality=True)
    monkeypatch.setattr(gpn_module, "_CHUNK_ELEMENTS", 40 * 7)  # 7 anchors per chunk
    pieces = assign(anchors, gt, scores, pos_iou=0.5, neg_iou=0.3, min_pos_iou=0.2, low_quality=True)
    assert torch.equal(whole.label, pieces.label)
    assert torch.equal(whole.matched, pieces.matched)
    assert whole.label.eq(1).sum() > 10


def test_no_ground_truth_makes_every_box_negative():
    a = assign(ANCHORS, GT[:0], B([]), pos_iou=0.7, neg_iou=0.3, low_quality=True)
    assert a.label.tolist() == [0, 0, 0, 0]
    assert a.matched.tolist() == [-1, -1, -1, -1]


def test_score_aware_needs_scores():
    with pytest.raises(ConfigError, match="score"):
        assign(ANCHORS, GT, None, pos_iou=0.7, neg_iou=0.3)


def test_sampling_respects_the_positive_share_and_the_total():
    label = torch.tensor([1] * 30 + [0] * 100 + [-1] * 20)
    g = torch.Generator().manual_seed(0)
    pos, neg = sample(label, 40, 0.25, generator=g)
    assert pos.numel() == 10 and neg.numel() == 30
    assert label[pos].eq(1).all() and label[neg].eq(0).all()
    assert len(set(pos.tolist())) == 10
    # few positives: negatives fill the rest
    pos, neg = sample(torch.tensor([1, 0, 0, 0, 0, 0]), 4, 0.5, generator=g)
    assert pos.tolist() == [0] and neg.numel() == 3


def test_gpn_proposals_are_clipped_and_losses_finite():
    torch.manual_seed(0)
    gpn = GraspProposalNetwork(8, anchor_sizes=(16, 32), samples=32, train_post_nms=50, test_post_nms=20)
    feats = torch.randn(2, 8, 4, 6)
    gt = [boxes([10, 10, 40, 30], [50, 20, 80, 50]), boxes([0, 0, 20, 20])]
    scores = [B([0.5, 0.9]), B([0.3])]
    proposals, losses = gpn(feats, (60, 90), gt, scores)
    assert set(losses) == {"gpn_cls", "gpn_reg"}
    assert all(torch.isfinite(v) for v in losses.values())
    losses["gpn_cls"].backward()
    assert gpn.head.cls.weight.grad is not None
    assert len(proposals) == 2 and all(p.shape[1] == 4 and p.shape[0] <= 50 for p in proposals)
    for p in proposals:
        assert (p[:, 0] >= -0.5).all() and (p[:, 2] <= 89.5).all() and (p[:, 3] <= 59.5).all()
        assert not p.requires_grad
    gpn.eval()
    proposals, losses = gpn(feats, (60, 90))
    assert losses == {} and all(p.shape[0] <= 20 for p in proposals)
