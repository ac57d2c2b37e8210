"""Sensor error models for the IMU simulator, with presets for typical MEMS units.

Every three-axis sensor (gyroscope, accelerometer, magnetometer) reads

    y_k = C x_k + b0 + b_gm(t_k) + b_rw(t_k) + n_k,      C = (I + diag(s)) (I + M)

with x the true signal in the sensor frame, in SI units U (rad/s, m/s^2) or uT, and the terms
of :class:`TriadErrorModel` (Allan-variance style, IEEE Std 952 conventions):

* ``noise_density`` N [U/sqrt(Hz)]: white noise, per-sample SD ``N * sqrt(rate_hz)`` (the
  Allan deviation of white noise is N / sqrt(tau); angle / velocity random walk).
* ``bias_sd`` [U]: constant (turn-on) bias b0, each axis ~ N(0, bias_sd^2), drawn once.
* ``bias_instability`` [U] with ``bias_correlation_s`` tau_c [s]: an in-run bias drift as a
  first-order Gauss-Markov process of that SD (stationary, starting in its steady state); its
  Allan deviation peaks near 0.62 * bias_instability at tau ~ 1.9 tau_c, the usual stand-in for
  the flicker ("bias instability") floor.
* ``bias_random_walk`` K [U/sqrt(s)] (rate random walk): b_rw starts at 0 and its SD after t
  seconds is K sqrt(t) (Allan deviation K sqrt(tau / 3)).
* ``scale_factor_sd`` [fraction]: per-axis scale error s ~ N(0, sd^2).
* ``misalignment_deg`` [deg]: each off-diagonal element of M ~ N(0, sd^2) (axis misalignment
  and non-orthogonality, small-angle).

:class:`NoiseModel` groups the three triads with ``orientation_noise_deg``, the SD per axis of a
white rotation-vector error on a reported orientation (a crude stand-in for a fusion filter's
output; run imukin's fusion on the raw signals for the real thing). Presets (:data:`PRESETS`):

==================  =====================  =====================  ====================
preset              gyroscope              accelerometer          magnetometer
==================  =====================  =====================  ====================
``none``            -                      -                      -
``mems-consumer``   N 0.01 deg/s/rtHz,     N 150 ug/rtHz, bias    N 0.05 uT/rtHz, bias
                    bias 0.5 deg/s, GM 20  0.1 m/s^2, GM 5 mg,    (hard iron) 1 uT,
                    deg/h, K 1e-4, 1 %,    K 1e-4, 1 %, 1 deg     2 %, 1 deg
                    1 deg
``mems-industrial`` N 0.007 deg/s/rtHz,    N 60 ug/rtHz, bias     N 0.02 uT/rtHz, bias
(Xsens MTi-class)   bias 0.1 deg/s, GM 10  0.02 m/s^2, GM 15 ug,  0.3 uT, 0.5 %,
                    deg/h, K 1e-5, 0.2 %,  K 1e-5, 0.1 %, 0.1     0.1 deg
                    0.1 deg                deg
==================  =====================  =====================  ====================

(K in U/sqrt(s); GM = bias_instability with tau_c 100 s; orientation noise 1.0 / 0.25 deg.)
The values are round numbers of the order that datasheets of each class quote, not any one
part's specification.

Also here: :func:`mounting_error` (a random rotation and offset of the sensor on its segment),
:class:`SoftTissueArtefact` (band-limited, low-frequency relative motion of the sensor on the
segment, with analytic derivatives), and the timing errors :func:`jittered_stamps` and
:func:`packets_kept`. Every draw comes from :func:`rng_for`, a generator keyed by (seed,
sensor name, purpose), so results are deterministic for a seed and one sensor's errors do not
change when another sensor is added.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field, replace

import numpy as np

from imukin.errors import InputError

__all__ = ["TriadErrorModel", "NoiseModel", "TriadErrors", "PRESETS", "noise_preset", "resolve_noise",
           "apply_triad", "draw_triad", "mounting_error", "SoftTissueArtefact", "jittered_stamps",
           "packets_kept", "rng_for", "G0"]

G0 = 9.80665
_DEG = np.pi / 180.0
_UG = 1e-6 * G0


def _nonneg(x, what: str) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be a number, got {x!r}") from None
    if not np.isfinite(x) or x < 0:
        raise InputError(f"{what} must be a non-negative number, got {x!r}")
    return x


@dataclass
class TriadErrorModel:
    """Error model of one three-axis sensor; units U = rad/s (gyro), m/s^2 (acc), uT (mag). See module docstring."""

    noise_density: float = 0.0        # U / sqrt(Hz)
    bias_sd: float = 0.0              # U
    bias_instability: float = 0.0     # U (SD of a Gauss-Markov bias)
    bias_correlation_s: float = 100.0  # s
    bias_random_walk: float = 0.0     # U / sqrt(s)
    scale_factor_sd: float = 0.0      # fraction
    misalignment_deg: float = 0.0     # deg

    def __post_init__(self):
        for name in ("noise_density", "bias_sd", "bias_instability", "bias_random_walk", "scale_factor_sd",
                     "misalignment_deg"):
            setattr(self, name, _nonneg(getattr(self, name), name))
        self.bias_correlation_s = _nonneg(self.bias_correlation_s, "bias_correlation_s")
        if self.bias_instability > 0 and self.bias_correlation_s <= 0:
            raise InputError("bias_correlation_s must be positive when bias_instability is set")

    @property
    def is_zero(self) -> bool:
        return all(getattr(self, n) == 0 for n in ("noise_density", "bias_sd", "bias_instability",
                                                   "bias_random_walk", "scale_factor_sd", "misalignment_deg"))


@dataclass
class NoiseModel:
    """Error models of the three sensors and the SD [deg] of a reported orientation's white error."""

    name: str = "none"
    gyr: TriadErrorModel = field(default_factory=TriadErrorModel)
    acc: TriadErrorModel = field(default_factory=TriadErrorModel)
    mag: TriadErrorModel = field(default_factory=TriadErrorModel)
    orientation_noise_deg: float = 0.0

    def __post_init__(self):
        self.orientation_noise_deg = _nonneg(self.orientation_noise_deg, "orientation_noise_deg")


