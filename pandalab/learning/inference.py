r"""The trained kinematic networks evaluated in numpy at one configuration, without autograd.

A query of :class:`~pandalab.learning.networks.GravityNet` or
:class:`~pandalab.learning.networks.MassNet` at one configuration is a few hundred
small products; through torch each pays the framework's per-operation overhead,
which is most of the cost at batch size 1. Here the same products run on a
float64 snapshot of the weights:

* :class:`GravityWeights` and :func:`gravity`: :math:`\hat G(q) = s\,\partial
  \hat V / \partial q` of the ``"kinematic"`` potential, with one pass out for the
  rows :math:`w_b` and one pass in for the :math:`\lambda_b` (as
  ``_ChainPotential.gradient``);
* :class:`MassWeights`, :func:`mass_matrix` and :func:`mass_and_jacobian`:
  :math:`\hat M(q) = D F F^\top D + \epsilon I` of the ``"kinematic"`` factor and
  its exact derivative :math:`\partial \hat M_{ij} / \partial q_k`, the velocities
  :math:`V_b` and their tangents carried outward together (as
  ``_KinematicChain.jvp``).

The numbers are the networks' own to rounding (the tests hold them to 1e-12
relative). The MLP structures have no numpy twin here.

:class:`LiveWeights` keeps such weights for a net that may still change: numpy
views of its tensors, which in-place changes reach without a copy, taken again
when the net or one of its tensors is replaced.

Examples
--------
>>> import torch
>>> from pandalab import robot
>>> from pandalab.learning.networks import DTYPE, MassNet
>>> net = MassNet()
>>> M, dM = mass_and_jacobian(MassWeights.of(net), robot.Q_READY)
>>> q = torch.as_tensor(robot.Q_READY, dtype=DTYPE)[None]
>>> M_torch = net(q)[0].detach().numpy()
>>> M.shape, dM.shape, bool(np.allclose(M, M_torch, rtol=1e-12, atol=0))
((7, 7), (7, 7, 7), True)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from torch import Tensor

    from pandalab.learning.networks import GravityNet, MassNet

N = 7


def _copy(t: Tensor) -> np.ndarray:
    """A float64 copy of a tensor's values."""
    return t.numpy(force=True).astype(np.float64)


def _require_kinematic(net) -> None:
    if net.structure != "kinematic":
        raise ValueError(f"a numpy snapshot needs structure='kinematic', "
                         f"this {type(net).__name__} is {net.structure!r}")


