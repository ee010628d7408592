r"""A learned model beside bootstrap members: how unsure the model is, in torque.

Networks trained on resamples of the same data agree where the data pin the
function down and disagree where they do not. The members' inverse dynamics
minus the model's, :math:`\tau_k(q, \dot q, \ddot q) - \hat\tau(q, \dot q, \ddot q)`,
are then samples of the model's error at that state; how fast they change along
a motion is what :class:`~pandalab.joint_ekf.JointEKF` (its ``ensemble``) takes for
how fast its disturbance may change there. :func:`pandalab.learning.pretrained.load_ensemble`
gives the shipped model's.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pandalab._checks import as_vector
from pandalab.learning.networks import LearnedModel

N = 7


class ModelEnsemble:
    """A learned arm model and bootstrap members of it.

    Parameters
    ----------
    model : LearnedModel
        The model the robot runs.
    members : sequence of LearnedModel
        At least two members, trained as ``model`` on resamples of its data.

    Examples
    --------
    >>> from pandalab import robot
    >>> from pandalab.learning import pretrained
    >>> ensemble = pretrained.load_ensemble()
    >>> zero = np.zeros(7)
    >>> ensemble.disagreement(robot.Q_READY, zero, zero).shape
    (4, 7)
    """

    def __init__(self, model: LearnedModel, members: Sequence[LearnedModel]):
        members = list(members)
        for name, value in [("model", model)] + [(f"members[{k}]", m)
                                                 for k, m in enumerate(members)]:
            if not isinstance(value, LearnedModel):
                raise ValueError(f"{name} must be a LearnedModel, got {type(value).__name__}")
        if len(members) < 2:
            raise ValueError(f"members must hold at least 2 models, got {len(members)}")
        self.model = model
        self.members = members

    def __len__(self) -> int:
        return len(self.members)

    def disagreement(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        r"""Each member's inverse dynamics minus the model's [N m], shape (K, 7)."""
        q, dq, ddq = (as_vector(v, name, N) for v, name in ((q, "q"), (dq, "dq"),
                                                           (ddq, "ddq")))
        tau = self.model.inverse_dynamics(q, dq, ddq)
        return np.array([m.inverse_dynamics(q, dq, ddq) - tau for m in self.members])


__all__ = ["ModelEnsemble"]
