"""The numpy evaluation of the kinematic networks against torch's, and LearnedModel on it."""

import numpy as np
import pytest
import torch
from conftest import random_configurations

from pandalab.learning import inference, pretrained
from pandalab.learning import networks as nw

RTOL = 1e-12


def _t(x):
    return torch.as_tensor(np.asarray(x), dtype=nw.DTYPE)


def _close(actual, desired):
    """Agreement to RTOL, with an absolute floor at RTOL times the largest entry."""
    np.testing.assert_allclose(actual, desired, rtol=RTOL,
                               atol=RTOL * np.abs(desired).max())


def _trained_like(net, seed, spread=0.0):
    """``net`` at torch's seeded initialisation, every weight moved by ``spread`` times a
    normal draw, and output scales as training sets them (a gravity offset too: the
    kinematic structure must ignore it, as GravityNet.forward does)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(spread * torch.randn(p.shape, generator=gen, dtype=nw.DTYPE))
        if isinstance(net, nw.GravityNet):
            net.scale.fill_(12.5)
            net.offset.copy_(torch.randn(7, generator=gen, dtype=nw.DTYPE))
        else:
            net.scale.copy_(torch.tensor([1.4, 1.5, 0.9, 0.9, 0.2, 0.2, 0.08], dtype=nw.DTYPE))
    return net


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def shipped():
    return pretrained.load()


def _gravity_nets():
    torch.manual_seed(0)
    return [_trained_like(nw.GravityNet(), 1), _trained_like(nw.GravityNet(width=5), 2, 0.1)]


def _mass_nets():
    torch.manual_seed(0)
    return [_trained_like(nw.MassNet(), 3),
            _trained_like(nw.MassNet(width=4, eps=1e-4), 4, 0.1)]


# --------------------------------------------------------------------------- #
# numpy against torch
# --------------------------------------------------------------------------- #
def _check_gravity(net, q):
    weights = inference.GravityWeights.of(net)
    G = np.array([inference.gravity(weights, qi) for qi in q])
    with torch.no_grad():
        _close(G, net(_t(q)).numpy())


def _check_mass(net, q):
    weights = inference.MassWeights.of(net)
    M, dM = map(np.array, zip(*(inference.mass_and_jacobian(weights, qi) for qi in q),
                              strict=True))
    with torch.no_grad():
        M_torch, dM_torch = net.mass_and_jacobian(_t(q))
    _close(M, M_torch.numpy())
    _close(dM, dM_torch.numpy())
    _close(np.array([inference.mass_matrix(weights, qi) for qi in q]), M_torch.numpy())


@pytest.mark.parametrize("index", [0, 1], ids=["initial", "perturbed, width 5"])
def test_gravity_matches_torch(index, rng):
    _check_gravity(_gravity_nets()[index], random_configurations(rng, 300))


@pytest.mark.parametrize("index", [0, 1], ids=["initial", "perturbed, width 4"])
def test_mass_and_its_jacobian_match_torch(index, rng):
    _check_mass(_mass_nets()[index], random_configurations(rng, 300))


def test_the_shipped_networks_match_torch(shipped, rng):
    q = random_configurations(rng, 200)
    _check_gravity(shipped.gravity_net, q)
    _check_mass(shipped.mass_net, q)


def test_mass_jacobian_matches_finite_differences(rng):
    weights = inference.MassWeights.of(_mass_nets()[1])
    q, h = random_configurations(rng, 1)[0], 1e-6
    _, dM = inference.mass_and_jacobian(weights, q)
    for k in range(7):
        step = h * np.eye(7)[k]
        central = (inference.mass_matrix(weights, q + step)
                   - inference.mass_matrix(weights, q - step)) / (2 * h)
        np.testing.assert_allclose(dM[:, :, k], central, rtol=1e-6,
                                   atol=1e-7 * np.abs(dM).max())


def test_snapshots_are_float64_copies():
    net = _mass_nets()[0]
    weights = inference.MassWeights.of(net)
    before = weights.inertias.copy()
    with torch.no_grad():
        net.net.inertias.mul_(2.0)
    np.testing.assert_array_equal(weights.inertias, before)
    assert all(a.dtype == np.float64 for a in (weights.transforms, weights.axes,
                                                weights.inertias, weights.scale))


@pytest.mark.parametrize(("snapshot", "net", "match"), [
    (inference.GravityWeights.of, nw.GravityNet(hidden=(4,), structure="potential"),
     "needs structure='kinematic', this GravityNet is 'potential'"),
    (inference.MassWeights.of, nw.MassNet(hidden=(4,), structure="chain"),
     "needs structure='kinematic', this MassNet is 'chain'"),
])
def test_mlp_structures_have_no_snapshot(snapshot, net, match):
    with pytest.raises(ValueError, match=match):
        snapshot(net)


# --------------------------------------------------------------------------- #
# LearnedModel on numpy: the torch path's results
# --------------------------------------------------------------------------- #
def _torch_terms(gravity_net, mass_net, q, dq):
    """G, M, Gamma, C of the nets through torch, for one configuration."""
    q_t, dq_t = _t(q)[None], _t(dq)[None]
    with torch.no_grad():
        return (gravity_net(q_t)[0].numpy(), mass_net(q_t)[0].numpy(),
                nw.christoffel_from_mass(mass_net, q_t)[0].numpy(),
                nw.coriolis_from_mass(mass_net, q_t, dq_t)[0].numpy())


def _check_model(model, q, dq, ddq):
    G, M, Gamma, C = _torch_terms(model.gravity_net, model.mass_net, q, dq)
    _close(model.gravity(q), G)
    _close(model.mass_matrix(q), M)
    _close(model.christoffel(q), Gamma)
    M_once, Gamma_once = model.mass_and_christoffel(q)
    _close(M_once, M)
    _close(Gamma_once, Gamma)
    _close(model.coriolis(q, dq), C)
    _close(model.coriolis_vector(q, dq), C @ dq)
    _close(model.inverse_dynamics(q, dq, ddq), M @ ddq + C @ dq + G)


@pytest.mark.parametrize("structures", [("kinematic", "kinematic"), ("potential", "chain"),
                                        ("direct", "dense")])
def test_learned_model_gives_the_torch_results(structures, rng):
    torch.manual_seed(5)
    gravity_net = _trained_like(nw.GravityNet(hidden=(8,), structure=structures[0]), 6, 0.1)
    mass_net = _trained_like(nw.MassNet(hidden=(8,), structure=structures[1]), 7, 0.1)
    model = nw.LearnedModel(gravity_net, mass_net)
    for q in random_configurations(rng, 20):
        _check_model(model, q, rng.normal(size=7), rng.normal(size=7))


def test_shipped_learned_model_gives_the_torch_results(shipped, rng):
    for q in random_configurations(rng, 20):
        _check_model(shipped, q, rng.normal(size=7), rng.normal(size=7))


@pytest.mark.parametrize("method", ["christoffel", "mass_and_christoffel"])
def test_learned_model_checks_q_before_evaluating(method):
    model = nw.LearnedModel(mass_net=_mass_nets()[0])
    with pytest.raises(ValueError, match=r"q\[1\] = 2.0000 rad is outside"):
        getattr(model, method)([0.0, 2.0, 0, -1.5, 0, 1.5, 0])
    with pytest.raises(RuntimeError, match="no mass_net"):
        getattr(nw.LearnedModel(), method)(np.full(7, np.nan))


# --------------------------------------------------------------------------- #
# Staleness: the model follows its nets
# --------------------------------------------------------------------------- #
def _edits():
    """Ways to change a net after a LearnedModel was built on it, each (name, edit(net))."""
    def optimiser_step(net):
        optimiser = torch.optim.SGD(net.parameters(), lr=1e-2)
        loss = net(_t(random_configurations(np.random.default_rng(0), 8))).square().sum()
        loss.backward()
        optimiser.step()

    def load_state(net):
        torch.manual_seed(8)
        other = _trained_like(type(net)(), 8, 0.1)
        net.load_state_dict(other.state_dict())

    def through_data(net):                  # bypasses the tensors' version counters
        for p in net.parameters():
            p.data.mul_(1.1)

    def new_storage(net):                   # the same Parameter objects, other memory
        for p in net.parameters():
            p.data = 1.1 * p.data

    def new_buffer(net):                    # a new tensor where the old one was
        net.scale = 2 * net.scale

    return [("optimiser step", optimiser_step), ("load_state_dict", load_state),
            ("write through .data", through_data), ("assign .data", new_storage),
            ("new scale tensor", new_buffer)]


@pytest.mark.parametrize(("name", "edit"), _edits(), ids=[n for n, _ in _edits()])
def test_learned_model_follows_its_nets(name, edit, rng):
    gravity_net, mass_net = _gravity_nets()[0], _mass_nets()[0]
    model = nw.LearnedModel(gravity_net, mass_net)
    q = random_configurations(rng, 1)[0]
    G_before, (M_before, _) = model.gravity(q), model.mass_and_christoffel(q)
    edit(gravity_net)
    edit(mass_net)
    G, M, Gamma, _ = _torch_terms(gravity_net, mass_net, q, np.zeros(7))
    assert np.abs(G - G_before).max() > 1e-6 * np.abs(G).max()       # the edit changed it
    assert np.abs(M - M_before).max() > 1e-6 * np.abs(M).max()
    _close(model.gravity(q), G)
    M_once, Gamma_once = model.mass_and_christoffel(q)
    _close(M_once, M)
    _close(Gamma_once, Gamma)


def test_learned_model_follows_a_replaced_net(rng):
    model = nw.LearnedModel(*(nets[0] for nets in (_gravity_nets(), _mass_nets())))
    q = random_configurations(rng, 1)[0]
    model.gravity(q), model.mass_matrix(q)
    model.gravity_net, model.mass_net = _gravity_nets()[1], _mass_nets()[1]
    G, M, _, _ = _torch_terms(model.gravity_net, model.mass_net, q, np.zeros(7))
    _close(model.gravity(q), G)
    _close(model.mass_matrix(q), M)


def test_learned_model_follows_a_new_tensor_over_the_same_memory(rng):
    model = nw.LearnedModel(mass_net=_mass_nets()[0])
    q = random_configurations(rng, 1)[0]
    M_before = model.mass_matrix(q)
    chain = model.mass_net.net
    chain.inertias = torch.nn.Parameter(chain.inertias.detach().transpose(-1, -2))
    with torch.no_grad():
        M = model.mass_net(_t(q)[None])[0].numpy()
    assert np.abs(M - M_before).max() > 1e-6 * np.abs(M).max()
    _close(model.mass_matrix(q), M)


def test_learned_model_follows_a_new_eps(rng):
    model = nw.LearnedModel(mass_net=_mass_nets()[0])
    q = random_configurations(rng, 1)[0]
    M_before = model.mass_matrix(q)
    model.mass_net.eps = 0.5
    _close(model.mass_matrix(q) - M_before, (0.5 - 1e-6) * np.eye(7))


def test_live_weights_view_the_tensors_read_only():
    net = _gravity_nets()[0]
    live = inference.LiveWeights(inference.GravityWeights)
    weights = live.of(net)
    with torch.no_grad():
        net.chain.moments.mul_(3.0)
    assert live.of(net) is weights                      # no new views: these see it
    assert np.shares_memory(weights.moments, net.chain.moments.detach().numpy())
    with pytest.raises(ValueError, match="read-only"):
        weights.scale[0] = 1.0
    net.scale = net.scale.clone()
    assert live.of(net) is not weights


@pytest.mark.parametrize("net", [
    nw.GravityNet(hidden=(4,), structure="direct"), nw.MassNet(hidden=(4,), structure="dense"),
    nw.GravityNet().float(), nw.MassNet().float()],
    ids=["direct", "dense", "float32 gravity", "float32 mass"])
def test_live_weights_leave_the_rest_to_torch(net):
    kind = inference.GravityWeights if isinstance(net, nw.GravityNet) else inference.MassWeights
    assert inference.LiveWeights(kind).of(net) is None


def test_queries_do_not_change_the_nets(rng):
    net = _mass_nets()[0]
    before = {k: v.clone() for k, v in net.state_dict().items()}
    nw.LearnedModel(mass_net=net).mass_and_christoffel(random_configurations(rng, 1)[0])
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
