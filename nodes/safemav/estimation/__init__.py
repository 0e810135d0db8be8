"""State estimation: error-state EKF fusing IMU and pose (thesis 2.4.1)."""
from .core import Eskf, Estimate, UpdateResult, warmup  # noqa: F401
from .params import EstimationParams  # noqa: F401
