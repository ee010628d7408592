"""pandalab: model, perceive, plan for and adaptively control the Franka Emika Panda.

The library behind the executable course; each module is one chapter section.
"""

from pandalab.errors import (
    CheckpointError,
    IKError,
    PandalabError,
    PlanningError,
    SimulationClosedError,
)

__version__ = "0.1.0"

__all__ = [
    "CheckpointError",
    "IKError",
    "PandalabError",
    "PlanningError",
    "SimulationClosedError",
    "__version__",
]
