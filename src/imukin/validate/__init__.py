"""Validation against known truth: BROAD's orientation-error definition (:mod:`~imukin.validate.fusion`), the
robot experiment's statistics (:mod:`~imukin.validate.robot_stats`), and joint angles against a reference
(:func:`compare`, :mod:`~imukin.validate.agreement`; tables and plots in :mod:`~imukin.validate.report`). The
benches themselves are applications: :mod:`imukin.apps.estimator_bench`, :mod:`imukin.apps.robot_bench`,
:mod:`imukin.apps.dual_imu_bench`."""

from imukin.validate.agreement import ComparisonResult, CoordinateStats, compare, read_angle_table  # noqa: E402

__all__ = ["compare", "ComparisonResult", "CoordinateStats", "read_angle_table"]
