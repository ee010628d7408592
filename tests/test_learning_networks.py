import inspect

import numpy as np
import pytest
import torch
from conftest import random_configurations

from pandalab import robot
from pandalab.dynamics import PandaModel
from pandalab.learning import networks as nw
from pandalab.learning.data import GravityDataset, MassDataset

DT = torch.float64


def _t(x):
    return torch.as_tensor(np.asarray(x), dtype=DT)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def samples():
    """Rest samples of the true model, 300 gravity and 150 mass-matrix configurations."""
    rng = np.random.default_rng(7)
    q = random_configurations(rng, 300)
    with PandaModel() as model:
        G = np.array([model.gravity(qi) for qi in q])
        M = np.array([model.mass_matrix(qi) for qi in q[:150]])
    gravity = GravityDataset(q, G + 0.01 * rng.standard_normal(G.shape), G_true=G)
    mass = MassDataset(q[:150], M + 1e-3 * rng.standard_normal(M.shape), M_true=M)
    return gravity, mass


def _randomised(net, seed, spread=3.0):
    """The net with weights drawn wider than the default init (harder for SPD).

    The kinematic nets multiply six (seven) transforms: they get a third of the
    spread, so that M stays within float64's reach of eps (entries up to about 1e8).
    """
    gen = torch.Generator().manual_seed(seed)
    if getattr(net, "structure", None) == "kinematic":
        spread = spread / 3
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(spread * torch.randn(p.shape, generator=gen, dtype=DT))
        if isinstance(net, nw.MassNet):
            net.scale.copy_(torch.tensor([1.4, 1.5, 0.9, 0.9, 0.2, 0.2, 0.08], dtype=DT))
    return net


STRUCTURES = list(nw.MASS_STRUCTURES)


# --------------------------------------------------------------------------- #
# MassNet: SPD, symmetry, derivatives
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("structure", STRUCTURES)
def test_mass_net_is_symmetric_positive_definite(structure, rng):
    net = _randomised(nw.MassNet(hidden=(32, 32), structure=structure), seed=1)
    q = _t(rng.uniform(-np.pi, np.pi, size=(1000, 7)))
    with torch.no_grad():
        M = net(q)
    assert M.shape == (1000, 7, 7)
    # exact: MassNet returns (P + P^T) / 2 + eps I, a commutative sum
    assert torch.equal(M, M.transpose(-1, -2))
    assert torch.linalg.eigvalsh(M).min() > 0            # >= 4e4 x its rounding here


@pytest.mark.parametrize("structure", STRUCTURES)
def test_mass_jacobian_matches_torch_func(structure, rng):
    net = _randomised(nw.MassNet(hidden=(16, 16), structure=structure, activation="silu"),
                      seed=2, spread=1.0)
    q = _t(rng.uniform(-np.pi, np.pi, size=(4, 7)))
    reference = torch.func.vmap(torch.func.jacfwd(lambda x: net(x[None])[0]))(q).detach()
    with torch.no_grad():
        M, dM = net.mass_and_jacobian(q)
        torch.testing.assert_close(M, net(q), rtol=0, atol=1e-14 * float(M.abs().max()))
    torch.testing.assert_close(dM, reference, rtol=0, atol=1e-13 * float(dM.abs().max()))


def _christoffel_fd(net, q, h=1e-5):
    """Christoffel symbols from central differences of M-hat."""
    dM = torch.empty(len(q), 7, 7, 7, dtype=DT)
    with torch.no_grad():
        for k in range(7):
            e = torch.zeros(7, dtype=DT)
            e[k] = h
            dM[..., k] = (net(q + e) - net(q - e)) / (2 * h)
    return 0.5 * (dM + dM.transpose(-1, -2) - dM.permute(0, 3, 1, 2))


