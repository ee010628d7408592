r"""Learned dynamics: networks for :math:`\hat G` and :math:`\hat M`, and :math:`\hat C` from them.

Both networks see a joint angle through :math:`[\sin q, \cos q]`: every
rigid-body quantity of a revolute chain is a polynomial in the sines and cosines
of the joint angles, so these features make the target a smooth low-order
function and keep the model :math:`2\pi`-periodic, as the physics is (a raw
angle would make :math:`q` and :math:`q + 2\pi` look far apart and leave the
network to learn the trigonometry itself).

Gravity (:class:`GravityNet`). Every structure but ``"direct"`` learns a
potential energy and differentiates it, as Deep Lagrangian Networks do,

.. math:: \hat G(q) = s\, \frac{\partial \hat V(q)}{\partial q},

so :math:`\hat G` is a conservative field by construction: one scalar function to
learn instead of seven. Three choices of :math:`\hat V`:

* ``"kinematic"`` (default): the potential of a serial chain of revolute joints,
  :math:`\hat V = \sum_b w_b(q) \cdot \theta_b` with :math:`w_b = w_{b-1} X_b(q_b)`
  and :math:`X_b(q) = W_{b0} + W_{b1}\cos q + W_{b2}\sin q`: the row of body
  :math:`b`'s homogeneous transform that gives heights, carried outward joint by
  joint, dotted with the body's :math:`m g [c, 1]` (the same prior as the
  kinematic mass factor below, 368 weights at ``width=4``, enough for the true
  :math:`G` of any such chain). On friction-free rest samples it is several
  times more accurate than ``"potential"`` (``benchmarks/bench_learning.py``
  measures both); with that floor it can also show what friction compensation
  buys (``bench_friction.py``), which the MLP's own fitting error hid.
* ``"potential"``: :math:`\hat V = \mathrm{MLP}([\sin q, \cos q])`.
* ``"direct"``: the plain MLP :math:`\hat G = o + s \odot \mathrm{MLP}(\cdot) \in
  \mathbb{R}^7` with a per-joint offset and scale, not conservative, and on
  noisy samples less accurate than ``"potential"``.

Mass matrix (:class:`MassNet`). Symmetric positive definite by construction,
:math:`\hat M = D\,(\cdot)\,D + \epsilon I` with a factor product inside and
:math:`D = \mathrm{diag}(d_j)`, :math:`d_j^2` the mean of :math:`M_{jj}` over the
training data (the diagonal spans 0.007 to 3.7 kg m^2). Three factors:

* ``"kinematic"`` (default): the kinetic energy of a serial chain of revolute
  joints, :math:`\tfrac12 \dot q^\top M \dot q = \tfrac12 \sum_b \lVert U_b V_b(q)
  \dot q \rVert^2`. Column :math:`j` of :math:`V_b` is the velocity (a 6-vector
  for ``width=6``) that joint :math:`j` gives body :math:`b`, in body :math:`b`'s
  frame; it is carried outward joint by joint,
  :math:`V_b = X_b(q_b) V_{b-1} + s_b e_b^\top` with
  :math:`X_b(q) = W_{b0} + W_{b1}\cos q + W_{b2}\sin q` (a rotation about the joint
  axis composed with the link's fixed geometry is affine in :math:`\cos q,
  \sin q`), and :math:`U_b^\top U_b` plays body :math:`b`'s inertia:
  :math:`\hat M = D F F^\top D + \epsilon I`, :math:`F = [(U_1 V_1)^\top \dots
  (U_7 V_7)^\top]`. The priors are physics, not the Panda: joint :math:`j`
  moves only the bodies beyond it, a joint's angle enters only through its
  sine and cosine, and nothing depends on :math:`q_1` (a fixed base sees the
  same arm whichever way joint 1 turns it). The link lengths, axes, masses and
  inertias are not given; :math:`W, s, U` (942 numbers) are learned, and with
  ``width >= 6`` the true :math:`M` of any such chain is one of the candidates.
* ``"chain"``: Deep Lagrangian Networks' Cholesky factor (Lutter et al., ICLR
  2019) in the order :math:`M = L^\top L` of Featherstone's LTL algorithm,
  :math:`\hat M = D L^\top L D + \epsilon I` with the diagonal of :math:`L`
  through a softplus plus an offset; column :math:`j` of :math:`L` depends only on
  the joints beyond :math:`j` in any serial chain, so one small MLP per column
  sees only those joints (39 000 weights at the default size).
* ``"dense"``: the original DeLaN, one MLP of all joints for the whole of
  :math:`L`, :math:`\hat M = D L L^\top D + \epsilon I`.

What limits the black-box factors is generalisation, not optimisation (with 1 %
label noise, as in ``benchmarks/bench_learning.py``): ``"chain"`` fits its
training configurations well and held-out ones much worse, and neither less
capacity, nor harmonics :math:`\sin 2q, \cos 2q`, nor a plain Frobenius loss, a
taller factor or one MLP per body and joint closes that gap. ``"kinematic"``
generalises as it fits (its training and held-out errors agree), from a hundred
configurations up and on probe-estimated labels, is positive definite
everywhere, and its :math:`\hat C \dot q` is an order of magnitude closer than
``"chain"``'s. Least squares on the known kinematics
(:func:`pandalab.learning.least_squares.fit_mass`) is more accurate still. The
benchmark's figures are in ``benchmarks/results`` and the book's appendix.

Coriolis (:func:`christoffel_from_mass`, :func:`coriolis_from_mass`): the
Christoffel symbols of the first kind of :math:`\hat M`, from its exact derivative
(forward-mode differentiation through the network), so
:math:`\dot{\hat M} - 2\hat C` is skew-symmetric.

Everything is float64. float32 would step faster, but within a fixed training time
it bought no accuracy that matters; float64 keeps the derivatives behind
:math:`\hat C` exact to 1e-12 and hands numpy its own precision.

Training (:func:`~pandalab.learning.training.train_gravity`,
:func:`~pandalab.learning.training.train_mass`) lives in
:mod:`pandalab.learning.training`, checkpoints
(:func:`~pandalab.learning.checkpoints.save_checkpoint`,
:func:`~pandalab.learning.checkpoints.load_checkpoint`) in
:mod:`pandalab.learning.checkpoints`; their names still import from here. The
``"kinematic"`` structures also run in numpy at one configuration
(:mod:`pandalab.learning.inference`), as :class:`LearnedModel` queries them.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor, nn

from pandalab import robot
from pandalab._checks import Bounds, as_choice, as_vector
from pandalab._linalg import spd_solve
from pandalab.dynamics import Q_TOLERANCE
from pandalab.errors import CheckpointError  # noqa: F401 (what load_checkpoint raises, here too)
from pandalab.learning import inference

N = robot.N_JOINTS
DTYPE = torch.float64
"""The networks' floating-point type (double precision, like the rest of pandalab)."""