def _carriers(transforms: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r""":math:`X_b(q_b) = W_{b0} + W_{b1}\cos q_b + W_{b2}\sin q_b` and :math:`X_b'(q_b)`.

    ``transforms`` (n, 3r, r), the blocks stacked, and ``q`` (n,) give both of shape
    (n, r, r).
    """
    r = transforms.shape[-1]
    c, s = np.cos(q)[:, None, None], np.sin(q)[:, None, None]
    W0, W1, W2 = transforms[:, :r], transforms[:, r:2 * r], transforms[:, 2 * r:]
    return W0 + c * W1 + s * W2, c * W2 - s * W1


class _Snapshot:
    """What :class:`GravityWeights` and :class:`MassWeights` share: taking the weights."""

    @classmethod
    def of(cls, net):
        """The weights ``net`` holds now (a copy: later training does not reach it).

        Raises
        ------
        ValueError
            Unless ``net.structure == "kinematic"``.
        """
        return cls._build(net, [_copy(t) for t in cls._tensors(net)])

    @classmethod
    def _build(cls, net, arrays: list[np.ndarray]):
        """The snapshot of ``net`` whose array fields are ``arrays``."""
        return cls(*arrays)


# --------------------------------------------------------------------------- #
# Gravity
# --------------------------------------------------------------------------- #
@dataclass(frozen=True, eq=False)      # arrays: compared by identity
class GravityWeights(_Snapshot):
    r"""A float64 snapshot of the weights of a ``"kinematic"`` GravityNet.

    What :meth:`~pandalab.learning.networks.GravityNet.forward` reads, copied into numpy.

    Attributes
    ----------
    transforms : ndarray, shape (7, 3r, r)
        :math:`W_{b0}, W_{b1}, W_{b2}` stacked, acting on rows: :math:`w_b = w_{b-1}
        X_b(q_b)`.
    base : ndarray, shape (r,)
        :math:`w_0`.
    moments : ndarray, shape (7, r)
        :math:`\theta_b`, body :math:`b`'s :math:`m g [c, 1]` (normalised units).
    scale : ndarray, shape (7,)
        :math:`s` [N m]: :math:`\hat G = s\, \partial \hat V / \partial q`.
    """

    transforms: np.ndarray
    base: np.ndarray
    moments: np.ndarray
    scale: np.ndarray

    @staticmethod
    def _tensors(net: GravityNet) -> tuple[Tensor, ...]:
        """The tensors behind the fields, in their order."""
        _require_kinematic(net)
        chain = net.chain
        return chain.transforms, chain.base, chain.moments, net.scale


def gravity(weights: GravityWeights, q: np.ndarray) -> np.ndarray:
    r"""Gravity torque :math:`\hat G(q)` [N m], shape (7,), of the learned chain.

    .. math:: \frac{\partial \hat V}{\partial q_b} = w_{b-1} X_b'(q_b) \lambda_b, \qquad
              \lambda_7 = \theta_7, \quad \lambda_{b-1} = \theta_{b-1} + X_b \lambda_b

    Parameters
    ----------
    weights : GravityWeights
    q : ndarray, shape (7,)
        Joint angles [rad], trusted (no checks).
    """
    X, dX = _carriers(weights.transforms, q)
    rows = [weights.base]                                 # w_0 .. w_6
    for X_b in X[:-1]:
        rows.append(rows[-1] @ X_b)
    lam = [weights.moments[-1]]                           # lambda_7 .. lambda_1
    for X_b, theta in zip(X[:0:-1], weights.moments[-2::-1], strict=True):
        lam.append(theta + X_b @ lam[-1])
    dV = np.einsum("bi,bij,bj->b", np.array(rows), dX, np.array(lam[::-1]))
    return weights.scale * dV


# --------------------------------------------------------------------------- #
# Mass matrix
# --------------------------------------------------------------------------- #
@dataclass(frozen=True, eq=False)      # arrays: compared by identity
class MassWeights(_Snapshot):
    r"""A float64 snapshot of the weights of a ``"kinematic"`` MassNet.

    What :meth:`~pandalab.learning.networks.MassNet.forward` reads, copied into numpy.

    Attributes
    ----------
    transforms : ndarray, shape (6, 3r, r)
        :math:`W_{b0}, W_{b1}, W_{b2}` of joints 2..7 stacked, acting on rows (one per
        joint): :math:`V_b^\top = V_{b-1}^\top X_b(q_b)`, then joint :math:`b` adds
        its row :math:`s_b`.
    axes : ndarray, shape (7, r)
        :math:`s_b`, the velocity joint :math:`b` gives body :math:`b`.
    inertias : ndarray, shape (7, r, r)
        :math:`U_b^\top`: body :math:`b`'s block of :math:`F` is :math:`V_b^\top U_b^\top`.
    scale : ndarray, shape (7,)
        :math:`D`'s diagonal [kg^(1/2) m].
    eps : float
        :math:`\epsilon` [kg m^2].
    """

    transforms: np.ndarray
    axes: np.ndarray
    inertias: np.ndarray
    scale: np.ndarray
    eps: float

    @staticmethod
    def _tensors(net: MassNet) -> tuple[Tensor, ...]:
        """The tensors behind the array fields, in their order."""
        _require_kinematic(net)
        chain = net.net
        return chain.transforms, chain.axes, chain.inertias, net.scale

    @classmethod
    def _build(cls, net: MassNet, arrays: list[np.ndarray]) -> MassWeights:
        return cls(*arrays, float(net.eps))


def _body_factor(weights: MassWeights, q: np.ndarray, tangents: bool) -> np.ndarray:
    r""":math:`F` (7, 7r), and with ``tangents`` :math:`\partial F / \partial q_k` after it.

    Slot 0 of the result is :math:`F`, slot :math:`1 + k` its derivative along
    :math:`q_k`: shape (1, 7, 7r), or (8, 7, 7r) with ``tangents``.
    """
    r = weights.axes.shape[1]
    X, dX = _carriers(weights.transforms, q[1:])         # M does not depend on q_1
    # Z[0] is V_b^T (rows: joints; those beyond b are zero), Z[1 + k] its derivative.
    Z = np.zeros((1 + N if tangents else 1, N, r))
    Z[0, 0] = weights.axes[0]
    stages = [Z]
    for b, (X_b, dX_b, axis) in enumerate(zip(X, dX, weights.axes[1:], strict=True), start=1):
        V = Z[0]
        Z = Z @ X_b
        if tangents:              # product rule on X_b(q_b); V_{b-1} has no q_b: slot was 0
            Z[1 + b] = V @ dX_b
        Z[0, b] = axis
        stages.append(Z)
    blocks = np.array(stages).reshape(N, -1, r) @ weights.inertias   # V_b^T U_b^T
    return blocks.reshape(N, len(Z), N, r).transpose(1, 2, 0, 3).reshape(len(Z), N, N * r)


def _mass(weights: MassWeights, A: np.ndarray) -> np.ndarray:
    """D F F^T D + eps I from A = D F, symmetric to the last bit."""
    P = A @ A.T
    return 0.5 * (P + P.T) + weights.eps * np.eye(N)


def mass_matrix(weights: MassWeights, q: np.ndarray) -> np.ndarray:
    r"""Joint-space inertia :math:`\hat M(q) = D F F^\top D + \epsilon I` [kg m^2], (7, 7).

    Parameters
    ----------
    weights : MassWeights
    q : ndarray, shape (7,)
        Joint angles [rad], trusted (no checks).
    """
    return _mass(weights, weights.scale[:, None] * _body_factor(weights, q, False)[0])


def mass_and_jacobian(weights: MassWeights, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r""":math:`\hat M(q)` (7, 7) and :math:`\partial \hat M_{ij} / \partial q_k` (7, 7, 7).

    .. math:: \frac{\partial \hat M}{\partial q_k} = H_k + H_k^\top, \qquad
              H_k = D \frac{\partial F}{\partial q_k} F^\top D

    Parameters
    ----------
    weights : MassWeights
    q : ndarray, shape (7,)
        Joint angles [rad], trusted (no checks).

    Returns
    -------
    M : ndarray, shape (7, 7)
    dM : ndarray, shape (7, 7, 7)
        ``dM[i, j, k]`` is :math:`\partial \hat M_{ij} / \partial q_k`.
    """
    A = weights.scale[:, None] * _body_factor(weights, q, True)   # D F and D dF/dq_k
    half = A[1:] @ A[0].T                                         # [k, i, j]
    return _mass(weights, A[0]), (half + half.transpose(0, 2, 1)).transpose(1, 2, 0)


# --------------------------------------------------------------------------- #
# Weights that follow their net
# --------------------------------------------------------------------------- #
class LiveWeights:
    """The weights of a net that may still change, as read-only numpy views of its tensors.

    The views share the tensors' memory, so in-place changes (optimiser steps,
    ``load_state_dict``, writes through ``.data``) are in them at once. What a view
    cannot see, a new net, a new tensor in the net (``net.scale = ...``), new storage
    under a parameter (``p.data = ...``) or a new ``eps``, changes the key they are
    kept under (identities and storage addresses; the held tensors keep both
    unique), and the next :meth:`of` takes new views.

    Parameters
    ----------
    kind : type
        :class:`GravityWeights` or :class:`MassWeights`.

    Examples
    --------
    >>> import torch
    >>> from pandalab.learning.networks import GravityNet
    >>> net, live = GravityNet(), LiveWeights(GravityWeights)
    >>> weights = live.of(net)
    >>> with torch.no_grad():
    ...     _ = net.scale.fill_(2.0)
    >>> float(live.of(net).scale[0]), live.of(net) is weights
    (2.0, True)
    """

    def __init__(self, kind: type[GravityWeights] | type[MassWeights]):
        self.kind = kind
        self._key: tuple | None = None
        self._held: tuple = ()
        self._weights: GravityWeights | MassWeights | None = None

    def of(self, net: GravityNet | MassNet) -> GravityWeights | MassWeights | None:
        """The weights of ``net`` as views, or None where numpy cannot view them.

        None for the MLP structures and for tensors that are not float64 in the
        CPU's memory: those nets stay in torch.
        """
        if net.structure != "kinematic":
            return None
        tensors = self.kind._tensors(net)
        eps = getattr(net, "eps", None)                 # MassNet's, a float
        key = (id(net), eps, *((id(t), t.data_ptr()) for t in tensors))
        if key != self._key:
            if not all(t.is_cpu for t in tensors):
                return None
            arrays = [t.detach().numpy() for t in tensors]
            if any(a.dtype != np.float64 for a in arrays):
                return None
            for a in arrays:
                a.flags.writeable = False       # the net's memory: numpy only reads it
            self._weights = self.kind._build(net, arrays)
            self._key, self._held = key, (net, tensors)
        return self._weights
