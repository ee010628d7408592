"""The learned arm model shipped in pandalab/data/learned/: it loads, and matches its report."""

import numpy as np
import pytest

from pandalab.learning import networks, pretrained


@pytest.fixture(scope="module")
def shipped():
    return pretrained.load(), pretrained.report()


def test_the_shipped_model_is_the_default_structures(shipped):
    model, _ = shipped
    assert isinstance(model, networks.LearnedModel)
    assert model.gravity_net.structure == networks.GRAVITY_STRUCTURES[0] == "kinematic"
    assert model.mass_net.structure == networks.MASS_STRUCTURES[0] == "kinematic"


def test_the_shipped_model_meets_the_modeling_targets(shipped):
    # Graded on configurations drawn with another seed than report.json's: the
    # report's figures must hold out of sample, not only on its own test set.
    model, report = shipped
    graded = pretrained.grade(model, n=200, seed=11)
    assert graded["gravity_pooled_error"] < 0.01 and graded["mass_median_frobenius_error"] < 0.03
    assert graded["mass_min_eigenvalue"] > 0
    for key in ("gravity_pooled_error", "mass_median_frobenius_error"):
        assert graded[key] == pytest.approx(report[key], rel=0.5), key


def test_the_report_describes_the_training(shipped):
    _, report = shipped
    assert set(pretrained.REPORT_KEYS) <= set(report)
    assert report["seed"] == 0 and report["n_gravity"] > 1000 and report["n_mass"] > 500
    # Compensated labels: far better than the uncompensated 2 % of the friction chapter.
    assert report["gravity_label_error"] < 0.005
    assert np.isfinite(list(report.values())).all()


def test_the_shipped_ensemble_is_bootstrap_members_near_the_model(shipped):
    """Four members, each a model of its own that meets the modeling targets, whose
    torques differ from the model's by a fraction of its error scale."""
    from pandalab import robot
    from pandalab.learning.ensemble import ModelEnsemble

    ensemble = pretrained.load_ensemble()
    assert isinstance(ensemble, ModelEnsemble) and len(ensemble) == pretrained.ENSEMBLE_SIZE
    for member in ensemble.members:
        graded = pretrained.grade(member, n=100, seed=11)
        assert graded["gravity_pooled_error"] < 0.01
        assert graded["mass_median_frobenius_error"] < 0.03
    zero = np.zeros(7)
    spread = ensemble.disagreement(robot.Q_READY, zero, np.ones(7))
    assert spread.shape == (4, 7) and 1e-4 < np.abs(spread).max() < 0.2
    assert np.all(np.abs(spread).max(axis=1) > 0)           # no member is the model


def test_an_ensemble_needs_learned_models(shipped):
    from pandalab.learning.ensemble import ModelEnsemble

    model, _ = shipped
    with pytest.raises(ValueError, match="at least 2"):
        ModelEnsemble(model, [model])
    with pytest.raises(ValueError, match=r"members\[1\]"):
        ModelEnsemble(model, [model, object()])
