"""imukin: inertial-sensor motion capture, from IMU recordings to joint angles.

Stages live in subpackages: ``io``, ``signal``, ``fusion``, ``model``,
``calibration``, ``ik``, ``simulate``, ``validate``, ``predict``, ``report``, ``cli``.
Conventions (frames, quaternion order, units): ``docs/conventions.md``.
"""

__version__ = "0.1.0"

from imukin.errors import ImukinError, InputError, ModelError, ConfigError  # noqa: E402

__all__ = ["__version__", "ImukinError", "InputError", "ModelError", "ConfigError"]
