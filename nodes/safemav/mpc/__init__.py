"""Linear position MPC with soft state constraints (thesis 3.4-3.5, 3.7.1): pure core.

``LinearMpc(MpcParams()).solve(MpcState(...), MpcReference(...)) -> MpcOutput``; see
:mod:`safemav.mpc.core`. It commands a collective thrust in newtons: the conversion to PX4's
normalised thrust at the battery voltage (Fig 3.4) is the link's (``safemav.mavlink.core.
ThrustCommandModel``). Identification (3.4.2) in :mod:`safemav.mpc.identify`, closed-loop plant in
:mod:`safemav.mpc.closedloop`, benchmark in :mod:`safemav.mpc.bench`.
"""
from .core import (FALLBACK_HOVER, FALLBACK_SHIFTED, OK, QP_FAILED, REF_INVALID, STATE_INVALID,
                   LinearMpc, MpcOutput, MpcReference, MpcState)
from .params import MpcParams

__all__ = ["LinearMpc", "MpcOutput", "MpcReference", "MpcState", "MpcParams", "OK", "REF_INVALID",
           "STATE_INVALID", "QP_FAILED", "FALLBACK_SHIFTED", "FALLBACK_HOVER"]
