"""Quaternion NMPC (thesis 4.5.1–4.5.2): pure core + reusable RTI machinery.

    from safemav.nmpc import Nmpc, NmpcReference, NmpcParams, preset
    nmpc = Nmpc(preset("position"))
    sol = nmpc.solve(x0, NmpcReference.hover(r, yaw, nmpc.p))   # sol.u0 = [M_B, T]
"""
from .core import Nmpc, NmpcReference, NmpcSolution, hover_state, limit_lead
from .params import NmpcParams, NmpcSolver, NmpcWeights, PRESETS, default_params, preset, with_
from .rti import MultipleShootingRTI, QpOptions

__all__ = ["Nmpc", "NmpcReference", "NmpcSolution", "hover_state", "limit_lead", "NmpcParams",
           "NmpcSolver", "NmpcWeights", "PRESETS", "default_params", "preset", "with_",
           "MultipleShootingRTI", "QpOptions"]
