"""The evaluation protocols, as the benchmark names them.

The one home of the protocol object and its numbers is :mod:`graspnet_planar.protocol`: the label
pipeline judges every label with the protocol the benchmark will score it with
(``rescore.model = "benchmark"``), and the dataset side may not import the benchmark
(``docs/architecture.md``). This module re-exports it, so ``benchmark.protocol`` stays the
benchmark's public name.
"""

from graspnet_planar.protocol import GRASPNET_1BILLION_V1, GRASPNET_PLANAR_V1, PROTOCOLS, Protocol, get_protocol

__all__ = ["GRASPNET_1BILLION_V1", "GRASPNET_PLANAR_V1", "PROTOCOLS", "Protocol", "get_protocol"]
