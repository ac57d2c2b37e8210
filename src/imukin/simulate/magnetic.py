"""Magnetic field models for the IMU simulator: the earth's field plus local disturbances.

Frame and units. Fields are vectors in OpenSim ground [uT]: **+X is true north, +Y up, +Z east**
(north x up = east, so the frame is right-handed). With a declination of 0, +X is also magnetic
north. Positions are in ground [m]; the floor is the plane ``y = floor_height_m``.

* :class:`EarthField`: magnitude B [uT] (default 50), dip / inclination I [deg] (default 60,
  positive = the field points below the horizon, as in the northern hemisphere) and declination
  D [deg] (default 0, positive = magnetic north east of true north)::

      b_earth = B * (cos I cos D, -sin I, cos I sin D)

* :class:`FloorDisturbance`: a field perturbation near the floor (steel reinforcement, floor
  plates), ``amplitude_uT * exp(-h / decay_m) * m(x, z)`` with ``h`` the height above the floor
  (clamped at 0) and ``m`` 1, or ``cos(2 pi s / wavelength_m + phase_rad)`` along the horizontal
  direction ``along`` (a rebar grid seen by a walker). The default amplitude is horizontal and
  across the earth's horizontal field, which is what turns the heading.
* :class:`DipoleDisturbance`: a magnetised object (a point dipole of moment m [A m^2] at a
  position): ``b = mu0/(4 pi) * (3 r_hat (m . r_hat) - m) / r^3``, with mu0/(4 pi) = 0.1 uT m^3 /
  (A m^2). :meth:`DipoleDisturbance.ferromagnetic_sphere` gives the moment a soft-iron sphere
  of radius a takes in the earth's field, ``m = 4 pi a^3 / mu0 * (mu_r - 1)/(mu_r + 2) * b_earth``.

Heading versus inclination. For a small perturbation d (north, down and east components d_N,
d_V, d_E) the heading turns by d_E / (B cos I) and the inclination by (d_V cos I - d_N sin I) / B:
the heading is 1 / cos I times as sensitive (twice at I = 60 deg), and a perturbation across the
horizontal field - floor reinforcement, a steel plate, beam or cabinet magnetised along the
floor - turns almost only the heading: 10 uT across 50 uT at 60 deg dip gives 21.8 deg of heading
and 1.9 deg of inclination. :func:`heading_deg` and :func:`inclination_deg` measure both. (An
induced dipole alone, magnetised along the earth's field, mostly changes the magnitude and the
inclination instead; give real objects their remanent, horizontal moment.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from imukin.errors import InputError

__all__ = ["EarthField", "FloorDisturbance", "DipoleDisturbance", "MagneticField", "heading_deg",
           "inclination_deg", "MU0_4PI_UT"]

#: mu0 / (4 pi) in uT m^3 / (A m^2): b [uT] = MU0_4PI_UT * m [A m^2] / r^3 [m^3]
MU0_4PI_UT = 0.1


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"{what} must be 3 finite numbers, got {v!r}")
    return a


def _finite(x, what: str, positive: bool = False) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {x!r}") from None
    if not np.isfinite(x) or (positive and x <= 0):
        raise InputError(f"{what} must be a {'positive' if positive else 'finite'} number, got {x!r}")
    return x


@dataclass
class EarthField:
    """The earth's field: magnitude [uT], dip (inclination) [deg, + downward], declination [deg, + east]."""

    magnitude_uT: float = 50.0
    dip_deg: float = 60.0
    declination_deg: float = 0.0

    def __post_init__(self):
        self.magnitude_uT = _finite(self.magnitude_uT, "earth field magnitude_uT")
        if self.magnitude_uT < 0:
            raise InputError(f"earth field magnitude_uT must be >= 0, got {self.magnitude_uT}")
        self.dip_deg = _finite(self.dip_deg, "dip_deg")
        if abs(self.dip_deg) > 90:
            raise InputError(f"dip_deg must be within -90..90, got {self.dip_deg}")
        self.declination_deg = _finite(self.declination_deg, "declination_deg")

    def vector(self) -> np.ndarray:
        """(3,) field in ground [uT] (+X north, +Y up, +Z east)."""
        i, d = np.radians(self.dip_deg), np.radians(self.declination_deg)
        return self.magnitude_uT * np.array([np.cos(i) * np.cos(d), -np.sin(i), np.cos(i) * np.sin(d)])


