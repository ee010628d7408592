r"""The truth, for evaluation only: the true G and M, and how far the labels are from them.

**The golden rule.** Labels come only from what the robot measures: the torques it
commanded (``sim.tau_commanded``) and its encoder readings (``sim.read_joints()``,
noisy when asked). Neither the controllers nor the estimators use the true model;
:func:`attach_truth` adds the true :math:`G(q)` and :math:`M(q)` afterwards, for
evaluation only, and ``with_truth=False`` never builds a
:class:`~pandalab.dynamics.PandaModel`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pandalab import robot
from pandalab.dynamics import PandaModel
from pandalab.learning.data import GravityDataset, MassDataset

N = robot.N_JOINTS


@dataclass(frozen=True)
class LabelError:
    """Error of gravity labels against the truth (:func:`gravity_label_error`).

    Attributes
    ----------
    rms : ndarray, shape (7,)
        Per-joint RMS of ``tau - G_true`` [N m].
    relative : ndarray, shape (7,)
        ``rms`` over the per-joint RMS of ``G_true``; NaN for joint 1, whose G is
        identically 0 (vertical axis). Joint 7 carries almost no gravity
        (RMS about 0.02 N m), so its relative error is large for any absolute error.
    overall : float
        RMS of ``tau - G_true`` over all samples and joints over the RMS of
        ``G_true`` over all samples and joints: the one scale-free summary.
    """

    rms: np.ndarray
    relative: np.ndarray
    overall: float


# -- evaluation (truth enters here only) -----------------------------------------------
def attach_truth(ds: GravityDataset | MassDataset) -> GravityDataset | MassDataset:
    """A copy of ``ds`` with the true G(q) or M(q) at its measured ``q``, for evaluation."""
    with PandaModel() as model:
        if isinstance(ds, GravityDataset):
            G = np.array([model.gravity(q) for q in ds.q]).reshape(-1, N)
            return replace(ds, G_true=G)
        M = np.array([model.mass_matrix(q) for q in ds.q]).reshape(-1, N, N)
        return replace(ds, M_true=M)


def _require(ds, name: str) -> np.ndarray:
    value = getattr(ds, name)
    if value is None:
        raise ValueError(f"the dataset has no {name}: collect it with with_truth=True or "
                         f"call attach_truth")
    return value


def gravity_label_error(ds: GravityDataset) -> LabelError:
    r"""How far the labels are from the truth: :math:`\tau - G(q)` per joint.

    .. math:: e_j = \sqrt{\operatorname{mean}_i (\tau_{ij} - G_j(q_i))^2}, \qquad
              r_j = e_j / \sqrt{\operatorname{mean}_i G_j(q_i)^2}

    See :class:`LabelError` for the denominators (joint 1 has no gravity).
    """
    G = _require(ds, "G_true")
    err = ds.tau - G
    rms = np.sqrt(np.mean(err**2, axis=0))
    scale = np.sqrt(np.mean(G**2, axis=0))
    relative = np.divide(rms, scale, out=np.full(N, np.nan), where=scale > 1e-9)
    overall = float(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(G**2)))
    return LabelError(rms, relative, overall)


def _relative_frobenius(M: np.ndarray, M_true: np.ndarray) -> float:
    return float(np.linalg.norm(M - M_true) / np.linalg.norm(M_true))


def mass_errors(ds: MassDataset) -> np.ndarray:
    r"""Relative Frobenius error of each estimate, :math:`\|\hat M - M\|_F / \|M\|_F`, (N,)."""
    M_true = _require(ds, "M_true")
    return np.array([_relative_frobenius(M, T) for M, T in zip(ds.M, M_true, strict=True)])


def mass_error(ds: MassDataset) -> float:
    r"""Median over the dataset of :math:`\|\hat M - M\|_F / \|M\|_F`."""
    return float(np.median(mass_errors(ds)))
