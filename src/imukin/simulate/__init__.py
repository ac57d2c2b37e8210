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

# IMU signal simulator: virtual IMUs, sensor error models, magnetic fields, vendor-format writers
from imukin.simulate.imu import SimulatedTrial, SimulationSettings, VirtualImu, simulate_imu
from imukin.simulate.magnetic import DipoleDisturbance, EarthField, FloorDisturbance, MagneticField
from imukin.simulate.noise import (PRESETS as NOISE_PRESETS, NoiseModel, SoftTissueArtefact, TriadErrorModel,
                                   noise_preset)
from imukin.simulate.writers import write_apdm, write_sto_set, write_trial, write_xsens

__all__ += ["SimulatedTrial", "SimulationSettings", "VirtualImu", "simulate_imu", "DipoleDisturbance", "EarthField",
            "FloorDisturbance", "MagneticField", "NOISE_PRESETS", "NoiseModel", "SoftTissueArtefact",
            "TriadErrorModel", "noise_preset", "write_apdm", "write_sto_set", "write_trial", "write_xsens"]
