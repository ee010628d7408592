import numpy as np
import pybullet as p
import pytest
import sympy as sp

from pandalab import SimulationClosedError, symbolic
from pandalab.symbolic import (
    TWO_LINK_PARAMS,
    TwoLinkBullet,
    check_regressor,
    euler_lagrange,
    is_skew_symmetric,
    is_zero,
    lambdify_dynamics,
    lambdify_regressor,
    mass_matrix_derivative,
    planar_arm,
    reference_symbols,
    regressor,
    skew_residual,
)


def random_values(rng, n):
    """Physically plausible parameters of an n-link arm, keyed by name."""
    values = {"g": 9.81}
    for i in range(1, n + 1):
        length = rng.uniform(0.2, 1.0)
        values |= {f"m{i}": rng.uniform(0.5, 5.0), f"l{i}": length,
                   f"r{i}": rng.uniform(0.1, 0.9) * length, f"I{i}": rng.uniform(0.01, 0.2)}
    return values


def random_state(rng, n):
    return rng.uniform(-np.pi, np.pi, n), rng.uniform(-3, 3, n), rng.uniform(-5, 5, n)


def assert_zero_matrix(A):
    nonzero = [(i, j) for i in range(A.shape[0]) for j in range(A.shape[1])
               if not is_zero(A[i, j])]
    assert not nonzero, f"entries {nonzero} are not identically zero"


@pytest.fixture(scope="module")
def two_link():
    return planar_arm(2)


@pytest.fixture(scope="module")
def bullet():
    with TwoLinkBullet() as sim:
        yield sim


# -- the symbolic model -----------------------------------------------------------------------

def test_two_link_matches_the_closed_form(two_link):
    a = two_link
    m1, m2 = a.m
    l1, _ = a.l
    r1, r2 = a.r
    I1, I2 = a.I
    q1, q2 = a.q
    dq1, dq2 = a.dq
    c2, h = sp.cos(q2), m2 * l1 * r2 * sp.sin(q2)
    M = sp.Matrix([
        [I1 + I2 + m1 * r1**2 + m2 * (l1**2 + r2**2 + 2 * l1 * r2 * c2),
         I2 + m2 * (r2**2 + l1 * r2 * c2)],
        [I2 + m2 * (r2**2 + l1 * r2 * c2), I2 + m2 * r2**2]])
    C = sp.Matrix([[-h * dq2, -h * (dq1 + dq2)], [h * dq1, 0]])
    G = a.g * sp.Matrix([(m1 * r1 + m2 * l1) * sp.cos(q1) + m2 * r2 * sp.cos(q1 + q2),
                         m2 * r2 * sp.cos(q1 + q2)])
    assert_zero_matrix(a.M - M)
    assert_zero_matrix(a.C - C)
    assert_zero_matrix(a.G - G)


@pytest.mark.parametrize("n", [2, 3])
def test_mass_matrix_is_symmetric_positive_definite(n, rng):
    arm = planar_arm(n)
    assert arm.M == arm.M.T
    for _ in range(10):
        M = lambdify_dynamics(arm, random_values(rng, n)).M(rng.uniform(-np.pi, np.pi, n))
        assert M.shape == (n, n)
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-14)   # M_ij, M_ji: one expression
        assert np.linalg.eigvalsh(M)[0] > 1e-6


@pytest.mark.parametrize("n", [1, 2, 3])
def test_kinetic_energy_is_the_quadratic_form_of_M(n):
    arm = planar_arm(n)
    assert is_zero(arm.T - (arm.dq.T * arm.M * arm.dq)[0, 0] / 2)


@pytest.mark.parametrize("n", [2, 3])
def test_mdot_minus_2c_is_skew_symmetric(n):
    arm = planar_arm(n)
    assert skew_residual(arm.M, arm.C, arm.q, arm.dq) == sp.zeros(n, n)
    assert is_skew_symmetric(mass_matrix_derivative(arm.M, arm.q, arm.dq) - 2 * arm.C)


def test_another_factorisation_gives_the_same_torque_but_no_skew_symmetry(two_link):
    """C is not unique; the skew-symmetry test tells the Christoffel one apart."""
    a = two_link
    h = a.m[1] * a.l[0] * a.r[1] * sp.sin(a.q[1])
    dq1, dq2 = a.dq
    C_other = sp.Matrix([[-2 * h * dq2, -h * dq2], [h * dq1, 0]])
    assert_zero_matrix(C_other * a.dq - a.C * a.dq)
    assert not is_skew_symmetric(mass_matrix_derivative(a.M, a.q, a.dq) - 2 * C_other)
    assert skew_residual(a.M, C_other, a.q, a.dq) != sp.zeros(2, 2)