def _presets() -> dict[str, NoiseModel]:
    consumer = NoiseModel(
        "mems-consumer",
        gyr=TriadErrorModel(noise_density=0.01 * _DEG, bias_sd=0.5 * _DEG, bias_instability=20 * _DEG / 3600,
                            bias_random_walk=1e-4, scale_factor_sd=0.01, misalignment_deg=1.0),
        acc=TriadErrorModel(noise_density=150 * _UG, bias_sd=0.1, bias_instability=5e3 * _UG,
                            bias_random_walk=1e-4, scale_factor_sd=0.01, misalignment_deg=1.0),
        mag=TriadErrorModel(noise_density=0.05, bias_sd=1.0, scale_factor_sd=0.02, misalignment_deg=1.0),
        orientation_noise_deg=1.0)
    industrial = NoiseModel(
        "mems-industrial",
        gyr=TriadErrorModel(noise_density=0.007 * _DEG, bias_sd=0.1 * _DEG, bias_instability=10 * _DEG / 3600,
                            bias_random_walk=1e-5, scale_factor_sd=0.002, misalignment_deg=0.1),
        acc=TriadErrorModel(noise_density=60 * _UG, bias_sd=0.02, bias_instability=15 * _UG,
                            bias_random_walk=1e-5, scale_factor_sd=0.001, misalignment_deg=0.1),
        mag=TriadErrorModel(noise_density=0.02, bias_sd=0.3, scale_factor_sd=0.005, misalignment_deg=0.1),
        orientation_noise_deg=0.25)
    return {"none": NoiseModel("none"), "mems-consumer": consumer, "mems-industrial": industrial}


#: Named noise models (see the module docstring's table).
PRESETS: dict[str, NoiseModel] = _presets()


def noise_preset(name: str) -> NoiseModel:
    """A copy of the preset ``name`` (InputError naming the known presets otherwise)."""
    key = str(name).strip().lower()
    if key not in PRESETS:
        raise InputError(f"unknown noise preset '{name}'", hint="known presets: " + ", ".join(PRESETS))
    p = PRESETS[key]
    return replace(p, gyr=replace(p.gyr), acc=replace(p.acc), mag=replace(p.mag))


