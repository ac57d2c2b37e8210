"""The thesis's joint-angle estimators (chapter 3) beside imukin's exact solver, on many problems at once.

A joint is a body-fixed sequence of k mutually orthogonal axes (k = 1 knee, 2 ankle, 3 hip or an
unconstrained joint). Every method works in the joint's *canonical frame* C = [a1, a2, a1 x a2]: there the
joint rotates about x (1 DOF), about x then y (2 DOF), or x, y, z (3 DOF), and the target is R_c = C^T R C.

Methods (equation numbers are the thesis's):

- ``euler`` (3.2)-(3.4): theta_g = the target's intrinsic X-Y-Z angles; J = 1/2 sum_k w_k (theta_k - theta_g,k)^2,
  theta <- theta - r grad J, held DOF at 0. Near gimbal lock (middle angle +-90 deg) theta_g is not unique.
- ``riemannian`` (3.10)-(3.25): d_R(R1, R2) = ||log(R1^T R2)||_F / sqrt(2); with the first-order BCH
  simplification log(R1^T R2) ~ log R2 - log R1, F = d^2/2 = 1/2 |r(t) - r_t|^2 (3.19), r = t3 u(t1, t2),
  u = (cos t1 cos t2, cos t1 sin t2, sin t1) (3.20)-(3.22); gradient by the chain rule (3.23).
- ``generalized`` (3.26)-(3.36): G = (varphi, phi, theta), axis X = (sin varphi cos phi, sin varphi sin phi,
  cos varphi); f = 1/2 ||G - G_t||^2; G <- G - alpha (G - G_t).
- ``exact``: imukin's solver: the rotation closest to the target in the geodesic distance (what OpenSense's
  cost measures), from the Euler decomposition, refined by bounded Gauss-Newton on SO(3).

Constraints. In the canonical frame a 1-DOF joint holds the axis at +x: varphi = pi/2, phi = 0 (generalized),
t1 = 0, t2 = 0 (riemannian). A 2-DOF joint in the axis-angle methods keeps the axis in the x-y plane
(varphi = pi/2, resp. t1 = 0) — a "swing" joint; Euler and exact use the x-then-y sequence. The thesis's
table (about X: varphi1 = 0, varphi2 = 0; about Y: pi/2, 0; about Z: 0, pi/2) is written for another angle
convention; docs/estimators.md gives the mapping.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from imukin.errors import InputError
from imukin.methods import IK_ESTIMATORS
from imukin.rotation import euler_to_matrix, matrix_to_euler, matrix_to_quat, quat_angle

__all__ = ["JointModel", "EstimatorParams", "EstimateResult", "estimate", "METHODS", "quat_rmsd",
           "coords_to_matrix", "matrix_to_coords", "unconstrained_angles", "geodesic_deg"]

METHODS = IK_ESTIMATORS


@dataclass
class JointModel:
    """k orthogonal unit axes (k, 3) in body-fixed order, expressed in the joint's parent frame, and ranges
    (k, 2) [rad] of the angles about them (None: unbounded)."""

    axes: np.ndarray
    ranges: np.ndarray | None = None
    name: str = "joint"

    def __post_init__(self):
        a = np.atleast_2d(np.asarray(self.axes, dtype=float))
        if a.shape[1] != 3 or not 1 <= a.shape[0] <= 3:
            raise InputError(f"joint '{self.name}': axes must be (k, 3) with k = 1, 2 or 3, got {a.shape}")
        n = np.linalg.norm(a, axis=1)
        if np.any(n < 1e-9):
            raise InputError(f"joint '{self.name}': zero axis")
        a = a / n[:, None]
        if a.shape[0] > 1 and np.max(np.abs(a @ a.T - np.eye(a.shape[0]))) > 1e-6:
            raise InputError(f"joint '{self.name}': axes must be mutually orthogonal for these estimators")
        self.axes = a
        if self.ranges is None:
            self.ranges = np.tile([-np.inf, np.inf], (a.shape[0], 1))
        self.ranges = np.asarray(self.ranges, dtype=float).reshape(a.shape[0], 2)
        e1 = a[0]
        e2 = a[1] if a.shape[0] > 1 else _perpendicular(e1)
        e3 = np.cross(e1, e2)
        # a third axis along -(a1 x a2) is the +z axis with the angle's sign flipped
        self.sign3 = 1.0 if a.shape[0] < 3 or np.dot(a[2], e3) > 0 else -1.0
        self.C = np.column_stack([e1, e2, e3])

    @property
    def dof(self) -> int:
        return self.axes.shape[0]

    @classmethod
    def named(cls, kind: str) -> "JointModel":
        """The thesis's joint models in their own frame: 'knee' (flexion about Z), 'ankle' (flexion Z,
        inversion X), 'hip' (flexion Z, adduction X, rotation Y), with typical ranges."""
        d = np.radians
        if kind == "knee":
            return cls([[0, 0, 1]], d([[-10, 150]]), "knee")
        if kind == "ankle":
            return cls([[0, 0, 1], [1, 0, 0]], d([[-50, 40], [-35, 35]]), "ankle")
        if kind == "hip":
            return cls([[0, 0, 1], [1, 0, 0], [0, 1, 0]], d([[-30, 120], [-50, 30], [-40, 40]]), "hip")
        raise InputError(f"unknown joint model {kind!r}: use knee, ankle or hip")

    def to_canonical(self, R: np.ndarray) -> np.ndarray:
        return self.C.T @ R @ self.C

    def angles_to_matrix(self, theta: np.ndarray) -> np.ndarray:
        """(M, k) joint angles -> (M, 3, 3) in the parent frame."""
        th = np.zeros(theta.shape[:-1] + (3,))
        th[..., :self.dof] = theta
        th[..., 2] *= self.sign3
        return self.C @ euler_to_matrix(th, "XYZ") @ self.C.T

    def matrix_to_angles(self, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, 3, 3) -> ((M, k) intrinsic angles about the axes, (M,) gimbal-lock flags)."""
        e, lock = matrix_to_euler(self.to_canonical(R), "XYZ")
        e[..., 2] *= self.sign3
        return e[..., :self.dof], lock