@dataclass
class FloorDisturbance:
    """Perturbation near the floor: ``amplitude_uT * exp(-height / decay_m) * modulation``.

    amplitude_uT: (3,) vector in ground at floor level [uT] (default 12 uT towards +Z, i.e. east,
    across a north-pointing horizontal field); decay_m: e-folding height [m]; floor_height_m:
    the floor's y [m]; wavelength_m: None for a uniform floor, else the field is modulated by
    cos(2 pi s / wavelength_m + phase_rad), s the position along the horizontal unit direction
    ``along`` (x, z) in ground.
    """

    amplitude_uT: tuple = (0.0, 0.0, 12.0)
    decay_m: float = 0.3
    floor_height_m: float = 0.0
    wavelength_m: float | None = None
    phase_rad: float = 0.0
    along: tuple = (1.0, 0.0)

    def __post_init__(self):
        self.amplitude_uT = tuple(_vec3(self.amplitude_uT, "floor disturbance amplitude_uT"))
        self.decay_m = _finite(self.decay_m, "floor disturbance decay_m", positive=True)
        self.floor_height_m = _finite(self.floor_height_m, "floor_height_m")
        if self.wavelength_m is not None:
            self.wavelength_m = _finite(self.wavelength_m, "floor disturbance wavelength_m", positive=True)
        self.phase_rad = _finite(self.phase_rad, "phase_rad")
        a = np.asarray(self.along, float)
        if a.shape != (2,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0:
            raise InputError(f"floor disturbance 'along' must be a non-zero horizontal direction (x, z), got "
                             f"{self.along!r}")
        self.along = tuple(a / np.linalg.norm(a))

    def field(self, p_m: np.ndarray) -> np.ndarray:
        """(N, 3) perturbation [uT] at positions (N, 3) [m] in ground."""
        p = np.atleast_2d(np.asarray(p_m, float))
        h = np.maximum(p[:, 1] - self.floor_height_m, 0.0)
        s = np.exp(-h / self.decay_m)
        if self.wavelength_m is not None:
            along = p[:, 0] * self.along[0] + p[:, 2] * self.along[1]
            s = s * np.cos(2 * np.pi * along / self.wavelength_m + self.phase_rad)
        return s[:, None] * np.asarray(self.amplitude_uT)[None, :]


@dataclass
class DipoleDisturbance:
    """A magnetised (ferromagnetic) object as a point dipole: position [m] and moment [A m^2] in ground.

    Within ``core_radius_m`` of the centre the field is evaluated at that distance (the object is
    not a point; this keeps the field finite).
    """

    position_m: tuple = (1.0, 0.8, 0.6)
    moment_Am2: tuple = (0.0, 0.0, 1.0)
    core_radius_m: float = 0.05

    def __post_init__(self):
        self.position_m = tuple(_vec3(self.position_m, "dipole position_m"))
        self.moment_Am2 = tuple(_vec3(self.moment_Am2, "dipole moment_Am2"))
        self.core_radius_m = _finite(self.core_radius_m, "dipole core_radius_m", positive=True)

    @classmethod
    def ferromagnetic_sphere(cls, position_m, radius_m: float, earth: EarthField | None = None,
                             relative_permeability: float = np.inf) -> "DipoleDisturbance":
        """The dipole a soft-iron sphere (radius [m], relative permeability) takes in the earth's field."""
        radius_m = _finite(radius_m, "sphere radius_m", positive=True)
        b = (earth or EarthField()).vector()  # uT
        mu = float(relative_permeability)
        k = 1.0 if not np.isfinite(mu) else (mu - 1.0) / (mu + 2.0)
        # m = 4 pi a^3 / mu0 * k * B  ->  with B in uT and MU0_4PI_UT = mu0/(4 pi) in uT m^3/(A m^2)
        moment = radius_m ** 3 * k * b / MU0_4PI_UT
        return cls(position_m=position_m, moment_Am2=tuple(moment), core_radius_m=radius_m)

    def field(self, p_m: np.ndarray) -> np.ndarray:
        p = np.atleast_2d(np.asarray(p_m, float))
        r = p - np.asarray(self.position_m)[None, :]
        d = np.linalg.norm(r, axis=1)
        dd = np.maximum(d, self.core_radius_m)
        rhat = np.where(d[:, None] > 0, r / np.where(d > 0, d, 1.0)[:, None], np.array([0.0, 1.0, 0.0]))
        m = np.asarray(self.moment_Am2)
        return MU0_4PI_UT * (3 * rhat * (rhat @ m)[:, None] - m[None, :]) / dd[:, None] ** 3


@dataclass
class MagneticField:
    """Earth field plus disturbances (FloorDisturbance, DipoleDisturbance or any object with ``field(p)``)."""

    earth: EarthField = field(default_factory=EarthField)
    disturbances: tuple = ()

    def __post_init__(self):
        self.disturbances = tuple(self.disturbances)
        for d in self.disturbances:
            if not callable(getattr(d, "field", None)):
                raise InputError(f"magnetic disturbance {d!r} has no field(p) method")

    def at(self, p_m: np.ndarray) -> np.ndarray:
        """(N, 3) field [uT] in ground at positions (N, 3) [m]."""
        p = np.atleast_2d(np.asarray(p_m, float))
        b = np.broadcast_to(self.earth.vector(), p.shape).copy()
        for d in self.disturbances:
            b += d.field(p)
        return b


def heading_deg(b_ground: np.ndarray) -> np.ndarray:
    """Heading [deg] of the horizontal field, from +X (north) towards +Z (east). (..., 3) -> (...)."""
    b = np.asarray(b_ground, float)
    return np.degrees(np.arctan2(b[..., 2], b[..., 0]))


def inclination_deg(b_ground: np.ndarray) -> np.ndarray:
    """Inclination [deg] of the field below the horizontal (+ = pointing down). (..., 3) -> (...)."""
    b = np.asarray(b_ground, float)
    return np.degrees(np.arctan2(-b[..., 1], np.hypot(b[..., 0], b[..., 2])))
