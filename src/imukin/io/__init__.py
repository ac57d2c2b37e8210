"""Readers and writers: IMU exports, OpenSim tables, OpenSense settings.

Every IMU reader returns an :class:`ImuTable`; coordinate files give a
:class:`MotionTable`. Bad input raises :class:`imukin.InputError` naming the
file, line or sensor.
"""

from imukin.io.table import ImuTable, MotionTable, SensorData
from imukin.io.storage import read_sto, write_sto, read_mot, write_mot, read_vec3_sto, write_vec3_sto

__all__ = ["ImuTable", "MotionTable", "SensorData", "read_sto", "write_sto", "read_mot", "write_mot",
           "read_vec3_sto", "write_vec3_sto"]
