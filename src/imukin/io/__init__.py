"""Readers and writers: IMU exports, OpenSim tables, OpenSense settings.

Every IMU reader returns an :class:`ImuTable`; coordinate files give a
:class:`MotionTable`; marker files (.trc, .c3d) a :class:`MarkerTable`. Bad input raises :class:`imukin.InputError` naming the
file, line or sensor.
"""

from imukin.io.files import atomic_write, atomic_write_text
from imukin.io.table import ImuTable, MotionTable, SensorData
from imukin.io.storage import read_sto, write_sto, read_mot, write_mot, read_vec3_sto, write_vec3_sto
from imukin.io.xsens import read_xsens, read_xsens_mapping, read_xsens_trial, XsensMapping
from imukin.io.apdm import read_apdm, read_apdm_mapping, read_apdm_trial, ApdmMapping
from imukin.io.csv import read_csv, write_csv
from imukin.io.delsys import read_delsys
from imukin.io.markers import (MarkerTable, AnalogData, MarkerEvent, read_trc, write_trc, read_c3d,
                                read_markers)
from imukin.io.inspect import inspect_file, InspectReport

__all__ = ["atomic_write", "atomic_write_text", "ImuTable", "MotionTable", "SensorData", "read_sto", "write_sto", "read_mot", "write_mot",
           "read_vec3_sto", "write_vec3_sto", "read_xsens", "read_xsens_mapping", "read_xsens_trial",
           "XsensMapping", "read_apdm", "read_apdm_mapping", "read_apdm_trial", "ApdmMapping", "read_delsys", "read_csv", "write_csv", "inspect_file", "InspectReport",
           "MarkerTable", "AnalogData", "MarkerEvent", "read_trc", "write_trc", "read_c3d", "read_markers"]
