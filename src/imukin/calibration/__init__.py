"""Sensor-to-segment calibration (static pose, OpenSense IMUPlacer semantics, heading)."""

from imukin.calibration.placer import CalibrationSettings, Calibration, calibrate, heading_rotation, average_quaternions

__all__ = ["CalibrationSettings", "Calibration", "calibrate", "heading_rotation", "average_quaternions"]