def test_christoffel_symbols_are_symmetric_in_the_last_two_indices():
    arm = planar_arm(3)
    Gamma = symbolic.christoffel_symbols(arm.M, arm.q)
    assert Gamma.shape == (3, 3, 3)
    for i in range(3):
        for j in range(3):
            for k in range(3):
                assert is_zero(Gamma[i, j, k] - Gamma[i, k, j])


@pytest.mark.parametrize("n", [1, 2, 3])
def test_euler_lagrange_route_equals_m_c_g(n):
    arm = planar_arm(n)
    tau = euler_lagrange(arm.L, arm.q, arm.dq, arm.ddq)
    assert tau.shape == (n, 1)
    assert_zero_matrix(tau - arm.tau)


def test_euler_lagrange_of_the_raw_energy_needs_trig_identities(two_link):
    """From the unsimplified T, E-L still agrees, but only modulo sin^2 + cos^2 = 1."""
    a = two_link
    v_c = [pc.jacobian(a.q) * a.dq for pc in a.p_c]
    omega = [a.dq[0], a.dq[0] + a.dq[1]]
    T_raw = symbolic.kinetic_energy(v_c, omega, a.m, a.I)
    tau = euler_lagrange(T_raw - a.V, a.q, a.dq, a.ddq)
    assert sp.expand(tau[0] - a.tau[0]) != 0
    assert_zero_matrix(tau - a.tau)


# -- linearity in the parameters --------------------------------------------------------------

def test_two_link_regressor_has_the_classic_base_parameters(two_link):
    a_ = two_link
    m1, m2 = a_.m
    l1, _ = a_.l
    r1, r2 = a_.r
    I1, I2 = a_.I
    Y, a = regressor(two_link)
    classic = sp.Matrix([m1 * r1**2 + m2 * l1**2 + I1, m2 * r2**2 + I2, m2 * l1 * r2,
                         m1 * r1 + m2 * l1, m2 * r2])
    assert Y.shape == (2, 5)
    assert_zero_matrix(a - classic)
    assert check_regressor(two_link, Y, a)


@pytest.mark.parametrize("n", [2, 3])
def test_regressor_times_parameters_is_the_torque(n):
    arm = planar_arm(n)
    Y, a = regressor(arm)
    assert check_regressor(arm, Y, a)
    # A wrong parameter vector must fail the same check.
    wrong = sp.Matrix(a)
    wrong[0] = 2 * wrong[0]
    assert not check_regressor(arm, Y, wrong)


@pytest.mark.parametrize(("n", "count"), [(1, 2), (2, 5), (3, 9)])
def test_base_parameters_are_independent(n, count, rng):
    """The columns of Y are linearly independent: no further grouping is possible."""
    arm = planar_arm(n)
    Y_fn, a = lambdify_regressor(arm, random_values(rng, n))
    assert a.shape == (count,)
    rows = np.vstack([Y_fn(*(rng.uniform(-3, 3, n) for _ in range(4))) for _ in range(3 * count)])
    assert np.linalg.matrix_rank(rows) == count


def test_regressor_with_the_actual_motion_is_inverse_dynamics(rng):
    arm = planar_arm(3)
    values = random_values(rng, 3)
    Y_fn, a = lambdify_regressor(arm, values)
    dynamics = lambdify_dynamics(arm, values)
    for _ in range(10):
        q, dq, ddq = random_state(rng, 3)
        # Two routes to one torque (up to ~100 N m here): rounding only, relative to its size.
        np.testing.assert_allclose(Y_fn(q, dq, dq, ddq) @ a, dynamics.inverse_dynamics(q, dq, ddq),
                                   rtol=1e-12, atol=1e-12)


def test_regressor_accepts_the_joint_symbols(two_link):
    Y, a = regressor(two_link, two_link.dq, two_link.ddq)
    assert_zero_matrix(Y * a - two_link.tau)
    assert not (Y.free_symbols & set(reference_symbols(2)[0]))


# -- numbers and PyBullet ---------------------------------------------------------------------

