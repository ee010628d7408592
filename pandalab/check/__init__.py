"""Offline self-checks for the exercises: each says whether an answer is right, and if
not, what is wrong with it.

Every checker computes or knows the reference answer itself (no network), so the
cell a reader edits holds only ``answer = None`` and a call such as
``check.kinetic_energy(answer, q, dq)``: the reference is never in sight. A
checker returns a :class:`CheckResult`, which shows as one line in a notebook and
is truthy when the answer is right, so a solution cell can ``assert`` it.

The checkers are grouped by the book's chapters (``modeling``,
``learning``, ``perception``, ``filtering``, ``control``, ``integration``,
``real_arm``) and all
importable from here. Each is
registered in ``check.EXERCISES`` with its kind: ``"compute"`` (a number, a
vector, a matrix) or ``"why"`` (predict, explain or diagnose: a choice among
stated options, each with its explanation).

>>> import numpy as np
>>> from pandalab import check, robot
>>> bool(check.kinetic_energy(0.0, robot.Q_READY, np.zeros(7)))
True
>>> check.EXERCISES["kinetic_energy"]
'compute'
"""

from pandalab.check import (
    control,
    filtering,
    integration,
    learning,
    modeling,
    perception,
    real_arm,
)
from pandalab.check._results import (
    EXERCISE_TAG,
    EXERCISES,
    SOLUTION_TAG,
    CheckResult,
    choice,
    compare,
    exercise,
)
from pandalab.check.control import *  # noqa: F403
from pandalab.check.filtering import *  # noqa: F403
from pandalab.check.integration import *  # noqa: F403
from pandalab.check.learning import *  # noqa: F403
from pandalab.check.modeling import *  # noqa: F403
from pandalab.check.perception import *  # noqa: F403
from pandalab.check.real_arm import *  # noqa: F403

__all__ = ["EXERCISES", "EXERCISE_TAG", "SOLUTION_TAG", "CheckResult", "choice", "compare",
           "exercise", *modeling.__all__, *learning.__all__, *perception.__all__,
           *filtering.__all__, *control.__all__, *integration.__all__,
           *real_arm.__all__]
