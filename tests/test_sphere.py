import numpy as np
import pytest

from srbf import SrbfError
from srbf.model.sphere import Frame, geodesic, grid_directions, hammersley, mean_nearest_spread, radical_inverse


def test_radical_inverse_base2():
    np.testing.assert_allclose(radical_inverse(np.arange(8)), [0, 0.5, 0.25, 0.75, 0.125, 0.625, 0.375, 0.875])


@pytest.mark.parametrize("hemi", ["upper", "full"])
def test_hammersley_unit_and_equal_area(hemi):
    pole = np.array([0.0, 1.0, 0.0])
    d, th, ph = hammersley(256, hemi, Frame(pole))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-12)
    cos = d @ pole
    if hemi == "upper":
        assert cos.min() > 0
        # equal area: cos θ uniform on (0, 1]
        assert abs(np.mean(cos) - 0.5) < 0.01
    else:
        assert cos.min() < -0.9 and cos.max() > 0.9
        assert abs(np.mean(cos)) < 0.01
    # low discrepancy: every 1/8 band of cos θ holds 1/8 of the points (±2)
    h, _ = np.histogram(cos, bins=8, range=(0, 1) if hemi == "upper" else (-1, 1))
    assert np.all(np.abs(h - 32) <= 2)


def test_hammersley_more_uniform_than_random():
    d, _, _ = hammersley(64, "upper")
    rng = np.random.default_rng(0)
    r = rng.normal(size=(64, 3))
    r[:, 2] = np.abs(r[:, 2])
    r /= np.linalg.norm(r, axis=1, keepdims=True)

    def min_dist(c):
        x = np.arccos(np.clip(c @ c.T, -1, 1))
        np.fill_diagonal(x, np.inf)
        return x.min()

    assert min_dist(d) > 2 * min_dist(r)


def test_grid_angles_and_order():
    f = Frame([0, 0, 1], [1, 0, 0])
    d, th, ph = grid_directions(3, 4, "upper", f)
    assert d.shape == (12, 3)
    np.testing.assert_allclose(th[:4], np.pi / 12)  # first band, all phi
    np.testing.assert_allclose(ph[:4], [0, np.pi / 2, np.pi, 3 * np.pi / 2])
    t2, p2 = f.to_angles(d)
    np.testing.assert_allclose(t2, th, atol=1e-12)
    np.testing.assert_allclose(p2, ph, atol=1e-12)
    # phi = 0 lies in the azimuth-axis half plane, phi = pi/2 towards pole x axis
    np.testing.assert_allclose(d[0], [np.sin(np.pi / 12), 0, np.cos(np.pi / 12)], atol=1e-12)
    np.testing.assert_allclose(d[1], [0, np.sin(np.pi / 12), np.cos(np.pi / 12)], atol=1e-12)


def test_spread_is_mean_nearest_distance():
    # four points on the equator 90 degrees apart: spread = pi/2
    c = np.array([[1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], float)
    assert mean_nearest_spread(c) == pytest.approx(np.pi / 2)
    assert geodesic([1, 0, 0], [0, 0, 1]) == pytest.approx(np.pi / 2)


def test_frame_rejects_parallel_axis():
    with pytest.raises(SrbfError):
        Frame([0, 0, 1], [0, 0, 2])
    with pytest.raises(SrbfError):
        Frame([0, 0, 0])
