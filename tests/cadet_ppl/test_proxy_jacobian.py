import numpy as np

from cadet_ppl.proxy_jacobian import BroydenJacobian


def test_broyden_converges_to_constant_jacobian():
    rng = np.random.default_rng(0)
    J_true = rng.normal(size=(6, 2))
    est = BroydenJacobian(np.zeros((6, 2)), alpha=1.0)
    for _ in range(50):
        dr = rng.normal(size=2)
        est.update(dr, J_true @ dr)
    np.testing.assert_allclose(est.J, J_true, atol=1e-8)


def test_broyden_satisfies_secant_and_skips_tiny_steps():
    est = BroydenJacobian(np.eye(2), alpha=1.0)
    dr, ds = np.array([1.0, 2.0]), np.array([3.0, -1.0])
    assert est.update(dr, ds)
    np.testing.assert_allclose(est.J @ dr, ds)
    before = est.J.copy()
    assert not est.update(np.array([1e-6, 0.0]), np.array([5.0, 5.0]))
    np.testing.assert_array_equal(est.J, before)
