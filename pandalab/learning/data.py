"""Datasets produced by the experiments and consumed by the learners.

Labels come from what the robot measured (commanded torques, encoder readings),
never from the true model; the true values ride along only for evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pandalab import robot

N = robot.N_JOINTS


def _check_rows(name: str, arr: np.ndarray, tail: tuple[int, ...], rows: int | None) -> int:
    arr = np.asarray(arr)
    if arr.ndim != 1 + len(tail) or arr.shape[1:] != tail:
        raise ValueError(f"{name} must have shape (N, {', '.join(map(str, tail))}), "
                         f"got {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise ValueError(f"{name} has {arr.shape[0]} rows, expected {rows}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr.shape[0]


def _pick(arr: np.ndarray | None, index: np.ndarray) -> np.ndarray | None:
    return None if arr is None else np.asarray(arr)[index]


@dataclass(frozen=True)
class GravityDataset:
    """Rest configurations and the torques that held them.

    Attributes
    ----------
    q : ndarray, shape (N, 7)
        Measured joint angles at rest [rad].
    tau : ndarray, shape (N, 7)
        Commanded torque at rest [N m]: the label for G(q).
    band : ndarray, shape (N, 7), optional
        Half-width of the interval the true G(q) lies in around ``tau`` [N m]
        (static friction: the arm can rest anywhere ``|tau - G| <= mu_s``); None
        when the label is exact up to noise.
    G_true : ndarray, shape (N, 7), optional
        The true gravity torque, for evaluation only.
    """

    q: np.ndarray
    tau: np.ndarray
    band: np.ndarray | None = None
    G_true: np.ndarray | None = None

    def __post_init__(self):
        n = _check_rows("q", self.q, (N,), None)
        _check_rows("tau", self.tau, (N,), n)
        for name in ("band", "G_true"):
            if getattr(self, name) is not None:
                _check_rows(name, getattr(self, name), (N,), n)

    def __len__(self) -> int:
        return len(self.q)

    def subset(self, index: np.ndarray) -> GravityDataset:
        """The samples at ``index`` (an integer or boolean array)."""
        return GravityDataset(self.q[index], self.tau[index], _pick(self.band, index),
                              _pick(self.G_true, index))


@dataclass(frozen=True)
class MassDataset:
    """Configurations and the mass matrices estimated there from probing torques.

    Attributes
    ----------
    q : ndarray, shape (N, 7)
        Measured rest configuration of each probe set [rad].
    M : ndarray, shape (N, 7, 7)
        Estimated mass matrix, ``(T - G 1^T) Qdd^-1`` [kg m^2].
    M_true : ndarray, shape (N, 7, 7), optional
        The true mass matrix, for evaluation only.
    """

    q: np.ndarray
    M: np.ndarray
    M_true: np.ndarray | None = None

    def __post_init__(self):
        n = _check_rows("q", self.q, (N,), None)
        _check_rows("M", self.M, (N, N), n)
        if self.M_true is not None:
            _check_rows("M_true", self.M_true, (N, N), n)

    def __len__(self) -> int:
        return len(self.q)

    def subset(self, index: np.ndarray) -> MassDataset:
        """The samples at ``index`` (an integer or boolean array)."""
        return MassDataset(self.q[index], self.M[index], _pick(self.M_true, index))
