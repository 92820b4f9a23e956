"""PCA shape space: exact reconstruction within the span, whitening, orthonormality, errors."""

import numpy as np
import pytest

from augkit.lab.pca_space import fit_pca

from ._space_helpers import SMALL_GRID, car_family


@pytest.fixture(scope="module")
def tsdfs():
    return car_family(SMALL_GRID, n=10)[0]


def test_components_orthonormal_and_whitened(tsdfs):
    p = fit_pca(tsdfs, 4)
    np.testing.assert_allclose(p.components.astype(np.float64) @ p.components.T, np.eye(4), atol=1e-5)
    c = p.encode(tsdfs)
    np.testing.assert_allclose(c.mean(axis=0), 0, atol=1e-5)
    np.testing.assert_allclose(c.std(axis=0, ddof=1), 1, rtol=1e-4)
    assert (np.diff(p.sigma) <= 0).all()


def test_full_rank_reconstructs_training_shapes(tsdfs):
    p = fit_pca(tsdfs, len(tsdfs) - 1)  # N - 1 directions span the centred data
    np.testing.assert_allclose(p.decode(p.encode(tsdfs)), tsdfs, atol=1e-4)


def test_fewer_components_reconstruct_worse_but_mean_is_coefficient_zero(tsdfs):
    err = [np.abs(fit_pca(tsdfs, k).decode(fit_pca(tsdfs, k).encode(tsdfs)) - tsdfs).mean() for k in (1, 3, 6)]
    assert err[0] > err[1] > err[2]
    p = fit_pca(tsdfs, 3)
    np.testing.assert_allclose(p.decode(np.zeros(3))[0], np.clip(tsdfs.mean(0), -1, 1), atol=1e-6)
    assert np.abs(p.decode(50 * np.ones(3))).max() <= 1.0  # clipped to the TSDF range


def test_bad_input(tsdfs):
    with pytest.raises(ValueError, match=r"n_components must be in \[1, N - 1 = 9\]"):
        fit_pca(tsdfs, 10)
    with pytest.raises(ValueError, match="N >= 2"):
        fit_pca(tsdfs[:1], 1)
    p = fit_pca(tsdfs, 2)
    with pytest.raises(ValueError, match=r"coeffs must be \(N, 2\)"):
        p.decode(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="tsdfs must be"):
        p.encode(np.zeros((1, 8, 8, 8)))