_ACTIVATIONS = {"tanh": nn.Tanh, "silu": nn.SiLU}
MASS_STRUCTURES = ("kinematic", "chain", "dense")
"""Parametrisations of :class:`MassNet`, the default first."""
_DIAG_OFFSET = 1e-3          # floor of L's diagonal, normalised units: keeps L invertible


# --------------------------------------------------------------------------- #
# Networks
# --------------------------------------------------------------------------- #
def features(q: Tensor) -> Tensor:
    r"""Periodic input features :math:`[\sin q, \cos q]`, shape (B, 14) for q of shape (B, 7)."""
    return torch.cat([torch.sin(q), torch.cos(q)], dim=-1)


def _check_hidden(hidden) -> tuple[int, ...]:
    hidden = tuple(int(h) for h in hidden)
    if not hidden or min(hidden) < 1:
        raise ValueError(f"hidden must be a non-empty sequence of positive sizes, got {hidden}")
    return hidden


def _check_width(width, minimum: int) -> int:
    if (isinstance(width, bool) or not isinstance(width, (int, float, np.integer))
            or not math.isfinite(width) or int(width) != width or width < minimum):
        raise ValueError(f"width = {width!r} is outside the integers >= {minimum}")
    return int(width)


def _mlp(n_in: int, hidden: tuple[int, ...], n_out: int, activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(n_in, h, dtype=DTYPE), _ACTIVATIONS[activation]()]
        n_in = h
    layers.append(nn.Linear(n_in, n_out, dtype=DTYPE))
    return nn.Sequential(*layers)


def _softplus(x: Tensor) -> Tensor:
    """log(1 + e^x) without torch's linear cut-off above 20: its derivative is sigmoid(x)."""
    return torch.logaddexp(x, torch.zeros_like(x))


# Forward-mode derivatives by hand. torch.func.jacfwd gives the same numbers
# (tests check it) at an order of magnitude more per query in eager mode, and a
# controller asks for C at every step.  Tangents carry one extra
# axis of size K (the directions) just before the feature axis.
def _features_jvp(q: Tensor) -> Tensor:
    """d features / dq_k for every k, shape (B, 7, 14)."""
    return torch.cat([torch.diag_embed(torch.cos(q)), torch.diag_embed(-torch.sin(q))], dim=-1)


def _activation_jvp(act: nn.Module, x: Tensor, dx: Tensor) -> tuple[Tensor, Tensor]:
    if isinstance(act, nn.Tanh):
        y = torch.tanh(x)
        return y, (1 - y * y).unsqueeze(-2) * dx
    s = torch.sigmoid(x)                                   # SiLU: x s(x)
    return x * s, (s * (1 + x * (1 - s))).unsqueeze(-2) * dx


def _mlp_jvp(mlp: nn.Sequential, x: Tensor, dx: Tensor) -> tuple[Tensor, Tensor]:
    for layer in mlp:
        if isinstance(layer, nn.Linear):
            x, dx = layer(x), dx @ layer.weight.T
        else:
            x, dx = _activation_jvp(layer, x, dx)
    return x, dx


