"""Linear position MPC with soft state constraints (thesis 3.4-3.5, 3.7.1): pure core.

``LinearMpc(MpcParams()).solve(MpcState(...), MpcReference(...)) -> MpcOutput``; see
:mod:`safemav.mpc.core`.  Thrust conversion (Fig 3.4) in :mod:`safemav.mpc.thrust`,
identification (3.4.2) in :mod:`safemav.mpc.identify`, closed-loop plant in
:mod:`safemav.mpc.closedloop`, benchmark in :mod:`safemav.mpc.bench`.
"""
from .core import (FALLBACK_HOVER, FALLBACK_SHIFTED, OK, QP_FAILED, REF_INVALID, STATE_INVALID,
                   LinearMpc, MpcOutput, MpcReference, MpcState)
from .params import MpcParams
from .thrust import normalized_thrust, thrust_from_normalized

__all__ = ["LinearMpc", "MpcOutput", "MpcReference", "MpcState", "MpcParams", "normalized_thrust",
           "thrust_from_normalized", "OK", "REF_INVALID", "STATE_INVALID", "QP_FAILED",
           "FALLBACK_SHIFTED", "FALLBACK_HOVER"]
