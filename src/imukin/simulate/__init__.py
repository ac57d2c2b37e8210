"""Synthetic data with a known truth: a built-in model, a gait generator, and the IMU
orientations they imply (``lower_limb_osim``, ``walking``, ``simulate_orientations``)."""

from imukin.simulate.builtin import lower_limb_osim, write_lower_limb_osim
from imukin.simulate.gait import GaitParams, static_pose, trial, walking
from imukin.simulate.orientations import simulate_orientations

__all__ = ["lower_limb_osim", "write_lower_limb_osim", "GaitParams", "walking", "static_pose", "trial",
           "simulate_orientations"]
