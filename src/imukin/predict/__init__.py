"""Motion-intention prediction: the thesis's LSTM + musculoskeletal-model method, its baselines, protocols
and a real-time predictor (thesis chapter 4).

* data (:mod:`~imukin.predict.data`): trials of IMU-derived joint angles with the true angles as
  targets; :func:`simulate_subjects` makes six simulated subjects through calibration + IK.
* models (:mod:`~imukin.predict.models`, PyTorch): ``lstm-msk`` (LSTM+MSK), ``ann-msk`` (ANN+MSK),
  ``lstm-raw`` (pure LSTM on the IMU orientations); defaults of thesis Table 4.1.
* :func:`train_predictor` (= :func:`imukin.predict.train.train`; early stopping, deterministic),
  baselines (hold, constant velocity, linear AR), metrics (RMSE, R², best-correlation lag),
  :func:`run_protocol` (thesis / kfold / loso), :class:`StreamingPredictor` (one frame at a time), :func:`load_predictor` / :func:`save_predictor`
  (TorchScript + metadata; loading needs no training code).

Importing this package does not import torch; the names that need it load on first use.
"""

from imukin.predict.baselines import BASELINES, Baselines
from imukin.predict.data import (DEFAULT_JOINTS, Dataset, ImuErrorModel, Trial, simulate_subjects, stitch,
                                 trial_from_mot)
from imukin.predict.metrics import best_lag_ms, r2, rmse, score_sequences

__all__ = ["BASELINES", "Baselines", "DEFAULT_JOINTS", "Dataset", "ImuErrorModel", "Trial", "simulate_subjects",
           "stitch", "trial_from_mot", "best_lag_ms", "r2", "rmse", "score_sequences", "TrainConfig", "TrainResult",
           "train_predictor", "Predictor", "load_predictor", "save_predictor", "StreamingPredictor", "ProtocolConfig",
           "ProtocolResult", "run_protocol", "MODEL_TYPES", "THESIS_TABLE_4_1"]

_LAZY = {"TrainConfig": "train", "TrainResult": "train", "train_predictor": "train", "Predictor": "io",
         "load_predictor": "io", "save_predictor": "io", "StreamingPredictor": "streaming",
         "ProtocolConfig": "protocols", "ProtocolResult": "protocols", "run_protocol": "protocols",
         "MODEL_TYPES": "models", "THESIS_TABLE_4_1": "models"}


def __getattr__(name):
    if name in _LAZY:
        import importlib
        mod = importlib.import_module(f"imukin.predict.{_LAZY[name]}")
        return getattr(mod, "train" if name == "train_predictor" else name)
    raise AttributeError(f"module 'imukin.predict' has no attribute {name!r}")

from imukin.predict.demo import demo_prediction  # noqa: E402

__all__ = list(__all__) + ["demo_prediction"]