@pytest.mark.parametrize("structure", STRUCTURES)
def test_christoffel_matches_finite_differences(structure, rng):
    net = _randomised(nw.MassNet(hidden=(32,), structure=structure), seed=3, spread=1.0)
    q = _t(random_configurations(rng, 5))
    gamma = nw.christoffel_from_mass(net, q)
    fd = _christoffel_fd(net, q)
    scale = float(fd.abs().max())
    assert scale > 1e-2                                  # a non-trivial field
    torch.testing.assert_close(gamma, fd, rtol=0, atol=1e-6 * scale)
    # exactly symmetric in fact: dM = half + half^T is symmetric bit for bit, and the sums
    # in Gamma_ijk and Gamma_ikj take the same terms in swapped (commutative) order
    torch.testing.assert_close(gamma, gamma.transpose(-1, -2), rtol=0, atol=1e-14)


@pytest.mark.parametrize("structure", STRUCTURES)
def test_mdot_minus_2c_is_skew_symmetric(structure, rng):
    net = _randomised(nw.MassNet(hidden=(32,), structure=structure), seed=4, spread=1.0)
    q = _t(random_configurations(rng, 5))
    dq = _t(rng.normal(size=(5, 7)))
    with torch.no_grad():
        C = nw.coriolis_from_mass(net, q, dq)
        M_dot = torch.einsum("bijk,bk->bij", nw.mass_jacobian(net, q), dq)
    N = M_dot - 2 * C
    assert float(C.abs().max()) > 1e-2
    # N + N^T = 0 up to the rounding of sums of 7 terms of the size of M_dot (up to ~500
    # here): relative to that scale, not absolute.
    scale = float(M_dot.abs().max())
    torch.testing.assert_close(N, -N.transpose(-1, -2), rtol=0, atol=1e-13 * scale)
    # the same einsum on the same C as coriolis_vector's: no rounding between them
    torch.testing.assert_close(nw.coriolis_vector(net, q, dq),
                               torch.einsum("bij,bj->bi", C, dq), rtol=0, atol=1e-14)


def test_chain_structure_column_j_ignores_joints_up_to_j(rng):
    # Column j of L depends on joints j+1..7 only: the serial-chain prior.
    net = _randomised(nw.MassNet(hidden=(16,), structure="chain"), seed=5, spread=1.0)
    q = _t(random_configurations(rng, 3))
    dL = torch.func.vmap(torch.func.jacfwd(lambda x: net.cholesky_factor(x[None])[0]))(q)
    for j in range(7):
        # exact: those inputs are masked to 0, so their tangents are 0 times the weights
        assert torch.all(dL[:, :, j, : j + 1] == 0)      # d L[:, j] / d q_{<=j}
        if j < 6:
            assert dL[:, j:, j, j + 1:].abs().max() > 0


def test_kinematic_structure_follows_the_chain(rng):
    # Row j of F holds, body by body, what joint j moves: nothing of the bodies
    # before j, and body b's block depends on joints j+1..b only (never on q_1).
    net = _randomised(nw.MassNet(structure="kinematic"), seed=6, spread=1.0)
    q = _t(random_configurations(rng, 3))
    dF = torch.func.vmap(torch.func.jacfwd(lambda x: net.body_factor(x[None])[0]))(q)
    with torch.no_grad():
        F = net.body_factor(q)
    w = net.width
    assert F.shape == (3, 7, 7 * w) and dF.shape == (3, 7, 7 * w, 7)
    # exact zeros below: padded rows, and angles that never enter a block
    for j in range(7):
        for b in range(7):
            block, dblock = F[:, j, b * w:(b + 1) * w], dF[:, j, b * w:(b + 1) * w]
            if b < j:
                assert torch.all(block == 0) and torch.all(dblock == 0)
                continue
            assert block.abs().max() > 0
            outside = [k for k in range(7) if not j < k <= b]
            assert torch.all(dblock[..., outside] == 0), (j, b)
            if b > j:
                assert dblock[..., j + 1:b + 1].abs().max() > 0


def test_kinematic_mass_matrix_ignores_joint_1(rng):
    net = _randomised(nw.MassNet(structure="kinematic"), seed=7, spread=1.0)
    q = _t(random_configurations(rng, 4))
    turned = q.clone()
    turned[:, 0] = -q[:, 0] + 0.7
    with torch.no_grad():
        assert torch.equal(net(q), net(turned))          # exact: q_1 never enters the factor


