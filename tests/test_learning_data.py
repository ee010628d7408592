import numpy as np
import pytest

from pandalab.learning.data import GravityDataset, MassDataset


def test_gravity_dataset_subsets_every_field():
    q, tau = np.zeros((4, 7)), np.arange(28.0).reshape(4, 7)
    ds = GravityDataset(q, tau, band=np.ones((4, 7)), G_true=tau)
    part = ds.subset(np.array([0, 2]))
    assert len(part) == 2
    np.testing.assert_array_equal(part.tau, tau[[0, 2]])
    assert part.band.shape == (2, 7) and part.G_true.shape == (2, 7)


def test_mass_dataset_subsets_and_keeps_missing_truth_missing():
    ds = MassDataset(np.zeros((3, 7)), np.tile(np.eye(7), (3, 1, 1)))
    part = ds.subset(np.array([True, False, True]))
    assert len(part) == 2 and part.M_true is None


@pytest.mark.parametrize("make, match", [
    (lambda: GravityDataset(np.zeros((3, 6)), np.zeros((3, 7))), r"q must have shape \(N, 7\)"),
    (lambda: GravityDataset(np.zeros((3, 7)), np.zeros((2, 7))), "tau has 2 rows, expected 3"),
    (lambda: GravityDataset(np.zeros((1, 7)), np.full((1, 7), np.nan)), "tau contains NaN"),
    (lambda: MassDataset(np.zeros((2, 7)), np.zeros((2, 7))), r"M must have shape \(N, 7, 7\)"),
])
def test_bad_datasets_are_rejected(make, match):
    with pytest.raises(ValueError, match=match):
        make()