def test_lambdify_rejects_bad_values(two_link):
    values = dict(TWO_LINK_PARAMS)
    with pytest.raises(ValueError, match=r"missing \['I2'\]"):
        lambdify_dynamics(two_link, {k: v for k, v in values.items() if k != "I2"})
    with pytest.raises(ValueError, match=r"unknown \['m3'\]"):
        lambdify_dynamics(two_link, values | {"m3": 1.0})
    with pytest.raises(ValueError, match="m1 = -1.0 must be positive"):
        lambdify_dynamics(two_link, values | {"m1": -1.0})
    with pytest.raises(ValueError, match=r"q must have shape \(2,\)"):
        lambdify_dynamics(two_link, values).M([0.0, 0.0, 0.0])


def test_packaged_urdf_is_the_generated_text():
    assert symbolic.two_link_urdf_path().read_text() == symbolic.two_link_urdf_text()


def test_two_link_agrees_with_pybullet(two_link, bullet, rng):
    model = lambdify_dynamics(two_link, TWO_LINK_PARAMS)
    worst = dict(M=0.0, G=0.0, ID=0.0)
    for _ in range(20):
        q, dq, ddq = random_state(rng, 2)
        worst["M"] = max(worst["M"], np.abs(model.M(q) - bullet.mass_matrix(q)).max())
        worst["G"] = max(worst["G"], np.abs(model.G(q) - bullet.gravity(q)).max())
        worst["ID"] = max(worst["ID"], np.abs(model.inverse_dynamics(q, dq, ddq)
                                              - bullet.inverse_dynamics(q, dq, ddq)).max())
    assert max(worst.values()) < 1e-9, worst
    assert np.abs(model.G([0.0, 0.0])).min() > 1.0    # gravity really acts in the plane


def test_one_pybullet_step_reproduces_the_commanded_acceleration(two_link, bullet, rng):
    model = lambdify_dynamics(two_link, TWO_LINK_PARAMS)
    worst = 0.0
    for _ in range(20):
        q, dq, ddq = random_state(rng, 2)
        bullet.reset(q, dq)
        bullet.step(model.inverse_dynamics(q, dq, ddq))
        _, dq_next = bullet.state
        worst = max(worst, np.abs((dq_next - dq) / bullet.dt - ddq).max())
    assert worst < 1e-6


def test_centres_of_mass_are_where_pybullet_puts_them(two_link, bullet, rng):
    """Model (x, y) is world (x, z); link COM positions come in single precision."""
    subs = {s: TWO_LINK_PARAMS[str(s)] for s in two_link.parameters}
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 2)
        bullet.reset(q)
        for link, pc in enumerate(two_link.p_c):
            x, y = (float(e) for e in pc.xreplace(subs | dict(zip(two_link.q, q, strict=True))))
            world = p.getLinkState(bullet.body, link, computeForwardKinematics=True,
                                   physicsClientId=bullet.client)[0]
            np.testing.assert_allclose(world, [x, 0.0, y], atol=1e-6)


def test_other_parameters_go_through_a_temporary_urdf(two_link, rng):
    values = random_values(rng, 2)
    model = lambdify_dynamics(two_link, values)
    with TwoLinkBullet(values) as sim:
        for _ in range(5):
            q, dq, ddq = random_state(rng, 2)
            np.testing.assert_allclose(model.inverse_dynamics(q, dq, ddq),
                                       sim.inverse_dynamics(q, dq, ddq), rtol=0, atol=1e-9)


def test_closed_simulator_raises():
    sim = TwoLinkBullet()
    sim.close()
    with pytest.raises(SimulationClosedError, match="closed"):
        sim.mass_matrix([0.0, 0.0])


# -- bad input --------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [0, -1, 7, 2.5, True, "2"])
def test_bad_number_of_links(n):
    with pytest.raises(ValueError, match=r"n must be an integer in \[1, 6\], got"):
        planar_arm(n)


def test_urdf_text_rejects_bad_parameters():
    with pytest.raises(ValueError, match=r"missing \['r2'\]"):
        symbolic.two_link_urdf_text({k: v for k, v in TWO_LINK_PARAMS.items() if k != "r2"})
    with pytest.raises(ValueError, match="m2 = 0.0 is outside"):
        symbolic.two_link_urdf_text(dict(TWO_LINK_PARAMS) | {"m2": 0.0})
