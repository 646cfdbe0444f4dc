"""Vehicle dynamics of the seed's triangular omni-wheel AGV (Tar et al., ICCC 2009).

Depends on nothing else of omniplan. SI units throughout: m, s, kg, N, rad.
"""

from dynamics.model import (
    InverseDynamics,
    RealizedMotion,
    inverse_dynamics,
    inverse_dynamics_batch,
    realized_motion,
)
from dynamics.vehicle import Vehicle

__all__ = [
    "InverseDynamics",
    "RealizedMotion",
    "Vehicle",
    "inverse_dynamics",
    "inverse_dynamics_batch",
    "realized_motion",
]