def test_kinematic_net_learns_the_panda_from_few_configurations(samples, rng):
    # The structure holds the true M: 150 configurations (1e-3 label noise) give
    # held-out errors of a few percent, where the black-box factors need thousands.
    _, mass = samples
    net, _ = nw.train_mass(mass, seed=0, lbfgs_epochs=40, progress=False)
    q = random_configurations(rng, 200)
    with PandaModel() as model:
        M = np.array([model.mass_matrix(qi) for qi in q])
    with torch.no_grad():
        M_hat = net(_t(q)).numpy()
    rel = np.linalg.norm(M_hat - M, axis=(1, 2)) / np.linalg.norm(M, axis=(1, 2))
    assert np.median(rel) < 0.03, np.median(rel)
    assert np.all(np.linalg.eigvalsh(M_hat) > 0)


def test_factor_accessors_say_which_structure_has_them():
    with pytest.raises(ValueError, match="structure = 'kinematic' has no Cholesky factor"):
        nw.MassNet().cholesky_factor(torch.zeros(1, 7, dtype=DT))
    with pytest.raises(ValueError, match="body_factor needs structure='kinematic', "
                                         "this net is 'chain'"):
        nw.MassNet(hidden=(4,), structure="chain").body_factor(torch.zeros(1, 7, dtype=DT))


# --------------------------------------------------------------------------- #
# GravityNet
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("structure", ["kinematic", "potential"])
def test_potential_gravity_is_a_conservative_field(rng, structure):
    net = _randomised(nw.GravityNet(hidden=(16, 16), structure=structure), seed=6, spread=1.0)
    q = _t(random_configurations(rng, 3))
    J = torch.func.vmap(torch.func.jacrev(lambda x: net(x[None])[0]))(q)
    torch.testing.assert_close(J, J.transpose(-1, -2), rtol=1e-12, atol=1e-12)
    # The direct MLP has no such structure.
    direct = _randomised(nw.GravityNet(hidden=(16, 16), structure="direct"), seed=6)
    J = torch.func.vmap(torch.func.jacrev(lambda x: direct(x[None])[0]))(q)
    assert (J - J.transpose(-1, -2)).abs().max() > 1e-3


@pytest.mark.parametrize("structure", ["kinematic", "potential"])
def test_potential_gravity_is_the_gradient_of_the_energy(rng, structure):
    net = _randomised(nw.GravityNet(hidden=(16,), structure=structure), seed=7, spread=1.0)
    q = _t(random_configurations(rng, 4))
    h = 1e-6
    with torch.no_grad():
        G = net(q)
        for k in range(7):
            e = torch.zeros(7, dtype=DT)
            e[k] = h
            fd = (net.energy(q + e) - net.energy(q - e)) / (2 * h)
            torch.testing.assert_close(G[:, k], fd, rtol=1e-6, atol=1e-8)
    with pytest.raises(ValueError, match="needs a potential structure, this net is 'direct'"):
        nw.GravityNet(structure="direct").energy(q)


def test_kinematic_gravity_learns_the_panda_from_few_samples(samples, rng):
    # The chain holds the true G: 300 rest samples with 0.01 N m label noise give
    # held-out errors far below the MLP potential's (about 0.6 % from 1000 samples).
    gravity, _ = samples
    net, _ = nw.train_gravity(gravity, seed=0, progress=False)
    q = random_configurations(rng, 200)
    with PandaModel() as model:
        G = np.array([model.gravity(qi) for qi in q])
    with torch.no_grad():
        G_hat = net(_t(q)).numpy()
    pooled = np.sqrt(np.mean((G_hat - G) ** 2) / np.mean(G**2))
    assert pooled < 0.003, pooled
    assert sum(p.numel() for p in net.parameters()) == 7 * 3 * 16 + 4 + 7 * 4


