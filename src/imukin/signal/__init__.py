"""Signal conditioning: zero-phase low-pass, resampling, multi-sensor synchronisation, gap filling,
unit checks.

Time is on axis 0; vectors (N,3), quaternions (N,4) [w,x,y,z]; SI units
(acc m/s^2, gyr rad/s, mag uT). Missing samples are NaN: they are reported,
never bridged silently (only :func:`fill_gaps` interpolates, up to ``max_gap_s``).
"""

from imukin.signal.filters import frequency_response, lowpass, min_samples, smooth_quaternions
from imukin.signal.gaps import Gap, GapFillResult, fill_gaps
from imukin.signal.resample import Resampled, resample_quaternions, resample_table, resample_vectors
from imukin.signal.sync import DroppedSamples, SyncResult, packet_gaps, synchronise, unwrap_counter
from imukin.signal.units import UnitCheck, UnitReport, check_units

__all__ = [
    "lowpass", "smooth_quaternions", "frequency_response", "min_samples",
    "resample_vectors", "resample_quaternions", "resample_table", "Resampled",
    "synchronise", "packet_gaps", "unwrap_counter", "SyncResult", "DroppedSamples",
    "fill_gaps", "GapFillResult", "Gap",
    "check_units", "UnitReport", "UnitCheck",
]
