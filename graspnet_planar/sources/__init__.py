"""Dataset sources. :mod:`graspnet_planar.sources.graspnet` is the only module that knows the
GraspNet-1Billion paths and file formats."""