def test_network_arguments_are_checked():
    with pytest.raises(ValueError, match="structure = 'mlp' is not one of"):
        nw.GravityNet(structure="mlp")
    with pytest.raises(ValueError, match="activation = 'relu'"):
        nw.MassNet(activation="relu")
    with pytest.raises(ValueError, match="hidden must be a non-empty"):
        nw.MassNet(hidden=())
    with pytest.raises(ValueError, match="eps = 0.0 is outside"):
        nw.MassNet(eps=0.0)
    for width in (0, 2.5, True):
        with pytest.raises(ValueError, match=f"width = {width!r} is outside the integers"):
            nw.MassNet(width=width)
    with pytest.raises(ValueError, match="structure = 'lower' is not one of 'kinematic'"):
        nw.MassNet(structure="lower")


# --------------------------------------------------------------------------- #
# Training
# --------------------------------------------------------------------------- #
SMALL = dict(hidden=(16, 16), epochs=40, lbfgs_epochs=5, patience=100, progress=False)


def _gravity_val_loss(net, ds, report):
    idx = report.val_index
    with torch.no_grad():
        G = net(_t(ds.q[idx])).numpy()
    return float(np.mean(((G - ds.tau[idx]) / float(net.scale[0])) ** 2))


def test_training_reduces_validation_loss_and_returns_the_best(samples):
    gravity, _ = samples
    net, report = nw.train_gravity(gravity, seed=0, **SMALL)
    assert len(report.val_loss) == len(report.train_loss) == 45
    assert report.adam_epochs == 40
    assert report.best_val_loss < 0.1 * report.val_loss[0]
    # exact: one recorded float, copied
    assert report.best_val_loss == min(report.val_loss) == report.val_loss[report.best_epoch]
    assert len(report.val_index) == 60
    assert _gravity_val_loss(net, gravity, report) == pytest.approx(report.best_val_loss,
                                                                    rel=1e-12)


def test_early_stopping_stops_and_restores_the_best_weights(samples):
    gravity, _ = samples
    # A learning rate this large makes Adam bounce: validation stops improving.
    net, report = nw.train_gravity(gravity, seed=0, hidden=(16,), epochs=500,
                                   lbfgs_epochs=0, patience=5, lr=0.5, progress=False)
    assert report.stopped_early and report.stop_reason == "patience"
    assert len(report.val_loss) == report.best_epoch + 6 < 500
    assert _gravity_val_loss(net, gravity, report) == pytest.approx(report.best_val_loss,
                                                                    rel=1e-12)
    # The L-BFGS phase gets its own patience: it is not cut short by Adam's stall.
    _, both = nw.train_gravity(gravity, seed=0, hidden=(16,), epochs=500, lbfgs_epochs=3,
                               patience=5, lr=0.5, progress=False)
    assert both.adam_epochs == len(report.val_loss)
    assert len(both.val_loss) == both.adam_epochs + 3 and both.stop_reason == "epochs"
    assert both.stopped_early


def test_time_budget_ends_training(samples):
    gravity, _ = samples
    _, report = nw.train_gravity(gravity, hidden=(16,), epochs=10_000, patience=10_000,
                                 time_budget_s=0.2, progress=False)
    assert report.stop_reason == "time budget" and report.stopped_early
    assert len(report.val_loss) < 10_000 and report.wall_time_s < 5


def test_same_seed_gives_bit_identical_weights(samples):
    gravity, mass = samples
    a, _ = nw.train_gravity(gravity, seed=3, batch_size=64, **SMALL)
    b, _ = nw.train_gravity(gravity, seed=3, batch_size=64, **SMALL)
    c, _ = nw.train_gravity(gravity, seed=4, batch_size=64, **SMALL)
    for key, value in a.state_dict().items():           # exact: the same seeded run twice
        assert torch.equal(value, b.state_dict()[key]), key
    assert not torch.equal(a.chain.transforms, c.chain.transforms)
    m1, _ = nw.train_mass(mass, seed=3, **SMALL)
    m2, _ = nw.train_mass(mass, seed=3, **SMALL)
    for key, value in m1.state_dict().items():
        assert torch.equal(value, m2.state_dict()[key]), key


def test_training_leaves_the_global_random_state_alone(samples):
    gravity, _ = samples
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    nw.train_gravity(gravity, hidden=(8,), epochs=2, lbfgs_epochs=0, progress=False)
    assert torch.equal(torch.rand(3), expected)