def resolve_noise(noise) -> NoiseModel:
    """A NoiseModel from a NoiseModel, a preset name or None ('none')."""
    if noise is None:
        return noise_preset("none")
    if isinstance(noise, NoiseModel):
        return noise
    if isinstance(noise, str):
        return noise_preset(noise)
    raise InputError(f"noise must be a preset name or a NoiseModel, got {type(noise).__name__}")


_PURPOSES = {"gyr": 1, "acc": 2, "mag": 3, "orientation": 4, "mounting": 5, "soft_tissue": 6, "timing": 7}


def rng_for(seed: int, sensor: str, purpose: str) -> np.random.Generator:
    """The random generator of one (seed, sensor, purpose): independent streams, stable across runs."""
    try:
        s = int(seed)
    except (TypeError, ValueError):
        raise InputError(f"seed must be an integer, got {seed!r}") from None
    if s < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    return np.random.default_rng([s, zlib.crc32(str(sensor).encode("utf-8")), _PURPOSES[purpose]])


@dataclass
class TriadErrors:
    """The constants drawn for one sensor: scale (3,), misalignment M (3,3, zero diagonal), bias b0 (3,)."""

    scale: np.ndarray
    misalignment: np.ndarray
    bias: np.ndarray

    @property
    def matrix(self) -> np.ndarray:
        """C = (I + diag(scale)) (I + M)."""
        return (np.eye(3) + np.diag(self.scale)) @ (np.eye(3) + self.misalignment)


def draw_triad(model: TriadErrorModel, rng: np.random.Generator) -> TriadErrors:
    """Draw the constant errors (always three draws each, so streams do not shift with the model)."""
    s = rng.standard_normal(3) * model.scale_factor_sd
    m = rng.standard_normal((3, 3)) * np.radians(model.misalignment_deg)
    np.fill_diagonal(m, 0.0)
    b = rng.standard_normal(3) * model.bias_sd
    return TriadErrors(s, m, b)


def apply_triad(x: np.ndarray, rate_hz: float, model: TriadErrorModel,
                rng: np.random.Generator) -> tuple[np.ndarray, TriadErrors, np.ndarray]:
    """Measured signal of one sensor: (y (N,3), the drawn constants, the time-varying bias (N,3)).

    x: true signal (N,3) sampled at ``rate_hz``; see the module docstring for the model.
    """
    x = np.asarray(x, float)
    n = x.shape[0]
    dt = 1.0 / float(rate_hz)
    const = draw_triad(model, rng)
    white = rng.standard_normal((n, 3))
    gm_w = rng.standard_normal((n, 3))
    rw_w = rng.standard_normal((n, 3))
    drift = np.zeros((n, 3))
    if model.bias_instability > 0 and n:
        phi = np.exp(-dt / model.bias_correlation_s)
        from scipy.signal import lfilter
        sd = model.bias_instability
        e = gm_w * (sd * np.sqrt(1.0 - phi * phi))
        e[0] = gm_w[0] * sd  # stationary start
        drift += lfilter([1.0], [1.0, -phi], e, axis=0)
    if model.bias_random_walk > 0 and n:
        steps = rw_w * (model.bias_random_walk * np.sqrt(dt))
        steps[0] = 0.0
        drift += np.cumsum(steps, axis=0)
    y = x @ const.matrix.T + const.bias + drift + white * (model.noise_density * np.sqrt(rate_hz))
    return y, const, drift


