"""DGCAN (Qin, Ma, Gao, Huang): two ResNet streams fused by Local Cross-modal Attention, a Grasp
Proposal Network and GRoI-Net with grasp-depth regression. The builder is :func:`dgcan`;
``docs/zoo-dgcan.md`` describes the architecture, every option and the paper-vs-code choices."""

from model_zoo.dgcan.model import DGCAN, dgcan

__all__ = ["DGCAN", "dgcan"]
