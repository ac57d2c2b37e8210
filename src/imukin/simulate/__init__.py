"""Synthetic data with a known truth: a built-in model, a gait generator, and the IMU
orientations they imply (``lower_limb_osim``, ``walking``, ``simulate_orientations``)."""

from imukin.simulate.builtin import lower_limb_osim, write_lower_limb_osim
from imukin.simulate.gait import GaitParams, static_pose, trial, walking
from imukin.simulate.orientations import simulate_orientations

__all__ = ["lower_limb_osim", "write_lower_limb_osim", "GaitParams", "walking", "static_pose", "trial",
           "simulate_orientations"]

# the TM5-900 robot arm and its trials; more lower-limb movements
from imukin.simulate.robot import (multi_joint_trial, robot_protocol, robot_trial, tm5_900_osim,  # noqa: E402
                                   write_tm5_900_osim)
from imukin.simulate.movements import SitToStandParams, sit_to_stand, static_pose_20s  # noqa: E402

__all__ += ["tm5_900_osim", "write_tm5_900_osim", "robot_trial", "robot_protocol", "multi_joint_trial",
            "SitToStandParams", "sit_to_stand", "static_pose_20s"]
