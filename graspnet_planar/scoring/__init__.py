"""Scoring engines for 6-DoF parallel-jaw grasps.

* :mod:`~graspnet_planar.scoring.collision` — is the gripper in collision, is its closing region
  empty? (exact mesh backend with python-fcl; graspnetAPI's point model)
* :mod:`~graspnet_planar.scoring.force_closure` — jaw contacts and the friction coefficient
  (mesh ray casts; :mod:`~graspnet_planar.scoring.sdf`, dex-net's march on a signed-distance grid)
* :mod:`~graspnet_planar.scoring.contacts` — the two-contact antipodal test both finders share
* :mod:`~graspnet_planar.scoring.scene` — posed meshes and the table

Heavy libraries (fcl, open3d, scipy) are imported by the engines when they are built.
"""
