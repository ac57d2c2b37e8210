"""Orientation-based inverse kinematics (OpenSense's cost, exact bounded LM solver)."""

from imukin.ik.solver import IKSettings, IKResult, OrientationIK, StreamingIK, solve_orientation_ik

__all__ = ["IKSettings", "IKResult", "OrientationIK", "StreamingIK", "solve_orientation_ik"]