def _perpendicular(v):
    t = np.eye(3)[int(np.argmin(np.abs(v)))]
    p = t - v * np.dot(t, v)
    return p / np.linalg.norm(p)


@dataclass
class EstimatorParams:
    """learning_rate: step r / alpha of the gradient methods (the Riemannian method is stable only for
    learning_rate < 2 / theta^2, theta the rotation angle: <= 0.2 for every angle); max_iterations; tolerance_rad: largest
    coordinate step [rad] at which a problem has converged; weights: Euler's w_k (k,) (default 1);
    history: keep the quaternion RMSD of every iteration."""

    learning_rate: float = 0.01
    max_iterations: int = 5000
    tolerance_rad: float = 1e-9
    weights: tuple[float, ...] | None = None
    history: bool = False

    def __post_init__(self):
        if not (0 < self.learning_rate <= 1.5):
            raise InputError(f"learning_rate {self.learning_rate} must be in (0, 1.5]")
        if self.max_iterations < 1:
            raise InputError("max_iterations must be >= 1")


@dataclass
class EstimateResult:
    """coords: (M, 3) the method's own coordinates (Euler angles; t1, t2, t3; varphi, phi, theta) in the
    canonical frame; angles: (M, k) joint angles about the joint's axes [rad]; R: (M, 3, 3) estimate;
    iterations, converged: (M,); rmsd_history: (iters+1, M) quaternion RMSD to the target (if asked);
    seconds: wall time of the iterations."""

    method: str
    coords: np.ndarray
    angles: np.ndarray
    R: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    rmsd_history: np.ndarray | None = None
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)


