r"""Training the learned networks of :mod:`pandalab.learning.networks` with torch.

Adam, then L-BFGS, on a held-out split with patience; :func:`train_gravity` fits a
:class:`~pandalab.learning.networks.GravityNet` to rest samples,
:func:`train_mass` a :class:`~pandalab.learning.networks.MassNet` to measured mass
matrices.

These networks are small: more torch threads add overhead without speed, and
contend with anything else running, so call
``torch.set_num_threads(1)`` before training (the library leaves that global alone,
except for the duration of a :func:`pandalab.task.pick_and_place`, which restores it).
Training ends on its epoch counts or on patience; ``time_budget_s`` caps either.
Most of the mass network's progress is L-BFGS's: after the Adam epochs the error
is still large, but Adam's start helps, L-BFGS from it ending closer than from
the initial weights.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm  # text bars: tqdm.auto warns in a kernel without ipywidgets

from pandalab._checks import as_choice
from pandalab.learning.data import GravityDataset, MassDataset
from pandalab.learning.networks import (
    DTYPE,
    GravityNet,
    MassNet,
    N,
)

_SCALE_FLOOR = 1e-3          # per-joint output scale floor, relative to the largest


@dataclass(frozen=True)
class TrainingReport:
    """What happened during :func:`train_gravity` or :func:`train_mass`.

    Losses are in the normalised units of the training loss (dimensionless),
    one entry per epoch: Adam epochs first, then L-BFGS epochs.
    """

    #: Training loss, one entry per epoch.
    train_loss: tuple[float, ...]
    #: Validation loss, one entry per epoch.
    val_loss: tuple[float, ...]
    #: Index into the histories of the weights returned.
    best_epoch: int
    #: Validation loss of the weights returned.
    best_val_loss: float
    #: Epochs run by Adam; the rest of the history is L-BFGS.
    adam_epochs: int
    #: Wall-clock time of the training [s].
    wall_time_s: float
    #: Patience or the time budget ended a phase early.
    stopped_early: bool
    #: What ended the last phase, ``"epochs"``, ``"patience"`` or ``"time budget"``.
    stop_reason: str
    #: The samples kept out of training, indices into the dataset.
    val_index: np.ndarray


@dataclass
class _Fit:
    """Training state shared by the two phases."""

    net: nn.Module
    loss: Callable[[Tensor, Tensor], Tensor]
    train: tuple[Tensor, Tensor]
    val: tuple[Tensor, Tensor]
    patience: int
    deadline: float
    bar: tqdm
    train_loss: list[float]
    val_loss: list[float]
    best: tuple[float, int, dict]
    reasons: list[str]
    phase_start: int = 0       # patience counts from here or the best epoch, the later

    def start_phase(self) -> None:
        self.phase_start = len(self.val_loss)

    def val_value(self) -> float:
        with torch.no_grad():
            return float(self.loss(self.net(self.val[0]), self.val[1]))

    def record(self, train_value: float) -> bool:
        """Log an epoch; True when the phase must stop (patience or time budget)."""
        value = self.val_value()
        self.train_loss.append(train_value)
        self.val_loss.append(value)
        epoch = len(self.val_loss) - 1
        if value < self.best[0]:
            self.best = (value, epoch, {k: v.clone() for k, v in self.net.state_dict().items()})
        self.bar.update(1)
        self.bar.set_postfix(train=f"{train_value:.3g}", val=f"{value:.3g}")
        if epoch - max(self.best[1], self.phase_start) >= self.patience:
            self.reasons.append("patience")
        elif time.perf_counter() > self.deadline:
            self.reasons.append("time budget")
        else:
            return False
        return True


def _adam_phase(fit: _Fit, epochs: int, lr: float, batch_size: int | None,
                generator: torch.Generator) -> None:
    opt = torch.optim.Adam(fit.net.parameters(), lr=lr)
    X, Y = fit.train
    n = len(X)
    for _ in range(epochs):
        order = torch.randperm(n, generator=generator) if batch_size else torch.arange(n)
        total = 0.0
        for start in range(0, n, batch_size or n):
            idx = order[start:start + (batch_size or n)]
            opt.zero_grad()
            value = fit.loss(fit.net(X[idx]), Y[idx])
            value.backward()
            opt.step()
            total += float(value.detach()) * len(idx)
        if fit.record(total / n):
            return
    fit.reasons.append("epochs")


def _lbfgs_phase(fit: _Fit, epochs: int, iterations: int) -> None:
    # Start the polish from the best weights Adam found, full batch.
    fit.net.load_state_dict(fit.best[2])
    fit.start_phase()
    opt = torch.optim.LBFGS(fit.net.parameters(), lr=1.0, max_iter=iterations,
                            history_size=50, line_search_fn="strong_wolfe",
                            tolerance_grad=0.0, tolerance_change=0.0)
    X, Y = fit.train

    def closure() -> Tensor:
        opt.zero_grad()
        value = fit.loss(fit.net(X), Y)
        value.backward()
        return value

    for _ in range(epochs):
        if fit.record(float(opt.step(closure).detach())):
            break
    else:
        fit.reasons.append("epochs")


def _split(n: int, val_fraction: float, generator: torch.Generator) -> tuple[Tensor, Tensor]:
    if not 0 < val_fraction < 1:
        raise ValueError(f"val_fraction = {val_fraction} is outside (0, 1)")
    n_val = round(n * val_fraction)
    if n_val < 1 or n_val > n - 1:
        raise ValueError(f"val_fraction = {val_fraction} leaves {n_val} of {n} samples "
                         f"for validation; need at least one in each split")
    order = torch.randperm(n, generator=generator)
    return order[n_val:], order[:n_val]


def _check_training(epochs: int, lbfgs_epochs: int, patience: int, lr: float,
                    batch_size: int | None, time_budget_s: float | None) -> None:
    for name, value in (("epochs", epochs), ("lbfgs_epochs", lbfgs_epochs)):
        if value < 0:
            raise ValueError(f"{name} = {value} is outside [0, inf)")
    if epochs + lbfgs_epochs < 1:
        raise ValueError("epochs + lbfgs_epochs must be at least 1, got 0")
    if patience < 1:
        raise ValueError(f"patience = {patience} is outside [1, inf)")
    if not (math.isfinite(lr) and lr > 0):
        raise ValueError(f"lr = {lr} is outside (0, inf)")
    if batch_size is not None and batch_size < 1:
        raise ValueError(f"batch_size = {batch_size} is outside [1, inf) (or None: full batch)")
    if time_budget_s is not None and not time_budget_s > 0:
        raise ValueError(f"time_budget_s = {time_budget_s} is outside (0, inf) (or None)")


def _train(net: nn.Module, loss: Callable[[Tensor, Tensor], Tensor],
           data: tuple[Tensor, Tensor], split: tuple[Tensor, Tensor], generator: torch.Generator,
           *, epochs: int, lbfgs_epochs: int, lbfgs_iterations: int, patience: int, lr: float,
           batch_size: int | None, progress: bool, time_budget_s: float | None,
           ) -> TrainingReport:
    """Adam, then an L-BFGS polish, each with early stopping; returns the best weights."""
    start = time.perf_counter()
    X, Y = data
    train_idx, val_idx = split
    deadline = start + (time_budget_s if time_budget_s is not None else math.inf)
    with tqdm(total=epochs + lbfgs_epochs, desc=type(net).__name__, disable=not progress,
              leave=False) as bar:
        fit = _Fit(net, loss, (X[train_idx], Y[train_idx]), (X[val_idx], Y[val_idx]),
                   patience, deadline, bar, [], [], (math.inf, -1, net.state_dict()), [])
        if epochs:
            _adam_phase(fit, epochs, lr, batch_size, generator)
        adam_epochs = len(fit.val_loss)
        if lbfgs_epochs and time.perf_counter() < deadline:
            _lbfgs_phase(fit, lbfgs_epochs, lbfgs_iterations)
    net.load_state_dict(fit.best[2])
    return TrainingReport(
        train_loss=tuple(fit.train_loss), val_loss=tuple(fit.val_loss),
        best_epoch=fit.best[1], best_val_loss=fit.best[0], adam_epochs=adam_epochs,
        wall_time_s=time.perf_counter() - start,
        stopped_early=any(r != "epochs" for r in fit.reasons),
        stop_reason=fit.reasons[-1] if fit.reasons else "epochs",
        val_index=val_idx.numpy())


def interval_loss(G_hat: Tensor, tau: Tensor, band: Tensor) -> Tensor:
    r"""Squared hinge outside the friction band, averaged over samples and joints.

    .. math:: \ell = \overline{\max(0,\ |\hat G - \tau| - b)^2}

    Zero wherever the prediction lies in :math:`[\tau - b, \tau + b]`: at rest
    under dry friction the true :math:`G` can be anywhere in that interval.
    """
    return torch.relu((G_hat - tau).abs() - band).square().mean()


def train_gravity(ds: GravityDataset, *, seed: int = 0, hidden=(64, 64),
                  activation: str = "tanh", structure: str = "kinematic", width: int = 4,
                  epochs: int = 200, lbfgs_epochs: int = 300, val_fraction: float = 0.2,
                  patience: int = 30, lr: float = 3e-3, batch_size: int | None = None,
                  progress: bool = True, loss: str = "mse",
                  time_budget_s: float | None = None) -> tuple[GravityNet, TrainingReport]:
    r"""Fit a :class:`GravityNet` to rest samples.

    .. math:: \ell_\text{mse} = \overline{\left((\hat G(q) - \tau) / \sigma\right)^2}, \qquad
              \ell_\text{interval} = \overline{\max(0, |\hat G - \tau| - b)^2} / \sigma^2

    with :math:`\sigma` the RMS of the training labels over all joints (so every
    joint counts in N m, like the error we care about). A share ``val_fraction``
    of the samples, drawn with ``seed``, is kept out of training; ``epochs`` of
    Adam (full batch unless ``batch_size``) are followed by ``lbfgs_epochs`` of
    full-batch L-BFGS (10 iterations each). Each phase stops when the validation
    loss has not improved for ``patience`` epochs; the weights with the best
    validation loss are returned.

    Parameters
    ----------
    ds : GravityDataset
    seed : int
        Seeds the weights, the split and the mini-batches; the caller's global
        torch random state is left as it was.
    hidden, activation, structure, width
        Passed to :class:`GravityNet`.
    loss : {"mse", "interval"}
        ``"interval"`` needs ``ds.band`` (dry friction: see :func:`interval_loss`).
    time_budget_s : float, optional
        Wall-clock limit for the whole run [s].
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    (GravityNet, TrainingReport)

    Raises
    ------
    ValueError
        ``loss="interval"`` without ``ds.band``, or an argument out of range.
    """
    as_choice(loss, "loss", ("mse", "interval"))
    if loss == "interval" and ds.band is None:
        raise ValueError("loss='interval' needs ds.band (the friction half-width), "
                         "but this GravityDataset has band=None")
    _check_training(epochs, lbfgs_epochs, patience, lr, batch_size, time_budget_s)
    q = torch.as_tensor(np.asarray(ds.q), dtype=DTYPE)
    tau = torch.as_tensor(np.asarray(ds.tau), dtype=DTYPE)
    band = torch.as_tensor(np.asarray(ds.band if ds.band is not None else np.zeros_like(ds.tau)),
                           dtype=DTYPE)
    generator = torch.Generator().manual_seed(seed)
    train_idx, val_idx = _split(len(ds), val_fraction, generator)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = GravityNet(hidden, activation, structure, width)
    sigma = _set_gravity_scales(net, tau[train_idx])

    def objective(G_hat: Tensor, target: Tensor) -> Tensor:
        if loss == "mse":
            return ((G_hat - target[:, :N]) / sigma).square().mean()
        return interval_loss(G_hat, target[:, :N], target[:, N:]) / sigma**2

    report = _train(net, objective, (q, torch.cat([tau, band], dim=1)), (train_idx, val_idx),
                    generator, epochs=epochs, lbfgs_epochs=lbfgs_epochs, lbfgs_iterations=10,
                    patience=patience, lr=lr, batch_size=batch_size, progress=progress,
                    time_budget_s=time_budget_s)
    return net, report


def _set_gravity_scales(net: GravityNet, tau: Tensor) -> Tensor:
    """Set the output buffers from training labels; return their RMS over all joints."""
    sigma = tau.square().mean().sqrt()
    with torch.no_grad():
        if net.structure != "direct":
            net.scale.fill_(float(sigma))
        else:
            std = tau.std(dim=0)
            net.offset.copy_(tau.mean(dim=0))
            # Joint 1 carries no gravity, only noise: do not blow its noise up to unit size.
            net.scale.copy_(torch.clamp(std, min=_SCALE_FLOOR * float(std.max())))
    return sigma


def train_mass(ds: MassDataset, *, seed: int = 0, hidden=(64, 64), activation: str = "tanh",
               structure: str = "kinematic", eps: float = 1e-6, epochs: int = 200,
               lbfgs_epochs: int = 300, val_fraction: float = 0.2, patience: int = 30,
               lr: float = 3e-3, batch_size: int | None = None, progress: bool = True,
               time_budget_s: float | None = None,
               width: int = 6) -> tuple[MassNet, TrainingReport]:
    r"""Fit a :class:`MassNet` to estimated mass matrices.

    .. math:: \ell = \overline{\lVert D^{-1} (\hat M(q) - M) D^{-1} \rVert_F^2}

    The Frobenius error in the units of :math:`D` (the per-joint scale, the square
    root of the mean of :math:`M_{jj}` over the training data): without it the
    shoulder's entries of up to 3.7 kg m^2 drown the wrist's 0.007 kg m^2, which
    the plain Frobenius loss then learns with errors near 100%.
    The split, phases, early stopping and the remaining arguments are those of
    :func:`train_gravity`; ``hidden``, ``activation``, ``structure``, ``eps`` and
    ``width`` go to :class:`MassNet`.

    Returns
    -------
    (MassNet, TrainingReport)
    """
    _check_training(epochs, lbfgs_epochs, patience, lr, batch_size, time_budget_s)
    q = torch.as_tensor(np.asarray(ds.q), dtype=DTYPE)
    M = torch.as_tensor(np.asarray(ds.M), dtype=DTYPE)
    generator = torch.Generator().manual_seed(seed)
    train_idx, val_idx = _split(len(ds), val_fraction, generator)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = MassNet(hidden, activation, structure, eps, width)
    diag = torch.diagonal(M[train_idx], dim1=-2, dim2=-1)
    with torch.no_grad():
        net.scale.copy_(diag.clamp(min=0).mean(dim=0).sqrt())
    weight = 1.0 / (net.scale[:, None] * net.scale[None, :])

    def objective(M_hat: Tensor, target: Tensor) -> Tensor:
        return ((M_hat - target) * weight).square().sum(dim=(-2, -1)).mean()

    report = _train(net, objective, (q, M), (train_idx, val_idx), generator,
                    epochs=epochs, lbfgs_epochs=lbfgs_epochs, lbfgs_iterations=10,
                    patience=patience, lr=lr, batch_size=batch_size, progress=progress,
                    time_budget_s=time_budget_s)
    return net, report