class _ChainPotential(nn.Module):
    r"""The gravitational potential energy of a serial chain of revolute joints.

    The height of a point fixed in body :math:`b` is :math:`w_b(q) \cdot p`, with
    :math:`w_b` the vertical row of body :math:`b`'s homogeneous transform (its
    vertical axis seen from the body, and the height of its origin) and :math:`p =
    [c, 1]` the point in body coordinates. Crossing joint :math:`b` multiplies
    that row by a matrix that is affine in :math:`\cos q_b, \sin q_b` (the link's
    fixed geometry composed with a rotation about the joint axis):

    .. math:: w_0 = a, \qquad w_b = w_{b-1}\, X_b(q_b), \qquad
              X_b(q) = W_{b0} + W_{b1} \cos q + W_{b2} \sin q, \qquad
              V(q) = \sum_b w_b(q) \cdot \theta_b ,

    with :math:`\theta_b` body :math:`b`'s mass times :math:`g` times its
    homogeneous centre of mass. :math:`a, W, \theta` are learned; with ``width >=
    4`` the true potential of any such chain is one of the candidates.
    """

    def __init__(self, width: int):
        super().__init__()
        r = self.width = width
        # As in _KinematicChain: start near a chain that carries the row unchanged.
        W = torch.zeros(N, 3, r, r, dtype=DTYPE)
        W[:, 0] = torch.eye(r, dtype=DTYPE)
        W += 0.3 / math.sqrt(r) * torch.randn(N, 3, r, r, dtype=DTYPE)
        # Row layout: [w, w cos q, w sin q] (1, 3r) @ (3r, r) = w X(q), one matmul per joint.
        self.transforms = nn.Parameter(W.reshape(N, 3 * r, r))
        self.base = nn.Parameter(torch.randn(r, dtype=DTYPE) / math.sqrt(r))
        self.moments = nn.Parameter(torch.randn(N, r, dtype=DTYPE) / math.sqrt(N * r))

    def _carry(self, w: Tensor, c: Tensor, s: Tensor, b: int) -> Tensor:
        """w X_b(q_b) for rows w (B, r); c, s of shape (B, 1)."""
        return torch.cat([w, c * w, s * w], dim=-1) @ self.transforms[b]

    def forward(self, q: Tensor) -> Tensor:
        """Potential energy in the units of the moments, shape (B,)."""
        c, s = torch.cos(q)[:, :, None], torch.sin(q)[:, :, None]
        w = self.base.expand(len(q), self.width)
        energy = torch.zeros(len(q), dtype=q.dtype)
        for b in range(N):
            w = self._carry(w, c[:, b], s[:, b], b)
            energy = energy + w @ self.moments[b]
        return energy

    def gradient(self, q: Tensor) -> Tensor:
        r""":math:`\partial V / \partial q`, shape (B, 7), in closed form.

        With :math:`\lambda_7 = \theta_7`, :math:`\lambda_b = \theta_b + X_{b+1}
        \lambda_{b+1}`, the potential is :math:`V = w_0 X_1 \lambda_1`, so
        :math:`\partial V / \partial q_b = w_{b-1} X_b'(q_b) \lambda_b`: one pass
        out for the rows :math:`w`, one pass in for the :math:`\lambda`. Training
        then differentiates this once, instead of differentiating autograd's
        gradient (three to four times slower here).
        """
        c, s = torch.cos(q)[:, :, None], torch.sin(q)[:, :, None]
        rows = [self.base.expand(len(q), self.width)]          # w_0 .. w_6
        for b in range(N - 1):
            rows.append(self._carry(rows[-1], c[:, b], s[:, b], b))
        r = self.width
        blocks = self.transforms.reshape(N, 3, r, r).transpose(-1, -2)   # W_bi as (r, r)
        lam = self.moments[N - 1].expand(len(q), r)
        dV = [None] * N
        for b in range(N - 1, -1, -1):
            W_lam = lam @ blocks[b]                  # (3, B, r): W_b0 lam, W_b1 lam, W_b2 lam
            dV[b] = (rows[b] * (c[:, b] * W_lam[2] - s[:, b] * W_lam[1])).sum(-1)
            if b > 0:                                # lambda_{b-1} = theta_{b-1} + X_b lambda_b
                lam = self.moments[b - 1] + W_lam[0] + c[:, b] * W_lam[1] + s[:, b] * W_lam[2]
        return torch.stack(dV, dim=-1)


GRAVITY_STRUCTURES = ("kinematic", "potential", "direct")
"""Parametrisations of :class:`GravityNet`, the default first."""


