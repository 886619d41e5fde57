"""Allocation: a TrialSpec becomes anchors, repeats, Stage-1 and probe conditions."""

import numpy as np
import pytest

from core.layouts import layout
from workers.allocate import allocate
from workers.spec import TrialSpec


def _spec(**kw) -> TrialSpec:
    return TrialSpec(kind="surrogate", task="surrogate", **kw)


@pytest.mark.parametrize("method", ["anchor", "aca", "aca_random", "aca_fullft"])
@pytest.mark.parametrize("K", [1, 6, 7])
def test_shapes_and_budget(method, K):
    spec = _spec(method=method, N=97, K=K, d=2)
    alloc = allocate(spec, np.random.default_rng(0))
    assert alloc.anchors.shape == (K, 2)
    np.testing.assert_array_equal(alloc.anchors, layout(spec.layout, K, 2))
    assert alloc.repeats.sum() == spec.N_A
    assert alloc.repeats.max() - alloc.repeats.min() <= 1
    assert alloc.anchor_conditions.shape == (spec.N_A, 2)
    np.testing.assert_array_equal(
        alloc.anchor_conditions, np.repeat(alloc.anchors, alloc.repeats, 0)
    )
    assert alloc.probe_conditions.shape == (spec.N_probe, 2)
    assert (spec.N_probe > 0) == spec.has_stage2


def test_diverse_draws_fresh_conditions_reproducibly():
    spec = _spec(method="diverse", N=40, d=3)
    a = allocate(spec, np.random.default_rng(7))
    b = allocate(spec, np.random.default_rng(7))
    c = allocate(spec, np.random.default_rng(8))
    assert a.anchors.shape == (0, 3) and a.repeats.shape == (0,)
    assert a.anchor_conditions.shape == (40, 3)
    assert len(np.unique(a.anchor_conditions, axis=0)) == 40
    assert ((a.anchor_conditions >= 0) & (a.anchor_conditions <= 1)).all()
    np.testing.assert_array_equal(a.anchor_conditions, b.anchor_conditions)
    assert not np.allclose(a.anchor_conditions, c.anchor_conditions)


def test_noise_aware_follows_sigma_squared():
    spec = _spec(method="anchor", N=100, K=4, allocation="noise_aware")
    sigma_i = np.array([1.0, 2.0, 3.0, 0.1])
    n_i = allocate(spec, np.random.default_rng(0), sigma_i).repeats
    target = 100 * sigma_i**2 / (sigma_i**2).sum()
    assert n_i.sum() == 100 and n_i.min() >= 1
    # target = (7.1, 28.6, 64.3, 0.07): rounding stays within one unit, the last floored to 1.
    assert np.abs(n_i - target).max() < 1.0
    assert list(np.argsort(n_i)) == list(np.argsort(sigma_i))


def test_noise_aware_without_sigma_is_uniform_and_bad_shape_fails():
    spec = _spec(method="anchor", N=30, K=3, allocation="noise_aware")
    np.testing.assert_array_equal(allocate(spec, np.random.default_rng(0)).repeats, [10, 10, 10])
    with pytest.raises(ValueError, match="sigma_i"):
        allocate(spec, np.random.default_rng(0), np.ones(4))


def test_uniform_ignores_sigma():
    spec = _spec(method="anchor", N=30, K=3)
    n_i = allocate(spec, np.random.default_rng(0), np.array([1.0, 5.0, 9.0])).repeats
    np.testing.assert_array_equal(n_i, [10, 10, 10])
