"""The GraspNet AP benchmark: submissions, protocols, scoring, reports and leaderboards.

Depends on :mod:`graspnet_planar` (types, scoring engines, the GraspNet layout); nothing in
:mod:`graspnet_planar` depends on it.
"""

__version__ = "0.1.0"