def test_progress_false_prints_nothing(samples, capsys):
    gravity, _ = samples
    nw.train_gravity(gravity, hidden=(8,), epochs=3, lbfgs_epochs=1, progress=False)
    assert capsys.readouterr() == ("", "")
    nw.train_gravity(gravity, hidden=(8,), epochs=3, lbfgs_epochs=1, progress=True)
    assert "GravityNet" in capsys.readouterr().err            # the bar does show otherwise


def test_mass_training_learns_and_sets_scales(samples):
    _, mass = samples
    net, report = nw.train_mass(mass, seed=0, **SMALL)
    diag = np.diagonal(mass.M[np.setdiff1d(np.arange(150), report.val_index)], axis1=1, axis2=2)
    np.testing.assert_allclose(net.scale.numpy(), np.sqrt(diag.mean(axis=0)), rtol=1e-12)
    assert report.best_val_loss < 0.2 * report.val_loss[0]


def test_interval_loss_is_zero_inside_the_band(rng):
    tau = _t(rng.normal(size=(50, 7)))
    band = _t(rng.uniform(0.1, 0.5, size=(50, 7)))
    inside = tau + band * _t(rng.uniform(-1, 1, size=(50, 7)))
    # exact: relu clamps to 0, and every |u| < 1 leaves a margin far above rounding
    assert float(nw.interval_loss(inside, tau, band)) == 0.0
    outside = tau + band + 0.5                           # 0.5 N m beyond the upper edge
    assert float(nw.interval_loss(outside, tau, band)) == pytest.approx(0.25)
    assert float(nw.interval_loss(tau - band - 0.5, tau, band)) == pytest.approx(0.25)


def test_interval_training_needs_a_band(samples):
    gravity, _ = samples
    with pytest.raises(ValueError, match="loss='interval' needs ds.band"):
        nw.train_gravity(gravity, loss="interval", progress=False)
    with_band = GravityDataset(gravity.q, gravity.tau, band=np.full(gravity.tau.shape, 0.3))
    _, report = nw.train_gravity(with_band, loss="interval", **SMALL)
    assert report.best_val_loss < report.val_loss[0]


@pytest.mark.parametrize(("kwargs", "match"), [
    (dict(val_fraction=1.0), "val_fraction = 1.0 is outside"),
    (dict(val_fraction=0.001), "leaves 0 of 300"),
    (dict(patience=0), "patience = 0"),
    (dict(lr=-1.0), "lr = -1.0"),
    (dict(batch_size=0), "batch_size = 0"),
    (dict(epochs=0, lbfgs_epochs=0), "at least 1"),
    (dict(time_budget_s=0.0), "time_budget_s = 0.0"),
    (dict(loss="l1"), "loss = 'l1'"),
])
def test_training_arguments_are_checked(samples, kwargs, match):
    with pytest.raises(ValueError, match=match):
        nw.train_gravity(samples[0], progress=False, **kwargs)


# --------------------------------------------------------------------------- #
# LearnedModel
# --------------------------------------------------------------------------- #
QUERIES = ("gravity", "mass_matrix", "christoffel", "coriolis", "coriolis_vector",
           "inverse_dynamics", "forward_dynamics")


@pytest.fixture(scope="module")
def learned():
    torch.manual_seed(0)
    return nw.LearnedModel(_randomised(nw.GravityNet(hidden=(16,)), 8, spread=0.5),
                           _randomised(nw.MassNet(hidden=(16,)), 9, spread=0.5))


def test_learned_model_has_panda_model_interface():
    for name in QUERIES:
        ours = inspect.signature(getattr(nw.LearnedModel, name))
        theirs = inspect.signature(getattr(PandaModel, name))
        assert list(ours.parameters) == list(theirs.parameters), name


