"""Kinematic models: OpenSim .osim loading, forward kinematics, writing calibrated models."""

from imukin.model.elements import Coordinate, Coupler, Marker
from imukin.model.tree import Model
from imukin.model.osim import load_marker_set, load_osim

__all__ = ["Model", "Coordinate", "Coupler", "Marker", "load_osim", "load_marker_set"]
from imukin.model.writer import write_calibrated_osim, read_calibration_record, write_osim_with_frames  # noqa: E402

__all__ += ["write_calibrated_osim", "read_calibration_record", "write_osim_with_frames"]
from imukin.model.describe import ModelReport, describe_model  # noqa: E402

__all__ += ["ModelReport", "describe_model"]
