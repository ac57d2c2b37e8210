"""The names of imukin's algorithm choices, importable without numba or the algorithms themselves (a
configuration check, ``imukin batch``'s study check and ``--help`` stay fast). The packages that implement them
re-export these as their ``METHODS``."""

#: Orientation fusion (:func:`imukin.fusion.fuse`).
FUSION_METHODS = ("vqf", "vqf-offline", "imukin", "imukin-offline", "madgwick", "mahony", "ekf", "complementary",
                  "strapdown")
#: Per-joint IK estimators (:mod:`imukin.ik.estimators`; the thesis's three and the exact solution).
IK_ESTIMATORS = ("euler", "riemannian", "generalized", "exact")