def test_learned_model_shapes_and_consistency(learned, rng):
    q, dq, ddq = random_configurations(rng, 1)[0], rng.normal(size=7), rng.normal(size=7)
    G, M = learned.gravity(q), learned.mass_matrix(q)
    C, c = learned.coriolis(q, dq), learned.coriolis_vector(q, dq)
    assert G.shape == (7,) and M.shape == (7, 7) and C.shape == (7, 7) and c.shape == (7,)
    assert learned.christoffel(q).shape == (7, 7, 7)
    np.testing.assert_allclose(learned.christoffel(q) @ dq, C, atol=1e-14)
    tau = learned.inverse_dynamics(q, dq, ddq)
    np.testing.assert_allclose(tau, M @ ddq + C @ dq + G, atol=1e-12)
    np.testing.assert_allclose(learned.forward_dynamics(q, dq, tau), ddq, atol=1e-8)
    with torch.no_grad():                  # numpy's products, torch's to rounding
        G_torch = learned.gravity_net(_t(q)[None])[0].numpy()
    np.testing.assert_allclose(G, G_torch, rtol=1e-12, atol=1e-12 * np.abs(G_torch).max())
    M_once, Gamma_once = learned.mass_and_christoffel(q)   # one pass for both
    np.testing.assert_allclose(M_once, M, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Gamma_once, learned.christoffel(q), rtol=0, atol=1e-12)


@pytest.mark.parametrize(("method", "args", "match"), [
    ("gravity", (np.zeros(6),), r"q must have shape \(7,\), got \(6,\)"),
    ("mass_matrix", ([0, 0, 0, np.nan, 0, 0, 0],), r"q\[3\] = nan is not finite"),
    ("gravity", (np.full(7, 3.5),), r"q\[0\] = 3.5000 rad is outside"),
    ("coriolis", (robot.Q_READY, np.zeros(8)), r"dq must have shape \(7,\)"),
    ("inverse_dynamics", (robot.Q_READY, np.zeros(7), [np.inf] * 7), r"ddq\[0\] = inf"),
])
def test_learned_model_validates_input(learned, method, args, match):
    with pytest.raises(ValueError, match=match):
        getattr(learned, method)(*args)


def test_learned_model_without_a_net_says_which():
    model = nw.LearnedModel(gravity_net=nw.GravityNet(hidden=(4,)))
    assert model.gravity(robot.Q_READY).shape == (7,)
    with pytest.raises(RuntimeError, match="no mass_net"):
        model.coriolis(robot.Q_READY, np.zeros(7))
    with pytest.raises(RuntimeError, match="no gravity_net"):
        nw.LearnedModel().gravity(robot.Q_READY)


# --------------------------------------------------------------------------- #
# Checkpoints
# --------------------------------------------------------------------------- #
@pytest.mark.parametrize("net", [
    nw.GravityNet(width=5), nw.GravityNet(hidden=(8, 8), structure="potential"),
    nw.GravityNet(hidden=(8,), structure="direct"),
    nw.MassNet(width=4), nw.MassNet(hidden=(8,), structure="chain"),
    nw.MassNet(hidden=(8,), structure="dense", eps=1e-4)],
    ids=["gravity kinematic", "potential", "direct", "mass kinematic", "chain", "dense"])
def test_checkpoint_round_trip(tmp_path, net, rng):
    net = _randomised(net, seed=10, spread=0.5)
    with torch.no_grad():
        if isinstance(net, nw.GravityNet):
            net.scale.fill_(12.5)
    path = tmp_path / "net.pt"
    nw.save_checkpoint(path, net)
    assert [p.name for p in tmp_path.iterdir()] == ["net.pt"]     # no temporary left over
    loaded = nw.load_checkpoint(path, type(net))
    assert type(loaded) is type(net) and loaded.hparams == net.hparams
    q = _t(random_configurations(rng, 5))
    with torch.no_grad():                                # exact: the same weights, same pass
        assert torch.equal(loaded(q), net(q))


def _payload(net):
    return {"format_version": nw.CHECKPOINT_VERSION, "class": type(net).__name__,
            "hparams": net.hparams, "input_shape": [7], "output_shape": list(net.output_shape),
            "state_dict": net.state_dict()}