class GravityNet(nn.Module):
    r"""Learned gravity torque :math:`\hat G(q)`.

    .. math:: \hat G = s\, \frac{\partial \hat V}{\partial q}
              \;(\texttt{"kinematic"}, \texttt{"potential"}),

    .. math:: \hat G = o + s \odot \mathrm{MLP}([\sin q, \cos q]) \;(\texttt{"direct"})

    with :math:`\hat V` the potential of a learned kinematic chain
    (``"kinematic"``, see the module docstring) or an MLP of :math:`[\sin q,
    \cos q]` (``"potential"``).

    Parameters
    ----------
    hidden : sequence of int
        Hidden layer sizes of the MLP; unused by ``"kinematic"``.
    activation : {"tanh", "silu"}
        Smooth activations only: :math:`\hat G` is a derivative of the MLP in the
        potential structure. Unused by ``"kinematic"``.
    structure : {"kinematic", "potential", "direct"}
        Learn the potential energy of a chain, or of an MLP, and differentiate it;
        or learn :math:`G` itself.
    width : int
        Width of the chain's rows (``"kinematic"`` only); 4 holds any revolute chain.

    Attributes
    ----------
    offset : Tensor, shape (7,)
        Output offset [N m], set from the training labels by
        :func:`~pandalab.learning.training.train_gravity`
        and saved with the weights (a buffer); zero in the potential structures.
    scale : Tensor, shape (7,)
        Output scale [N m], set and saved the same way. In the potential structures
        it is the same for every joint: a per-joint factor would make the field
        non-conservative.

    Examples
    --------
    >>> net = GravityNet()
    >>> net(torch.zeros(3, 7, dtype=DTYPE)).shape
    torch.Size([3, 7])
    """

    output_shape = (N,)

    def __init__(self, hidden=(64, 64), activation: str = "tanh",
                 structure: str = "kinematic", width: int = 4):
        super().__init__()
        self.hidden = _check_hidden(hidden)
        self.activation = as_choice(activation, "activation", _ACTIVATIONS)
        self.structure = as_choice(structure, "structure", GRAVITY_STRUCTURES)
        self.width = _check_width(width, minimum=4)
        if structure == "kinematic":
            self.chain = _ChainPotential(self.width)
        else:
            self.mlp = _mlp(2 * N, self.hidden, 1 if structure == "potential" else N, activation)
        self.register_buffer("offset", torch.zeros(N, dtype=DTYPE))
        self.register_buffer("scale", torch.ones(N, dtype=DTYPE))

    @property
    def hparams(self) -> dict:
        """Constructor arguments as plain types (what a checkpoint stores)."""
        return {"hidden": list(self.hidden), "activation": self.activation,
                "structure": self.structure, "width": self.width}

    def energy(self, q: Tensor) -> Tensor:
        r"""Learned potential energy :math:`s\,\hat V(q)` [J] up to a constant, shape (B,)."""
        if self.structure == "direct":
            raise ValueError("energy() needs a potential structure, this net is 'direct'")
        return self.scale[0] * self._potential(q)

    def _potential(self, q: Tensor) -> Tensor:
        return self.chain(q) if self.structure == "kinematic" else self.mlp(features(q))[:, 0]

    def forward(self, q: Tensor) -> Tensor:
        """Gravity torque [N m], shape (B, 7), for joint angles q of shape (B, 7) [rad]."""
        if self.structure == "direct":
            return self.offset + self.scale * self.mlp(features(q))
        if self.structure == "kinematic":
            return self.scale * self.chain.gradient(q)
        # The torque is a derivative even at evaluation time: build the graph
        # locally, and keep it (create_graph) only when the caller differentiates.
        keep_graph = torch.is_grad_enabled()
        with torch.enable_grad():
            if not q.requires_grad:
                q = q.detach().requires_grad_(True)
            (dV,) = torch.autograd.grad(self._potential(q).sum(), q, create_graph=keep_graph)
        return self.scale * dV


