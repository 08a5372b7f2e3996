"""Baseline models of the zoo (GG-CNN2, GR-ConvNet, Chu et al.); each module holds one builder."""