def quat_rmsd(R_est: np.ndarray, R_t: np.ndarray) -> np.ndarray:
    """Quaternion RMSD (over the 4 components, signs aligned) between (M,3,3) estimates and targets."""
    q1 = matrix_to_quat(R_est)
    q2 = matrix_to_quat(R_t)
    s = np.sign(np.sum(q1 * q2, axis=-1))
    s[s == 0] = 1
    return np.sqrt(np.mean((q1 * s[:, None] - q2) ** 2, axis=-1))


# -------------------------------------------------------------------- coordinates
def _axis_sph_gen(varphi, phi):
    return np.stack([np.sin(varphi) * np.cos(phi), np.sin(varphi) * np.sin(phi), np.cos(varphi)], -1)


def _axis_sph_riem(t1, t2):
    return np.stack([np.cos(t1) * np.cos(t2), np.cos(t1) * np.sin(t2), np.sin(t1)], -1)


def _rotvec_to_matrix(r):
    from scipy.spatial.transform import Rotation
    return Rotation.from_rotvec(r.reshape(-1, 3)).as_matrix().reshape(r.shape[:-1] + (3, 3))


def _matrix_to_rotvec(R):
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))


def coords_to_matrix(method: str, c: np.ndarray) -> np.ndarray:
    """The canonical-frame rotation of a method's coordinates (M, 3)."""
    if method in ("euler", "exact"):
        return euler_to_matrix(c, "XYZ")
    if method == "riemannian":
        return _rotvec_to_matrix(c[:, 2:3] * _axis_sph_riem(c[:, 0], c[:, 1]))
    if method == "generalized":
        return _rotvec_to_matrix(c[:, 2:3] * _axis_sph_gen(c[:, 0], c[:, 1]))
    raise InputError(f"unknown method {method!r}: use one of {', '.join(METHODS)}")


def matrix_to_coords(method: str, Rc: np.ndarray, dof: int = 3) -> np.ndarray:
    """A canonical-frame rotation in a method's coordinates (the targets G_t, r_t, theta_g).

    Axis-angle forms use theta in [0, pi]; for a constrained joint the representative (u, theta) ~ (-u, -theta)
    whose axis is on the allowed side (+x for 1 DOF) is taken, so that theta is the signed joint angle."""
    if method in ("euler", "exact"):
        return matrix_to_euler(Rc, "XYZ")[0]
    r = _matrix_to_rotvec(Rc)
    th = np.linalg.norm(r, axis=-1)
    u = np.where(th[:, None] > 1e-12, r / np.maximum(th, 1e-300)[:, None], np.array([1.0, 0, 0]))
    if dof == 1:
        flip = u[:, 0] < 0
        u[flip] *= -1
        th = np.where(flip, -th, th)
    if method == "riemannian":
        return np.stack([np.arcsin(np.clip(u[:, 2], -1, 1)), np.arctan2(u[:, 1], u[:, 0]), th], -1)
    return np.stack([np.arccos(np.clip(u[:, 2], -1, 1)), np.arctan2(u[:, 1], u[:, 0]), th], -1)


def _free_mask(method: str, dof: int) -> np.ndarray:
    if method in ("euler", "exact"):
        return np.arange(3) < dof
    if dof == 3:
        return np.ones(3, bool)
    if dof == 2:
        return np.array([False, True, True])   # axis held in the x-y plane, free azimuth and angle
    return np.array([False, False, True])      # axis held at +x


def _held_values(method: str, dof: int) -> np.ndarray:
    if method == "generalized":
        return np.array([np.pi / 2, 0.0, 0.0])
    return np.zeros(3)


