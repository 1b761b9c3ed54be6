"""single_blas_thread: one BLAS thread inside, the caller's thread counts back afterwards, and
the same ARX estimates either way."""

import numpy as np
import pytest
from threadpoolctl import ThreadpoolController

import tlw.identify.arx as arx_module
from tlw.identify.arx import ARX
from tlw.identify.experiment import Experiment
from tlw.identify.threads import single_blas_thread


def _blas_threads(controller) -> set[int]:
    return {lib.num_threads for lib in controller.select(user_api="blas").lib_controllers}


@pytest.fixture
def two_threads():
    """BLAS set to 2 threads for the test (so that a restore to 1 would be seen), then back."""
    controller = ThreadpoolController()
    if not controller.select(user_api="blas").lib_controllers:
        pytest.skip("no BLAS library that threadpoolctl can control")
    with controller.limit(limits=2, user_api="blas"):
        if _blas_threads(controller) != {2}:
            pytest.skip("BLAS does not accept 2 threads here")
        yield controller


def test_limit_inside_and_restored_after(two_threads):
    with single_blas_thread():
        assert _blas_threads(two_threads) == {1}
        with single_blas_thread():                  # nested: still one, outer keeps the limit
            pass
        assert _blas_threads(two_threads) == {1}
    assert _blas_threads(two_threads) == {2}


def test_restored_after_an_exception(two_threads):
    @single_blas_thread()
    def failing():
        assert _blas_threads(two_threads) == {1}
        raise RuntimeError("inside the fit")

    with pytest.raises(RuntimeError, match="inside the fit"):
        failing()
    assert _blas_threads(two_threads) == {2}


def test_arx_estimates_bit_identical_with_and_without_the_limit(two_threads):
    # 20,000 samples: row blocks of the QR large enough for OpenBLAS to use both threads
    rng = np.random.default_rng(3)
    u = rng.standard_normal(20_000)
    y = np.zeros_like(u)
    e = 0.05 * rng.standard_normal(u.size)
    for t in range(2, u.size):
        y[t] = 1.5 * y[t - 1] - 0.7 * y[t - 2] + u[t - 1] + 0.5 * u[t - 2] + e[t]
    exp = Experiment.from_arrays(u, y, 0.01)
    limited = ARX(4, 4, 1).fit(exp).model_
    threaded_fit = arx_module._fit.__wrapped__         # the same fit, BLAS left at 2 threads
    theta, m_inv, rss, _, _ = threaded_fit([exp], 4, (4,), (1,), 0.0)
    assert np.array_equal(limited.parameters, theta)
    assert np.array_equal(limited.covariance, rss / (exp.n_samples - 4 - 8) * m_inv)