@pytest.mark.parametrize(("edit", "match"), [
    (dict(format_version=4), "expected format version 1, 2 or 3, found version 4"),
    (dict(**{"class": "PandaModel"}), "expected class GravityNet or MassNet, found class"),
    (dict(output_shape=[7, 7]), r"expected output_shape \[7\], found \[7, 7\]"),
    (dict(input_shape=[9]), r"expected input_shape \[7\], found \[9\]"),
    (dict(hparams={"hidden": [8], "structure": "potential", "activation": "tanh",
                   "depth": 3}), "hyper-parameters"),
    (dict(hparams={"hidden": [9], "structure": "potential", "activation": "tanh"}),
     "mismatched weights"),
])
def test_checkpoint_with_a_wrong_header_is_rejected(tmp_path, edit, match):
    path = tmp_path / "bad.pt"
    payload = _payload(nw.GravityNet(hidden=(8,)))
    payload.update(edit)
    torch.save(payload, path)
    with pytest.raises(nw.CheckpointError, match=match) as info:
        nw.load_checkpoint(path)
    assert info.value.path == path and "bad.pt" in str(info.value)


def test_version_1_checkpoint_still_loads(tmp_path, rng):
    # Version 1 wrote MassNet hyper-parameters without width (chain and dense only).
    net = _randomised(nw.MassNet(hidden=(8,), structure="chain"), seed=11, spread=0.5)
    payload = _payload(net)
    payload["format_version"] = 1
    del payload["hparams"]["width"]
    path = tmp_path / "v1.pt"
    torch.save(payload, path)
    loaded = nw.load_checkpoint(path, nw.MassNet)
    q = _t(random_configurations(rng, 3))
    with torch.no_grad():                                # exact: the same weights, same pass
        assert torch.equal(loaded(q), net(q))


def test_checkpoint_of_another_class_is_rejected(tmp_path):
    path = tmp_path / "mass.pt"
    nw.save_checkpoint(path, nw.MassNet(hidden=(4,)))
    with pytest.raises(nw.CheckpointError,
                       match="expected class GravityNet, found class 'MassNet'"):
        nw.load_checkpoint(path, nw.GravityNet)


def test_checkpoint_missing_keys_is_rejected(tmp_path):
    path = tmp_path / "list.pt"
    torch.save([1, 2, 3], path)
    with pytest.raises(nw.CheckpointError, match="a dict with keys format_version"):
        nw.load_checkpoint(path)


def test_truncated_or_random_files_are_rejected(tmp_path, rng):
    good = tmp_path / "good.pt"
    nw.save_checkpoint(good, nw.MassNet(hidden=(8,)))
    data = good.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(rng.integers(0, 256, size=4096, dtype=np.uint8).tobytes())
    for path in (truncated, garbage):
        with pytest.raises(nw.CheckpointError, match="found an unreadable file"):
            nw.load_checkpoint(path)
    with pytest.raises(FileNotFoundError, match="no checkpoint file"):
        nw.load_checkpoint(tmp_path / "missing.pt")


def test_save_checkpoint_rejects_other_modules(tmp_path):
    with pytest.raises(ValueError, match="GravityNet or MassNet, got Linear"):
        nw.save_checkpoint(tmp_path / "x.pt", torch.nn.Linear(2, 2))


def test_learned_reference_torque_is_m_ddq_r_plus_c_dq_r_plus_g(rng):
    torch.manual_seed(0)
    model = nw.LearnedModel(nw.GravityNet(hidden=(8,)), nw.MassNet(hidden=(8,)))
    q = robot.Q_READY + 0.1
    dq, dq_r, ddq_r = rng.normal(size=(3, 7))
    expected = (model.mass_matrix(q) @ ddq_r + model.coriolis(q, dq) @ dq_r
                + model.gravity(q))
    np.testing.assert_allclose(model.reference_torque(q, dq, dq_r, ddq_r), expected, atol=1e-12)


def test_training_and_checkpoints_moved_and_their_old_names_still_import():
    from pandalab.learning import checkpoints, training

    for name in ("TrainingReport", "interval_loss", "train_gravity", "train_mass"):
        assert getattr(nw, name) is getattr(training, name)
    for name in ("CHECKPOINT_VERSION", "save_checkpoint", "load_checkpoint"):
        assert getattr(nw, name) == getattr(checkpoints, name)
    with pytest.raises(AttributeError, match="no attribute 'train_everything'"):
        _ = nw.train_everything
