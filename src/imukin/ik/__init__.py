"""Orientation-based inverse kinematics: OpenSense's cost solved exactly (bounded LM), and OpenSense's own
per-frame IPOPT solve reproduced (:class:`OpenSenseIK`, same answers as OpenSim 4.6)."""

from imukin.ik.solver import IKSettings, IKResult, OrientationIK, StreamingIK, solve_orientation_ik
from imukin.ik.assembler import OpenSenseIK, OpenSenseSolverSettings

__all__ = ["IKSettings", "IKResult", "OrientationIK", "StreamingIK", "solve_orientation_ik", "OpenSenseIK",
           "OpenSenseSolverSettings"]
