import numpy as np
import pytest
from scipy.signal import place_poles

from controllers.gains import companion_matrices, gains_from_poles, validate_poles

KF_OVER_M = 15.0 / 10.0


def test_triple_pole_at_minus_15_gives_the_papers_gains():
    assert gains_from_poles((-15, -15, -15), KF_OVER_M) == pytest.approx((3375.0, 675.0, 43.5), rel=1e-12)


@pytest.mark.parametrize("poles", [(-5, -10, -20), (-8 + 6j, -8 - 6j, -30), (-12, -12, -40), (-1, -2, -3)])
def test_closed_loop_eigenvalues_are_the_requested_poles(poles):
    a1, b1 = companion_matrices(KF_OVER_M)
    k = np.array([gains_from_poles(poles, KF_OVER_M)])
    eig = np.sort_complex(np.linalg.eigvals(a1 - b1 @ k))
    assert np.allclose(eig, np.sort_complex(np.array(poles, dtype=complex)), atol=1e-6 * max(abs(p) for p in poles))


def test_distinct_poles_agree_with_scipy_place_poles():
    a1, b1 = companion_matrices(KF_OVER_M)
    poles = (-4.0, -9.0, -25.0)
    expected = place_poles(a1, b1, poles).gain_matrix[0]
    assert gains_from_poles(poles, KF_OVER_M) == pytest.approx(tuple(expected), rel=1e-9)


@pytest.mark.parametrize("poles, message", [
    ((-1, -2), "exactly 3"),
    ((-1, -2, 0.5), "negative real part"),
    ((-1, -2, 0), "negative real part"),
    ((-1, -2 + 1j, -3), "conjugate"),
    ((-1, -2 + 1j, -2 + 1j), "conjugate"),
    ((-1, -2, float("nan")), "not finite"),
    (("a", -1, -2), "numbers"),
])
def test_invalid_poles_are_refused_with_a_reason(poles, message):
    with pytest.raises(ValueError, match=message):
        validate_poles(poles)
