"""Score-aware assignment and sampling (hand-made cases) and GPN proposals."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from torchvision.ops import box_iou  # noqa: E402

from graspnet_planar.errors import ConfigError  # noqa: E402
from model_zoo.dgcan import gpn as gpn_module  # noqa: E402
from model_zoo.dgcan.gpn import GraspProposalNetwork, assign, overlapping_pairs, sample  # noqa: E402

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


def dense_assign(boxes, gt, scores, *, pos_iou, neg_iou, min_pos_iou=0.0, low_quality=False):
    """The rule on the whole N x G IoU matrix, one box at a time: the reference for :func:`assign`."""
    iou = box_iou(boxes, gt).to(torch.float32)
    max_iou = iou.max(dim=1).values
    gt_max = iou.max(dim=0).values
    label, matched = [], []
    for i in range(len(boxes)):
        cand = [
            j
            for j in range(len(gt))
            if iou[i, j] > pos_iou
            or (low_quality and gt_max[j] > 0 and gt_max[j] >= min_pos_iou and iou[i, j] == gt_max[j])
        ]
        if cand:
            top = max(scores[j] for j in cand)
            ties = [j for j in cand if scores[j] == top]
            best = max(iou[i, j] for j in ties)
            label.append(1)
            matched.append(min(j for j in ties if iou[i, j] == best))
        else:
            label.append(0 if max_iou[i] < neg_iou else -1)
            matched.append(-1)
    return label, matched, max_iou


def random_boxes(n, g, *, size, grid):
    """Boxes with integer corners on a small grid (many equal IoUs and scores), some of zero width."""
    xy = torch.randint(0, grid, (n, 2), generator=g).float()
    wh = torch.randint(0, size, (n, 2), generator=g).float()
    wh[:, 1] = wh[:, 1].clamp(min=1)  # positive area for some, zero width for others
    return torch.cat([xy, xy + wh], dim=1)


@pytest.mark.parametrize("low_quality", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_assignment_on_overlapping_pairs_equals_the_dense_rule(low_quality, seed):
    g = torch.Generator().manual_seed(seed)
    anchors = random_boxes(120, g, size=8, grid=16)
    anchors[:, 2:] += 1  # anchors have positive area
    gt = random_boxes(60, g, size=8, grid=16)
    scores = torch.randint(1, 4, (60,), generator=g).float() / 4
    label, matched, max_iou = dense_assign(anchors, gt, scores, pos_iou=0.5, neg_iou=0.3, min_pos_iou=0.2,
                                           low_quality=low_quality)  # fmt: skip
    a = assign(anchors, gt, scores, pos_iou=0.5, neg_iou=0.3, min_pos_iou=0.2, low_quality=low_quality)
    assert a.label.tolist() == label
    assert a.matched.tolist() == matched
    assert torch.equal(a.max_iou, max_iou)
    assert 10 < sum(v == 1 for v in label) < 110 and -1 in label and 0 in label, label


def test_overlapping_pairs_are_exactly_the_pairs_of_positive_intersection():
    g = torch.Generator().manual_seed(5)
    xy = torch.rand(500, 2, generator=g) * 300
    boxes_ = torch.cat([xy, xy + torch.rand(500, 2, generator=g) * 40], dim=1)
    xy = torch.rand(700, 2, generator=g) * 300
    gt = torch.cat([xy, xy + torch.rand(700, 2, generator=g) * 80], dim=1)
    ia, ib = overlapping_pairs(boxes_, gt)
    dense = torch.nonzero(box_iou(boxes_, gt) > 0)
    got = sorted(zip(ia.tolist(), ib.tolist(), strict=True))
    assert got == sorted(map(tuple, dense.tolist()))
    assert len(got) > 1000


def test_assignment_of_a_training_sized_view_equals_the_dense_matrix():
    g = torch.Generator().manual_seed(11)
    xy = torch.rand(2000, 2, generator=g) * torch.tensor([320.0, 180.0])
    anchors = torch.cat([xy, xy + 8 + torch.rand(2000, 2, generator=g) * 56], dim=1)
    xy = torch.rand(3000, 2, generator=g) * torch.tensor([320.0, 180.0])
    gt = torch.cat([xy, xy + 4 + torch.rand(3000, 2, generator=g) * 40], dim=1)
    scores = torch.randint(1, 11, (3000,), generator=g).float() / 10
    iou = box_iou(anchors, gt)
    for low_quality in (False, True):
        a = assign(anchors, gt, scores, pos_iou=0.5, neg_iou=0.3, min_pos_iou=0.2, low_quality=low_quality)
        assert torch.equal(a.max_iou, iou.max(dim=1).values)
        pos = torch.nonzero(a.label == 1).flatten()
        assert pos.numel() > 100
        # each positive took a ground truth over the threshold (or a claim) of the highest score
        if not low_quality:
            over = iou[pos] > 0.5
            best = torch.where(over, scores, -1.0).max(dim=1).values
            assert torch.equal(scores[a.matched[pos]], best)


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