# ------------------------------------------------------------------------ solvers
def _gradient(method: str, c: np.ndarray, target: np.ndarray, w: np.ndarray) -> np.ndarray:
    if method == "euler":
        return w * (c - target)                                     # (3.3)
    if method == "generalized":
        return c - target                                            # (3.34)
    # riemannian, BCH-simplified F = 1/2 |r(c) - r_t|^2 (3.19), chain rule through (3.20)-(3.22) (3.23)
    t1, t2, t3 = c[:, 0], c[:, 1], c[:, 2]
    u = _axis_sph_riem(t1, t2)
    e = t3[:, None] * u - target                                     # target holds r_t here
    du1 = np.stack([-np.sin(t1) * np.cos(t2), -np.sin(t1) * np.sin(t2), np.cos(t1)], -1) * t3[:, None]
    du2 = np.stack([-np.cos(t1) * np.sin(t2), np.cos(t1) * np.cos(t2), np.zeros_like(t1)], -1) * t3[:, None]
    return np.stack([np.sum(du1 * e, -1), np.sum(du2 * e, -1), np.sum(u * e, -1)], -1)


def _exact(joint: JointModel, Rc: np.ndarray, c0: np.ndarray | None, p: EstimatorParams):
    """Geodesic-closest joint angles within the ranges: Euler start, bounded Gauss-Newton on log(R(c)^T R_t)."""
    k = joint.dof
    lo = joint.ranges[:, 0].copy()
    hi = joint.ranges[:, 1].copy()
    if k == 3:
        lo[2], hi[2] = sorted((lo[2] * joint.sign3, hi[2] * joint.sign3))
    c = matrix_to_euler(Rc, "XYZ")[0][:, :k] if c0 is None else c0[:, :k].copy()
    c = np.clip(c, lo, hi)
    eye = np.eye(3)
    it = np.zeros(len(Rc), int)
    active = np.ones(len(Rc), bool)
    for n in range(60):
        full = np.zeros((len(c), 3))
        full[:, :k] = c
        R = euler_to_matrix(full, "XYZ")
        r = _matrix_to_rotvec(np.einsum("nji,njk->nik", R, Rc))      # log(R^T R_t), in the estimate's frame
        # body-frame Jacobian of R(c) = Rx Ry Rz: columns are the axes seen from the end frame
        Rz = euler_to_matrix(np.stack([0 * c[:, 0], 0 * c[:, 0], full[:, 2]], -1), "XYZ")
        Ryz = euler_to_matrix(np.stack([0 * c[:, 0], full[:, 1], full[:, 2]], -1), "XYZ")
        J = np.stack([np.einsum("nji,j->ni", Ryz, eye[0]), np.einsum("nji,j->ni", Rz, eye[1]),
                      np.broadcast_to(eye[2], (len(c), 3))], -1)[:, :, :k]
        H = np.einsum("nik,nil->nkl", J, J) + 1e-12 * np.eye(k)
        g = np.einsum("nik,ni->nk", J, r)
        step = np.linalg.solve(H, g[..., None])[..., 0]
        cn = np.clip(c + step, lo, hi)
        moved = np.max(np.abs(cn - c), axis=1)
        c = np.where(active[:, None], cn, c)
        it += active
        active &= moved > p.tolerance_rad
        if not active.any():
            break
    full = np.zeros((len(c), 3))
    full[:, :k] = c
    return full, it, ~active


