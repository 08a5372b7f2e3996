"""Kept so ``from benchmark.ground_truth import write_label_submission`` still works.

The label submission writer lives in :mod:`benchmark.label_submission`; a scene's ground truth for
scoring is :class:`benchmark.evaluate.SceneGroundTruth`.
"""

from benchmark.label_submission import write_label_submission

__all__ = ["write_label_submission"]
