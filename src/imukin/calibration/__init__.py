"""Sensor-to-segment calibration (static pose, OpenSense IMUPlacer semantics, heading)."""

from imukin.calibration.placer import (CalibrationSettings, Calibration, calibrate, heading_rotation,
                                      average_quaternions, apply_calibration)

__all__ = ["CalibrationSettings", "Calibration", "calibrate", "heading_rotation", "average_quaternions",
           "apply_calibration"]
from imukin.calibration.heading import (HeadingRefinement, refine_heading, SensorHeadingRefinement,  # noqa: E402
                                       refine_sensor_headings)

__all__ += ["HeadingRefinement", "refine_heading", "SensorHeadingRefinement", "refine_sensor_headings"]
from imukin.calibration.functional import FunctionalAxes, functional_axes  # noqa: E402
from imukin.calibration.refine import (RefineSettings, MovementRefinement, SensorRefinement,  # noqa: E402
                                      refine_mountings)

__all__ += ["FunctionalAxes", "functional_axes", "RefineSettings", "MovementRefinement", "SensorRefinement",
            "refine_mountings"]