def mounting_error(rng: np.random.Generator, rotation_sd_deg: float = 0.0,
                   translation_sd_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A random mounting error: (R_err (3,3), dp (3,) [m]).

    R_err = exp([n]x), n ~ N(0, rotation_sd^2 I) [rad], turns the sensor about its own axes
    (R_body_sensor -> R_body_sensor @ R_err); dp ~ N(0, translation_sd^2 I) moves it in the body
    frame (p -> p + dp).
    """
    from scipy.spatial.transform import Rotation
    rot_sd = np.radians(_nonneg(rotation_sd_deg, "mounting rotation SD"))
    tr_sd = _nonneg(translation_sd_m, "mounting translation SD")
    n = rng.standard_normal(3) * rot_sd
    dp = rng.standard_normal(3) * tr_sd
    return Rotation.from_rotvec(n).as_matrix(), dp


@dataclass
class SoftTissueArtefact:
    """Low-frequency motion of the sensor relative to its segment (skin and soft-tissue artefact).

    rotation_deg: RMS [deg] per axis of the sensor's rotation about its own axes (body-fixed
    X-Y-Z angles); translation_m: RMS [m] per axis of its displacement along its own axes;
    band [min_frequency_hz, max_frequency_hz]. Each of the six channels is a sum of
    ``n_components`` sinusoids of random frequency (uniform in the band), phase, and amplitude
    rms * sqrt(2 / n_components), so it is smooth, band-limited and has exact derivatives.
    """

    rotation_deg: float = 0.0
    translation_m: float = 0.0
    max_frequency_hz: float = 3.0
    min_frequency_hz: float = 0.2
    n_components: int = 12

    def __post_init__(self):
        self.rotation_deg = _nonneg(self.rotation_deg, "soft-tissue rotation_deg")
        self.translation_m = _nonneg(self.translation_m, "soft-tissue translation_m")
        self.max_frequency_hz = _nonneg(self.max_frequency_hz, "soft-tissue max_frequency_hz")
        self.min_frequency_hz = _nonneg(self.min_frequency_hz, "soft-tissue min_frequency_hz")
        if not self.min_frequency_hz <= self.max_frequency_hz:
            raise InputError("soft-tissue min_frequency_hz must not exceed max_frequency_hz")
        if int(self.n_components) < 1:
            raise InputError("soft-tissue n_components must be at least 1")
        self.n_components = int(self.n_components)

    @property
    def is_zero(self) -> bool:
        return self.rotation_deg == 0 and self.translation_m == 0

    def sample(self, t_s: np.ndarray, rng: np.random.Generator):
        """Angles [rad] and displacements [m] with their first and second time derivatives.

        Returns (ang, ang_d, ang_dd, disp, disp_d, disp_dd), each (N, 3).
        """
        t = np.asarray(t_s, float)
        k = self.n_components
        f = rng.uniform(self.min_frequency_hz, self.max_frequency_hz, size=(6, k))
        ph = rng.uniform(0.0, 2 * np.pi, size=(6, k))
        amp = np.array([np.radians(self.rotation_deg)] * 3 + [self.translation_m] * 3) * np.sqrt(2.0 / k)
        w = 2 * np.pi * f                                   # (6, k)
        arg = w[None] * t[:, None, None] + ph[None]         # (N, 6, k)
        s, c = np.sin(arg), np.cos(arg)
        val = amp[None, :] * s.sum(-1)
        d1 = amp[None, :] * (w[None] * c).sum(-1)
        d2 = -amp[None, :] * (w[None] ** 2 * s).sum(-1)
        return val[:, :3], d1[:, :3], d2[:, :3], val[:, 3:], d1[:, 3:], d2[:, 3:]


def jittered_stamps(t_s: np.ndarray, jitter_s: float, rate_hz: float, rng: np.random.Generator) -> np.ndarray:
    """Reported time stamps: t + e, e ~ N(0, jitter_s^2) clipped to +-0.45 / rate_hz (so they stay increasing)."""
    t = np.asarray(t_s, float)
    j = _nonneg(jitter_s, "jitter_s")
    e = rng.standard_normal(t.shape) * j
    lim = 0.45 / float(rate_hz)
    return t + np.clip(e, -lim, lim)


def packets_kept(n: int, drop_probability: float, mean_burst: float, rng: np.random.Generator) -> np.ndarray:
    """Bool (n,) of packets received: losses come in bursts of geometric length with mean ``mean_burst``,
    starting so that about ``drop_probability`` of the packets are lost. The first and last are kept."""
    p = _nonneg(drop_probability, "drop_probability")
    if p >= 1:
        raise InputError(f"drop_probability must be below 1, got {p}")
    mb = float(mean_burst)
    if not np.isfinite(mb) or mb < 1:
        raise InputError(f"drop mean_burst must be >= 1 packet, got {mean_burst!r}")
    keep = np.ones(n, bool)
    u = rng.random(n)
    lengths = rng.geometric(1.0 / mb, size=n)
    if p == 0 or n < 3:
        return keep
    # a burst starts at a received packet with probability q; the lost fraction is q*mb / (1 + q*mb)
    q = p / (mb * (1.0 - p))
    i = 1
    while i < n - 1:
        if u[i] < q:
            L = int(lengths[i])
            keep[i:min(i + L, n - 1)] = False
            i += L + 1
        else:
            i += 1
    return keep
