r"""Experiments a real Panda could run to learn its own dynamics, run in :class:`PandaSim`.

The chapters' entry point (``from pandalab.learning import experiments``): every name
below imports from here, and each concept lives in its own module.

* :mod:`pandalab.learning.rest`: coming to rest under PD control, where every
  experiment starts: the gains, the rest test, rests from both sides of the friction
  band, table-free targets, one seeded simulator run over them.
* :mod:`pandalab.learning.gravity_experiment`: gravity labels :math:`G(q) = \tau`
  from rests (proposal, Sec. 3.1, Eq. 2-4).
* :mod:`pandalab.learning.acceleration`: accelerations fitted to a window of encoder
  readings, and their noise.
* :mod:`pandalab.learning.mass_experiment`: mass matrices from probing torques at
  rest (Eq. 5-7), and the window's trade-off of noise against bias.
* :mod:`pandalab.learning.friction_experiment`: static friction from breakaway
  torques.
* :mod:`pandalab.learning.truth`: the true :math:`G` and :math:`M`, attached
  afterwards for evaluation only, and the labels' errors against them.
"""

from pandalab.learning.acceleration import acceleration_noise_std, estimate_acceleration
from pandalab.learning.friction_experiment import estimate_static_friction
from pandalab.learning.gravity_experiment import GRAVITY_COMPENSATIONS, collect_gravity
from pandalab.learning.mass_experiment import (
    ACCELERATION_METHODS,
    DEFAULT_WINDOW,
    ENCODER_NOISE_STD,
    HADAMARD_CORE,
    MASS_COMPENSATIONS,
    PROBE_DESIGNS,
    PROBE_TORQUE,
    WindowStudy,
    collect_mass,
    mass_from_probes,
    mass_least_squares,
    probe_torques,
    window_tradeoff,
)
from pandalab.learning.rest import (
    DEFAULT_GAINS,
    MAX_STEPS,
    PDGains,
    Rest,
    above_table,
    default_rest_tol,
    jitter_allowance,
    sample_targets,
    settle,
    settle_two_sided,
)
from pandalab.learning.truth import (
    LabelError,
    attach_truth,
    gravity_label_error,
    mass_error,
    mass_errors,
)

__all__ = [
    # rest
    "PDGains", "DEFAULT_GAINS", "Rest", "MAX_STEPS", "above_table", "sample_targets",
    "jitter_allowance", "default_rest_tol", "settle", "settle_two_sided",
    # gravity
    "GRAVITY_COMPENSATIONS", "collect_gravity",
    # accelerations
    "estimate_acceleration", "acceleration_noise_std",
    # mass
    "MASS_COMPENSATIONS", "PROBE_DESIGNS", "ACCELERATION_METHODS", "ENCODER_NOISE_STD",
    "WindowStudy", "HADAMARD_CORE", "PROBE_TORQUE", "DEFAULT_WINDOW", "probe_torques",
    "mass_from_probes", "mass_least_squares", "collect_mass", "window_tradeoff",
    # friction
    "estimate_static_friction",
    # truth
    "LabelError", "attach_truth", "gravity_label_error", "mass_errors", "mass_error",
]
