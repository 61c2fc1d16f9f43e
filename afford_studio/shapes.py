"""Shape-annotated array types (jaxtyping) for functions that take or return arrays.

``Float[np.ndarray, "n 3"]`` reads "a float numpy array of shape (n, 3)"; named axes that repeat in one
signature must agree (``"b 3 nq"`` and ``"b nq"`` share ``b``). The aliases document shapes at the place a
reader looks first, and are checkable: ``isinstance(x, Points)`` tests shape and dtype, and a test can wrap
a function with ``jaxtyping.jaxtyped(typechecker=...)``. Nothing is checked at run time by default.

Axis names used across the project: ``n`` points, ``b`` batch, ``t`` time / horizon, ``nq`` joints (9:
7 arm joints then 2 fingers), ``h w`` image rows and columns.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Bool, Float, Int

# ---- geometry (numpy, float32 or float64)
Vec3 = Float[np.ndarray, "3"]
Points = Float[np.ndarray, "n 3"]  # a point cloud or any list of 3-d points
Normals = Float[np.ndarray, "n 3"]  # unit vectors, one per point
Rotation = Float[np.ndarray, "3 3"]
Pose = Float[np.ndarray, "4 4"]  # homogeneous transform
QuatWXYZ = Float[np.ndarray, "4"]  # unit quaternion, scalar first, w >= 0
Indices = Int[np.ndarray, "n"]
Mask = Bool[np.ndarray, "n"]

# ---- robot (numpy)
Joints = Float[np.ndarray, "nq"]  # 9 = 7 arm + 2 fingers (afford_studio.robot.panda.NQ)
JointsBatch = Float[np.ndarray, "b nq"]
Positions = Float[np.ndarray, "b 3"]
PositionJacobians = Float[np.ndarray, "b 3 nq"]
Jacobian = Float[np.ndarray, "6 nq"]  # rows vx vy vz wx wy wz
State = Float[np.ndarray, "16"]  # afford_studio.robot.state.STATE_DIM

# ---- images (numpy)
Depth = Float[np.ndarray, "h w"]
Intrinsics = Float[np.ndarray, "3 3"]

__all__ = [
    "Vec3", "Points", "Normals", "Rotation", "Pose", "QuatWXYZ", "Indices", "Mask", "Joints", "JointsBatch",
    "Positions", "PositionJacobians", "Jacobian", "State", "Depth", "Intrinsics",
]
