"""Compatibility alias: the MPC tick kernel lives in :mod:`safemav.mpc.qp` (one numba cache unit)."""
from .qp import mpc_tick  # noqa: F401