def estimate(R_targets: np.ndarray, joint: JointModel | str, method: str = "exact",
             params: EstimatorParams | None = None, start: np.ndarray | None = None) -> EstimateResult:
    """Joint angles of (M, 3, 3) target joint rotations (child frame in parent frame) by one method.

    start: (M, 3) or (3,) initial coordinates in the method's own canonical coordinates (default: the
    method's coordinates of a 10 deg rotation about the joint's first axis, the same rotation for every method).
    """
    if method not in METHODS:
        raise InputError(f"unknown estimator {method!r}: use one of {', '.join(METHODS)}")
    joint = JointModel.named(joint) if isinstance(joint, str) else joint
    p = params or EstimatorParams()
    R_targets = np.asarray(R_targets, dtype=float)
    if R_targets.ndim == 2:
        R_targets = R_targets[None]
    if R_targets.shape[-2:] != (3, 3):
        raise InputError(f"targets must be (M, 3, 3) rotation matrices, got {R_targets.shape}")
    if not np.all(np.isfinite(R_targets)):
        raise InputError("targets contain NaN: drop the missing frames before estimating")
    M = R_targets.shape[0]
    k = joint.dof
    Rc = joint.to_canonical(R_targets)
    free = _free_mask(method, k)
    held = _held_values(method, k)
    if start is None:
        start = matrix_to_coords(method, euler_to_matrix(np.array([[np.radians(10.0), 0, 0]]), "XYZ"), k)[0]
    c = np.broadcast_to(np.asarray(start, dtype=float), (M, 3)).copy()
    c[:, ~free] = held[~free]
    hist = [quat_rmsd(coords_to_matrix(method, c), Rc)] if p.history else None
    notes = []
    t0 = time.perf_counter()
    if method == "exact":
        c, its, conv = _exact(joint, Rc, None, p)
        if p.history:
            hist.append(quat_rmsd(coords_to_matrix(method, c), Rc))
    else:
        target = matrix_to_coords(method, Rc, k)
        if method == "riemannian":
            target = target[:, 2:3] * _axis_sph_riem(target[:, 0], target[:, 1])   # r_t
            if k < 3:  # projection onto the joint's rotation vectors, as the held coordinates imply
                target = target.copy()
                target[:, 2] = 0.0
                if k == 1:
                    target[:, 1] = 0.0
        w = np.ones(3)
        if p.weights is not None:
            w[:k] = np.asarray(p.weights, float)[:k]
        its = np.zeros(M, int)
        act = np.arange(M)  # indices still iterating; converged problems drop out
        for n in range(p.max_iterations):
            g = _gradient(method, c[act], target[act], w)
            step = -p.learning_rate * g
            step[:, ~free] = 0.0
            c[act] += step
            its[act] += 1
            act = act[np.max(np.abs(step), axis=1) > p.tolerance_rad]
            if p.history:
                hist.append(quat_rmsd(coords_to_matrix(method, c), Rc))
            if act.size == 0:
                break
        conv = np.ones(M, bool)
        conv[act] = False
        if method == "euler":
            lock = matrix_to_euler(Rc, "XYZ")[1]
            if k == 3 and lock.any():
                notes.append(f"{int(lock.sum())} targets at Euler gimbal lock: outer angles not unique")
    seconds = time.perf_counter() - t0
    R_c_est = coords_to_matrix(method, c)
    R_est = joint.C @ R_c_est @ joint.C.T
    if method in ("euler", "exact"):
        ang = c[:, :k].copy()
        if k == 3:
            ang[:, 2] *= joint.sign3
    else:
        ang, _ = joint.matrix_to_angles(R_est)
    return EstimateResult(method, c, ang, R_est, its, conv,
                          None if hist is None else np.asarray(hist, dtype=np.float32), seconds, notes)


def geodesic_deg(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """Angle [deg] of R1^T R2 for (M, 3, 3) stacks."""
    return np.degrees(quat_angle(matrix_to_quat(np.einsum("nji,njk->nik", R1, R2))))


def unconstrained_angles(R_GA: np.ndarray, R_GB: np.ndarray, seq: str, R_AGA: np.ndarray | None = None,
                         R_BGB: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (3.1): R_B^A = R_{A_G}^A R_G^{A_G} R_{B_G}^G R_B^{B_G}, then Euler angles in ``seq`` (any of 24).

    R_GA, R_GB: (N, 3, 3) sensor-to-ground orientations of the sensors on segments A and B; R_AGA, R_BGB:
    sensor-to-segment calibrations (3, 3) (default identity). Returns ((N, 3) angles [rad], (N,) gimbal lock)."""
    R_GA = np.asarray(R_GA, float)
    R_GB = np.asarray(R_GB, float)
    A = R_GA if R_AGA is None else R_GA @ np.asarray(R_AGA, float).T
    B = R_GB if R_BGB is None else R_GB @ np.asarray(R_BGB, float).T
    return matrix_to_euler(np.einsum("...ji,...jk->...ik", A, B), seq)
