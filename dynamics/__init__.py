"""Vehicle dynamics of the seed's triangular omni-wheel AGV (Tar et al., ICCC 2009).

Depends on nothing else of omniplan. SI units throughout: m, s, kg, N, rad.

The closed-loop simulation is ``dynamics.simulate.simulate``: the package does not re-export it,
so that ``dynamics.simulate`` names one thing, the module.
"""

from dynamics.control import PRESETS, ControllerSpec
from dynamics.model import (
    InverseDynamics,
    RealizedMotion,
    inverse_dynamics,
    inverse_dynamics_batch,
    realized_motion,
)
from dynamics.plant import Burden, Plant, PlantDerivative
from dynamics.reference import Reference
from dynamics.simulate import Lane, LaneResult, open_loop
from dynamics.vehicle import Vehicle

__all__ = [
    "PRESETS",
    "Burden",
    "ControllerSpec",
    "InverseDynamics",
    "Lane",
    "LaneResult",
    "Plant",
    "PlantDerivative",
    "RealizedMotion",
    "Reference",
    "Vehicle",
    "inverse_dynamics",
    "inverse_dynamics_batch",
    "open_loop",
    "realized_motion",
]