class _ColumnMLPs(nn.Module):
    """Seven independent MLPs evaluated as one batched matmul per layer.

    Network j sees the features of joints j+1..7 only (the others are masked to
    zero) and outputs the seven entries of column j of L (rows above the
    diagonal are discarded).
    """

    def __init__(self, hidden: tuple[int, ...], activation: str):
        super().__init__()
        sizes = (2 * N, *hidden, N)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / math.sqrt(n_in)        # nn.Linear's default initialisation
            self.weights.append(nn.Parameter(
                torch.empty(N, n_in, n_out, dtype=DTYPE).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(
                torch.empty(N, 1, n_out, dtype=DTYPE).uniform_(-bound, bound)))
        self.act = _ACTIVATIONS[activation]()
        distal = torch.triu(torch.ones(N, N, dtype=DTYPE), diagonal=1)   # [j, k]: k > j
        self.register_buffer("input_mask", torch.cat([distal, distal], dim=1), persistent=False)

    def forward(self, phi: Tensor) -> Tensor:
        h = phi[None] * self.input_mask[:, None, :]          # (7 columns, B, 14)
        for layer, (W, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, W)
            if layer < len(self.weights) - 1:
                h = self.act(h)
        return h.permute(1, 2, 0)                            # (B, row i, column j)

    def jvp(self, phi: Tensor, dphi: Tensor) -> tuple[Tensor, Tensor]:
        """Output and its derivative along each direction of ``dphi`` (B, K, 14)."""
        B, K = dphi.shape[:2]
        h = phi[None] * self.input_mask[:, None, :]
        dh = dphi[None] * self.input_mask[:, None, None, :]  # (7, B, K, 14)
        for layer, (W, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, W)
            dh = (dh.reshape(N, B * K, -1) @ W).reshape(N, B, K, -1)
            if layer < len(self.weights) - 1:
                h, dh = _activation_jvp(self.act, h, dh)
        return h.permute(1, 2, 0), dh.permute(1, 2, 3, 0)    # (B, i, j), (B, K, i, j)


class _KinematicChain(nn.Module):
    r"""The factor :math:`F(q)` with :math:`M = F F^\top` of a serial chain of revolute joints.

    Column :math:`j` of :math:`V_b(q) \in \mathbb{R}^{r \times 7}` is the velocity that
    unit speed of joint :math:`j` gives body :math:`b`, in body :math:`b`'s frame
    (a twist when :math:`r = 6`). Crossing joint :math:`b` carries it across by a
    matrix that is affine in :math:`\cos q_b, \sin q_b` (a rotation about the
    joint axis composed with the fixed link geometry), and joint :math:`b` adds
    its own axis:

    .. math:: V_1 = s_1 e_1^\top, \qquad
              V_b = X_b(q_b)\, V_{b-1} + s_b e_b^\top, \qquad
              X_b(q) = W_{b0} + W_{b1} \cos q + W_{b2} \sin q .

    Body :math:`b`'s kinetic energy is :math:`\tfrac12 \lVert U_b V_b \dot q
    \rVert^2` (:math:`U_b^\top U_b` its inertia), so :math:`F = [(U_1 V_1)^\top
    \dots (U_7 V_7)^\top]`, of shape (7, 7r). :math:`W, s, U` are learned.
    """

    def __init__(self, width: int):
        super().__init__()
        r = self.width = width
        eye = torch.eye(r, dtype=DTYPE)
        # Start near the identity (a chain that carries velocities unchanged) with a
        # spread of 0.3 / sqrt(r), so that the six products neither blow up nor vanish.
        W = torch.zeros(N - 1, 3, r, r, dtype=DTYPE)
        W[:, 0] = eye
        W += 0.3 / math.sqrt(r) * torch.randn(N - 1, 3, r, r, dtype=DTYPE)
        # Row-vector layout: [v, v cos q, v sin q] (1, 3r) @ (3r, r) = (X(q) v)^T, one
        # matmul per joint (fewer calls than mixing three products afterwards).
        self.transforms = nn.Parameter(W.transpose(-1, -2).reshape(N - 1, 3 * r, r).contiguous())
        self.axes = nn.Parameter(torch.randn(N, r, dtype=DTYPE))
        self.inertias = nn.Parameter(torch.randn(N, r, r, dtype=DTYPE) / math.sqrt(N * r))
        # _direction[b] selects slot 1 + b of the stacked value-and-tangents in jvp().
        direction = torch.zeros(N, 1 + N, 1, 1, dtype=DTYPE)
        direction[torch.arange(N), 1 + torch.arange(N)] = 1.0
        self.register_buffer("_direction", direction, persistent=False)

    def _carry(self, V: Tensor, c: Tensor, s: Tensor, b: int) -> Tensor:
        """X_b(q_b) applied to the rows of V (..., rows, r); c, s broadcast against V."""
        return torch.cat([V, c * V, s * V], dim=-1) @ self.transforms[b - 1]

    def _axis(self, b: int, batch: int) -> Tensor:
        return self.axes[b].expand(batch, 1, self.width)

    @staticmethod
    def _pad(A: Tensor) -> Tensor:
        """Rows of joints beyond the body (which do not move it) as zeros: 7 rows."""
        return nn.functional.pad(A, (0, 0, 0, N - A.shape[-2]))

    def forward(self, q: Tensor) -> Tensor:
        """F of shape (B, 7, 7r): rows are joints."""
        c, s = torch.cos(q)[:, :, None, None], torch.sin(q)[:, :, None, None]
        # V holds only the rows of joints 1..b: the others do not move body b.
        V = self._axis(0, len(q))
        blocks = [self._pad(V @ self.inertias[0])]
        for b in range(1, N):
            V = torch.cat([self._carry(V, c[:, b], s[:, b], b), self._axis(b, len(q))], dim=1)
            blocks.append(self._pad(V @ self.inertias[b]))
        return torch.cat(blocks, dim=-1)

    def jvp(self, q: Tensor) -> tuple[Tensor, Tensor]:
        """F (B, 7, 7r) and dF/dq_k (B, 7 directions k, 7, 7r)."""
        B, r = len(q), self.width
        c, s = torch.cos(q)[:, :, None, None, None], torch.sin(q)[:, :, None, None, None]
        # Z[:, 0] is V, Z[:, 1 + k] its derivative along q_k: carrying is linear, so
        # one matmul moves both. M never depends on q_1: its derivative starts at 0.
        Z = nn.functional.pad(self.axes[0].expand(B, 1, 1, r), (0, 0, 0, 0, 0, N))
        blocks = [self._pad(Z @ self.inertias[0])]
        for b in range(1, N):
            V = Z[:, :1]
            # Product rule: d/dq_b of cos and sin in X_b(q_b), on direction b only.
            own = torch.cat([-s[:, b] * V, c[:, b] * V], dim=-1) @ self.transforms[b - 1, r:]
            Z = self._carry(Z, c[:, b], s[:, b], b) + own * self._direction[b]
            new_row = nn.functional.pad(self.axes[b].expand(B, 1, 1, r), (0, 0, 0, 0, 0, N))
            Z = torch.cat([Z, new_row], dim=2)
            blocks.append(self._pad(Z @ self.inertias[b]))
        F = torch.cat(blocks, dim=-1)
        return F[:, 0], F[:, 1:]


class MassNet(nn.Module):
    r"""Learned joint-space inertia :math:`\hat M(q)`, symmetric positive definite.

    .. math:: \begin{gathered}
              \hat M = D F F^\top D + \epsilon I \;(\texttt{"kinematic"}), \qquad
              \hat M = D L^\top L D + \epsilon I \;(\texttt{"chain"}), \\
              \hat M = D L L^\top D + \epsilon I \;(\texttt{"dense"}),
              \end{gathered}

    with :math:`L_{jj} = \mathrm{softplus}(\cdot) + 10^{-3}` and :math:`F` the
    kinematic-chain factor (see the module docstring).

    Parameters
    ----------
    hidden : sequence of int
        Hidden layer sizes (of each column's network for ``"chain"``); unused by
        ``"kinematic"``.
    activation : {"tanh", "silu"}
        Unused by ``"kinematic"``.
    structure : {"kinematic", "chain", "dense"}
        ``"kinematic"``: velocities carried joint by joint along a serial chain of
        revolute joints, :math:`F` of shape (7, 7 ``width``); ``"chain"``: column
        :math:`j` of :math:`L` from joints :math:`j+1..7`; ``"dense"``: one MLP of
        all joints (see the module docstring).
    eps : float
        Floor on the eigenvalues [kg m^2]: positive definite even if the factor is
        numerically singular. The Panda's smallest eigenvalue is about 4e-3.
    width : int
        Rows of each body's velocity in ``"kinematic"`` (6: a twist, which is exact
        for rigid bodies); unused by the other structures.

    Attributes
    ----------
    scale : Tensor, shape (7,)
        :math:`D`'s diagonal [kg^(1/2) m], from the training data (a buffer).

    Examples
    --------
    >>> M = MassNet()(torch.zeros(2, 7, dtype=DTYPE))
    >>> M.shape, bool((torch.linalg.eigvalsh(M) > 0).all())
    (torch.Size([2, 7, 7]), True)
    """

    output_shape = (N, N)

    def __init__(self, hidden=(64, 64), activation: str = "tanh",
                 structure: str = "kinematic", eps: float = 1e-6, width: int = 6):
        super().__init__()
        self.hidden = _check_hidden(hidden)
        self.activation = as_choice(activation, "activation", _ACTIVATIONS)
        self.structure = as_choice(structure, "structure", MASS_STRUCTURES)
        if not (math.isfinite(eps) and eps > 0):
            raise ValueError(f"eps = {eps} is outside (0, inf)")
        self.eps = float(eps)
        self.width = _check_width(width, minimum=1)
        if structure == "kinematic":
            self.net = _KinematicChain(self.width)
        elif structure == "chain":
            self.net = _ColumnMLPs(self.hidden, activation)
        else:
            self.net = _mlp(2 * N, self.hidden, N * N, activation)   # upper triangle unused
        self.register_buffer("scale", torch.ones(N, dtype=DTYPE))
        constant = dict(persistent=False)                     # not part of a checkpoint
        self.register_buffer("_strict_lower", torch.tril(torch.ones(N, N, dtype=DTYPE), -1),
                             **constant)
        self.register_buffer("_eye", torch.eye(N, dtype=DTYPE), **constant)

    @property
    def hparams(self) -> dict:
        """Constructor arguments as plain types (what a checkpoint stores)."""
        return {"hidden": list(self.hidden), "activation": self.activation,
                "structure": self.structure, "eps": self.eps, "width": self.width}

    def cholesky_factor(self, q: Tensor) -> Tensor:
        """Lower-triangular :math:`L(q)` with a positive diagonal, shape (B, 7, 7).

        Raises
        ------
        ValueError
            For ``structure="kinematic"``, which has no such factor (see
            :meth:`body_factor`).
        """
        if self.structure == "kinematic":
            raise ValueError("structure = 'kinematic' has no Cholesky factor L: "
                             "its factor is body_factor(q), M = D F F^T D + eps I")
        raw = self.net(features(q)).reshape(-1, N, N)
        diag = _softplus(torch.diagonal(raw, dim1=-2, dim2=-1)) + _DIAG_OFFSET
        # Masks rather than index assignment: stays usable under torch.func.vmap.
        return raw * self._strict_lower + torch.diag_embed(diag)

    def body_factor(self, q: Tensor) -> Tensor:
        r"""The kinematic-chain factor :math:`F(q)`, shape (B, 7, 7 ``width``).

        Row :math:`j` holds, body after body, :math:`U_b V_b e_j`: the square root of
        the inertia each body presents to joint :math:`j` (normalised units;
        :math:`\hat M = D F F^\top D + \epsilon I`).

        Raises
        ------
        ValueError
            Unless ``structure="kinematic"``.
        """
        if self.structure != "kinematic":
            raise ValueError(f"body_factor needs structure='kinematic', "
                             f"this net is {self.structure!r}")
        return self.net(q)

    def _raw_factor(self, q: Tensor) -> Tensor:
        return self.net(q) if self.structure == "kinematic" else self.cholesky_factor(q)

    def _factor(self, L: Tensor) -> Tensor:
        """The factor A with M = A^T A (chain: L D) or M = A A^T (dense: D L; kinematic: D F)."""
        return L * self.scale if self.structure == "chain" else self.scale[:, None] * L

    def _product(self, A: Tensor, B: Tensor) -> Tensor:
        """A^T B (chain) or A B^T (dense)."""
        if self.structure == "chain":
            return A.transpose(-1, -2) @ B
        return A @ B.transpose(-1, -2)

    def _mass(self, A: Tensor) -> Tensor:
        P = self._product(A, A)
        # A^T A is symmetric in exact arithmetic only: average to make it so in floats.
        return 0.5 * (P + P.transpose(-1, -2)) + self.eps * self._eye

    def forward(self, q: Tensor) -> Tensor:
        """Mass matrix [kg m^2], shape (B, 7, 7), for q of shape (B, 7) [rad]."""
        return self._mass(self._factor(self._raw_factor(q)))

    def mass_and_jacobian(self, q: Tensor) -> tuple[Tensor, Tensor]:
        r""":math:`\hat M(q)` (B, 7, 7) and :math:`\partial \hat M_{ij}/\partial q_k` (B, 7, 7, 7).

        Forward-mode differentiation written out layer by layer (see
        :func:`mass_jacobian`).
        """
        if self.structure == "kinematic":
            F, dF = self.net.jvp(q)
            A, dA = self._factor(F), self._factor(dF)
            half = self._product(dA, A[:, None])
            return self._mass(A), (half + half.transpose(-1, -2)).permute(0, 2, 3, 1)
        phi, dphi = features(q), _features_jvp(q)
        if self.structure == "chain":
            raw, draw = self.net.jvp(phi, dphi)
        else:
            raw, draw = _mlp_jvp(self.net, phi, dphi)
            raw, draw = raw.reshape(-1, N, N), draw.reshape(*draw.shape[:2], N, N)
        diag = torch.diagonal(raw, dim1=-2, dim2=-1)
        ddiag = torch.diagonal(draw, dim1=-2, dim2=-1)
        L = raw * self._strict_lower + torch.diag_embed(_softplus(diag) + _DIAG_OFFSET)
        dL = draw * self._strict_lower + torch.diag_embed(torch.sigmoid(diag)[:, None] * ddiag)
        A, dA = self._factor(L), self._factor(dL)
        half = self._product(dA, A[:, None])                 # dM = half + half^T
        dM = half + half.transpose(-1, -2)
        return self._mass(A), dM.permute(0, 2, 3, 1)


# --------------------------------------------------------------------------- #
# Coriolis from the learned mass matrix
# --------------------------------------------------------------------------- #
def mass_jacobian(mass_net: MassNet, q: Tensor) -> Tensor:
    r""":math:`\partial \hat M_{ij} / \partial q_k`, shape (B, 7, 7, 7), exact.

    Forward-mode differentiation propagated by hand through the network
    (:meth:`MassNet.mass_and_jacobian`): the numbers of
    ``torch.func.vmap(torch.func.jacfwd(...))`` at a tenth of the cost.
    """
    return mass_net.mass_and_jacobian(q)[1]


def christoffel_from_mass(mass_net: MassNet, q: Tensor) -> Tensor:
    r"""Christoffel symbols of the first kind of :math:`\hat M`, shape (B, 7, 7, 7).

    .. math:: \Gamma_{ijk} = \tfrac12 \left( \frac{\partial M_{ij}}{\partial q_k}
              + \frac{\partial M_{ik}}{\partial q_j} - \frac{\partial M_{jk}}{\partial q_i} \right)

    Symmetric in :math:`j, k`; ``C = Gamma @ dq``.
    """
    return _christoffel(mass_jacobian(mass_net, q))


def _christoffel(dM: Tensor | np.ndarray) -> Tensor | np.ndarray:
    """Gamma from dM[..., i, j, k] = dM_ij/dq_k, a Tensor or an ndarray."""
    dM_ikj = dM.swapaxes(-1, -2)                          # dM[..., i, k, j]
    return 0.5 * (dM + dM_ikj - dM_ikj.swapaxes(-3, -2))  # the last: dM[..., j, k, i]


def coriolis_from_mass(mass_net: MassNet, q: Tensor, dq: Tensor) -> Tensor:
    r"""Coriolis matrix :math:`C_{ij} = \sum_k \Gamma_{ijk} \dot q_k` of :math:`\hat M`, (B, 7, 7).

    Examples
    --------
    >>> net = MassNet(hidden=(8,))
    >>> coriolis_from_mass(net, torch.zeros(1, 7, dtype=DTYPE),
    ...                    torch.ones(1, 7, dtype=DTYPE)).shape
    torch.Size([1, 7, 7])
    """
    return torch.einsum("bijk,bk->bij", christoffel_from_mass(mass_net, q), dq)


def coriolis_vector(mass_net: MassNet, q: Tensor, dq: Tensor) -> Tensor:
    r"""Velocity torque :math:`\hat C(q, \dot q)\,\dot q` [N m], shape (B, 7)."""
    return torch.einsum("bij,bj->bi", coriolis_from_mass(mass_net, q, dq), dq)


# --------------------------------------------------------------------------- #
# numpy wrapper: the PandaModel interface
# --------------------------------------------------------------------------- #
class LearnedModel:
    r"""The learned networks behind :class:`~pandalab.dynamics.PandaModel`'s interface.

    Same method names, arguments, shapes and units, numpy in and out, so that a
    controller can take either. Inputs are validated as ``PandaModel`` does
    (``q`` inside the joint limits widened by ``Q_TOLERANCE``).

    Nets of the ``"kinematic"`` structure are evaluated in numpy
    (:mod:`pandalab.learning.inference`) on views of their weights
    (:class:`~pandalab.learning.inference.LiveWeights`), so the results follow any
    later change to the nets or to ``gravity_net`` and ``mass_net``; the other
    structures, and nets whose weights are not float64 on the CPU, run through torch.

    Parameters
    ----------
    gravity_net : GravityNet, optional
    mass_net : MassNet, optional
        Either may be None; the methods that need it then raise RuntimeError.

    Examples
    --------
    >>> model = LearnedModel(mass_net=MassNet(hidden=(8,)))
    >>> model.mass_matrix(robot.Q_READY).shape
    (7, 7)
    """

    def __init__(self, gravity_net: GravityNet | None = None, mass_net: MassNet | None = None):
        self.gravity_net = gravity_net
        self.mass_net = mass_net
        self.limits = robot.joint_limits()
        self._joint_angles = Bounds(self.limits.q_min, self.limits.q_max, "rad",
                                    tol=Q_TOLERANCE)
        self._gravity_weights = inference.LiveWeights(inference.GravityWeights)
        self._mass_weights = inference.LiveWeights(inference.MassWeights)

    def _q(self, q) -> np.ndarray:
        return self._joint_angles(q, "q")

    @staticmethod
    def _tensor(x: np.ndarray) -> Tensor:
        return torch.as_tensor(x, dtype=DTYPE)[None]

    def _need(self, which: str) -> nn.Module:
        net = getattr(self, which)
        if net is None:
            raise RuntimeError(f"this LearnedModel has no {which}: pass "
                               f"LearnedModel({which}=...) to use this method")
        return net

    def gravity(self, q: np.ndarray) -> np.ndarray:
        r"""Gravity torque :math:`\hat G(q)` [N m], shape (7,)."""
        net = self._need("gravity_net")
        q = self._q(q)
        weights = self._gravity_weights.of(net)
        if weights is not None:
            return inference.gravity(weights, q)
        with torch.no_grad():
            return net(self._tensor(q))[0].numpy()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        r"""Joint-space inertia :math:`\hat M(q)` [kg m^2], shape (7, 7), SPD."""
        net = self._need("mass_net")
        q = self._q(q)
        weights = self._mass_weights.of(net)
        if weights is not None:
            return inference.mass_matrix(weights, q)
        with torch.no_grad():
            return net(self._tensor(q))[0].numpy()

    def _mass_and_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """M-hat (7, 7) and dM[i, j, k] = dM_ij/dq_k (7, 7, 7) from one pass."""
        net = self._need("mass_net")
        q = self._q(q)
        weights = self._mass_weights.of(net)
        if weights is not None:
            return inference.mass_and_jacobian(weights, q)
        with torch.no_grad():
            M, dM = net.mass_and_jacobian(self._tensor(q))
        return M[0].numpy(), dM[0].numpy()

    def christoffel(self, q: np.ndarray) -> np.ndarray:
        r"""Christoffel symbols :math:`\Gamma_{ijk}` of :math:`\hat M`, shape (7, 7, 7)."""
        return _christoffel(self._mass_and_jacobian(q)[1])

    def mass_and_christoffel(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r""":meth:`mass_matrix` and :meth:`christoffel` from one pass through the mass
        network: shapes (7, 7) and (7, 7, 7)."""
        M, dM = self._mass_and_jacobian(q)
        return M, _christoffel(dM)

    def _mass_and_coriolis(self, q, dq) -> tuple[np.ndarray, np.ndarray]:
        """M-hat and C-hat from one pass through the mass network."""
        M, Gamma = self.mass_and_christoffel(q)
        return M, Gamma @ as_vector(dq, "dq", N)

    def coriolis(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        r"""Coriolis matrix :math:`\hat C(q, \dot q)` [N m s], shape (7, 7)."""
        return self._mass_and_coriolis(q, dq)[1]

    def coriolis_vector(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        r"""Velocity torque :math:`\hat C \dot q` [N m], shape (7,)."""
        return self.coriolis(q, dq) @ as_vector(dq, "dq", N)

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        r""":math:`\tau = \hat M \ddot q + \hat C \dot q + \hat G` [N m], shape (7,)."""
        ddq = as_vector(ddq, "ddq", N)
        M, C = self._mass_and_coriolis(q, dq)
        return M @ ddq + C @ as_vector(dq, "dq", N) + self.gravity(q)

    def reference_torque(self, q: np.ndarray, dq: np.ndarray, dq_r: np.ndarray,
                         ddq_r: np.ndarray) -> np.ndarray:
        r""":math:`\hat M\ddot q_r + \hat C(q, \dot q)\dot q_r + \hat G` [N m], shape (7,).

        The model term of the adaptive law (:class:`pandalab.control.AdaptiveController`).
        """
        M, C = self._mass_and_coriolis(q, dq)
        return (M @ as_vector(ddq_r, "ddq_r", N) + C @ as_vector(dq_r, "dq_r", N)
                + self.gravity(q))

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        r""":math:`\ddot q = \hat M^{-1}(\tau - \hat C \dot q - \hat G)` [rad/s^2], shape (7,)."""
        tau = as_vector(tau, "tau", N)
        M, C = self._mass_and_coriolis(q, dq)
        return spd_solve(M, tau - C @ as_vector(dq, "dq", N) - self.gravity(q))


_MOVED = {"training": ("TrainingReport", "interval_loss", "train_gravity", "train_mass"),
          "checkpoints": ("CHECKPOINT_VERSION", "save_checkpoint", "load_checkpoint")}


def __getattr__(name: str):
    """Training and checkpoints moved to their own modules; their old names here
    still import."""
    import importlib

    for module, names in _MOVED.items():
        if name in names:
            return getattr(importlib.import_module(f"pandalab.learning.{module}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
