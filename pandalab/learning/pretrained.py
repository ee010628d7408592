"""The arm model the modeling chapter learns, trained once and shipped with the package.

The control and integration chapters run their controllers on learned
networks. Training them inside those chapters would cost minutes each time, so
:func:`train` runs the modeling chapter's experiments and training once, seeded,
and writes the two checkpoints into ``pandalab/data/learned/``;
:func:`load` reads them. Beside them it trains :data:`ENSEMBLE_SIZE` more pairs, each
on a bootstrap resample of the same data, into ``ensemble/``
(:func:`load_ensemble`): where their torques disagree, the model is unsure, which
the joint filter turns into the covariance of what its model misses
(:class:`~pandalab.joint_ekf.JointEKF`'s ``ensemble``). Regenerate them all with
``python -m pandalab train`` after changing the networks or the experiments (the
checkpoints' format version and shape checks refuse stale files).

The experiments are run as a robot in a lab would run them, with dry friction
in the joints and its compensation (two-sided rests for the gravity labels,
Coulomb-subtracted probes for the mass matrix): the learned model is then the
rigid-body part of the dynamics, and friction is compensated separately.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from pandalab import dynamics
from pandalab._lifetime import write_atomic
from pandalab.errors import CheckpointError
from pandalab.learning import checkpoints, experiments, networks, training
from pandalab.learning.ensemble import ModelEnsemble

DATA_DIR = Path(__file__).resolve().parent.parent / "data" / "learned"
"""Where the shipped checkpoints live."""
GRAVITY_FILE, MASS_FILE, REPORT_FILE = "gravity.pt", "mass.pt", "report.json"
ENSEMBLE_DIR = "ensemble"
"""Folder of the bootstrap members' checkpoints, inside the model's folder."""
ENSEMBLE_SIZE = 4
"""Bootstrap members :func:`train` writes beside the model."""


def load(directory: os.PathLike | str = DATA_DIR) -> networks.LearnedModel:
    """The learned arm model: :class:`~pandalab.learning.networks.LearnedModel`.

    Raises
    ------
    CheckpointError
        A missing, stale or corrupt checkpoint, with how to regenerate it.
    """
    return _load_pair(Path(directory), GRAVITY_FILE, MASS_FILE)


def load_ensemble(directory: os.PathLike | str = DATA_DIR) -> ModelEnsemble:
    """The model (:func:`load`) and the :data:`ENSEMBLE_SIZE` bootstrap members
    :func:`train` wrote beside it.

    Raises
    ------
    CheckpointError
        A missing, stale or corrupt checkpoint, with how to regenerate it.
    """
    folder = Path(directory) / ENSEMBLE_DIR
    return ModelEnsemble(load(directory), [_load_pair(folder, *_member_files(k))
                                           for k in range(1, ENSEMBLE_SIZE + 1)])


def _member_files(k: int) -> tuple[str, str]:
    return f"gravity{k}.pt", f"mass{k}.pt"


def _load_pair(directory: Path, gravity_file: str, mass_file: str) -> networks.LearnedModel:
    nets = []
    for name, cls in ((gravity_file, networks.GravityNet), (mass_file, networks.MassNet)):
        path = directory / name
        if not path.is_file():
            raise CheckpointError(path, "a checkpoint", "no file: run `python -m pandalab train`")
        nets.append(checkpoints.load_checkpoint(path, cls))
    return networks.LearnedModel(gravity_net=nets[0], mass_net=nets[1])


REPORT_KEYS = ("seed", "n_gravity", "n_mass", "gravity_pooled_error",
               "mass_median_frobenius_error")
"""Entries every ``report.json`` written by :func:`train` has."""


def report(directory: os.PathLike | str = DATA_DIR) -> dict:
    """What :func:`train` measured when it wrote the checkpoints (sizes, errors, times).

    Raises
    ------
    CheckpointError
        A missing, unreadable or incomplete ``report.json``.
    """
    path = Path(directory) / REPORT_FILE
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as e:
        raise CheckpointError(path, "a training report",
                              "no file: run `python -m pandalab train`") from e
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(path, "a JSON training report",
                              f"an unreadable file ({type(e).__name__}: {e})") from e
    missing = [key for key in REPORT_KEYS if not isinstance(summary, dict) or key not in summary]
    if missing:
        raise CheckpointError(path, f"a training report with {', '.join(REPORT_KEYS)}",
                              f"no {', '.join(missing)}")
    return summary


def train(directory: os.PathLike | str = DATA_DIR, *, seed: int = 0, n_gravity: int = 1500,
          n_mass: int = 1500, n_test: int = 500, progress: bool = True) -> dict:
    """Collect, train, grade on held-out configurations, and write the checkpoints.

    Parameters
    ----------
    directory : path-like
        Output folder (created if missing).
    seed : int
        Seeds the experiments and the training.
    n_gravity, n_mass : int
        Rest samples and probed configurations.
    n_test : int
        Held-out configurations for grading against the true model.
    progress : bool
        Progress bars.

    Returns
    -------
    dict
        The report also written to ``report.json``.
    """
    import torch

    torch.set_num_threads(1)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    gravity_data = experiments.collect_gravity(n_gravity, seed=seed, friction="dry",
                                               compensation="two_sided", progress=progress)
    mass_data = experiments.collect_mass(n_mass, seed=seed + 1, friction="dry",
                                         compensation="coulomb", progress=progress)
    collect_s = time.perf_counter() - start
    start = time.perf_counter()
    gravity_net, _ = training.train_gravity(gravity_data, seed=seed, progress=progress)
    mass_net, _ = training.train_mass(mass_data, seed=seed, progress=progress)
    train_s = time.perf_counter() - start
    checkpoints.save_checkpoint(directory / GRAVITY_FILE, gravity_net)
    checkpoints.save_checkpoint(directory / MASS_FILE, mass_net)
    start = time.perf_counter()
    _train_ensemble(directory / ENSEMBLE_DIR, gravity_data, mass_data, seed)
    ensemble_s = time.perf_counter() - start
    summary = {
        "seed": seed, "n_gravity": len(gravity_data), "n_mass": len(mass_data),
        "collect_s": round(collect_s, 1), "train_s": round(train_s, 1),
        "ensemble_size": ENSEMBLE_SIZE, "ensemble_train_s": round(ensemble_s, 1),
        "gravity_label_error": float(experiments.gravity_label_error(gravity_data).overall),
        "mass_label_error_median": float(np.median(experiments.mass_errors(mass_data))),
        **grade(networks.LearnedModel(gravity_net, mass_net), n_test, seed + 2),
    }
    # Atomic, like the checkpoints: an interrupted run leaves the previous report.
    write_atomic(directory / REPORT_FILE, json.dumps(summary, indent=2) + "\n")
    return summary


def _train_ensemble(folder: Path, gravity_data, mass_data, seed: int) -> None:
    """Member k: both networks trained (seed ``seed + k``) on a bootstrap resample of
    the data (drawn with seed ``seed + 100 + k``), k = 1 ... :data:`ENSEMBLE_SIZE`."""
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(1, ENSEMBLE_SIZE + 1):
        rng = np.random.default_rng(seed + 100 + k)
        gravity_rows = rng.integers(0, len(gravity_data), len(gravity_data))
        mass_rows = rng.integers(0, len(mass_data), len(mass_data))
        gravity_net, _ = training.train_gravity(gravity_data.subset(gravity_rows),
                                                seed=seed + k, progress=False)
        mass_net, _ = training.train_mass(mass_data.subset(mass_rows), seed=seed + k,
                                          progress=False)
        gravity_file, mass_file = _member_files(k)
        checkpoints.save_checkpoint(folder / gravity_file, gravity_net)
        checkpoints.save_checkpoint(folder / mass_file, mass_net)


def grade(model: networks.LearnedModel, n: int = 500, seed: int = 2) -> dict:
    """Errors of a learned model against :class:`~pandalab.dynamics.PandaModel` on ``n``
    configurations drawn as the experiments draw theirs (seeded)."""
    q_test = experiments.sample_targets(n, np.random.default_rng(seed))
    with dynamics.PandaModel() as truth:
        G = np.array([truth.gravity(q) for q in q_test])
        M = np.array([truth.mass_matrix(q) for q in q_test])
    G_hat = np.array([model.gravity(q) for q in q_test])
    M_hat = np.array([model.mass_matrix(q) for q in q_test])
    frobenius = np.linalg.norm(M_hat - M, axis=(1, 2)) / np.linalg.norm(M, axis=(1, 2))
    return {
        "gravity_pooled_error": float(np.sqrt(np.mean((G_hat - G) ** 2) / np.mean(G**2))),
        "mass_median_frobenius_error": float(np.median(frobenius)),
        "mass_min_eigenvalue": float(min(np.linalg.eigvalsh(m)[0] for m in M_hat)),
    }


__all__ = ["DATA_DIR", "ENSEMBLE_SIZE", "grade", "load", "load_ensemble", "report", "train"]
