"""The HTML report of a trial (``imukin report``): joint angles with limits and gait cycles, the IK fit's
orientation errors, the calibration, validation against a reference, provenance, and the model moving in 3-D.

One self-contained file (plotly.js and the page's script and style inlined from the installed packages): it
opens offline. See docs/report.md.
"""

from imukin.report.build import Report, build_report, motion_q, write_report
from imukin.report.gait import GaitCycles, gait_cycles, heel_strikes
from imukin.report.inputs import ReportInputs, find_results
from imukin.report.skeleton import Skeleton, skeleton

__all__ = ["Report", "ReportInputs", "build_report", "write_report", "find_results", "motion_q", "gait_cycles",
           "heel_strikes", "GaitCycles", "skeleton", "Skeleton"]
