"""pipeline/localisation.py: profiles of the fluctuating kinetic energy across a periodic cell
tell a homogeneous flow (flat to sampling noise) from a planted band."""
import numpy as np
import pytest

from pipeline.localisation import FAMILIES, contrast, fluctuation_profiles

N = 5000
H = np.diag([0.02, 0.021, 0.019]) + np.array([[0.0, 0.001, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0005, 0.0]])
L = np.array([[-8.0, 0.3, 0.0], [0.0, 4.0, 0.0], [0.1, 0.0, 4.0]])


def _specimen(seed=1):
    rng = np.random.default_rng(seed)
    frac = rng.random((N, 3))
    pos = frac @ H.T + rng.integers(-1, 2, (N, 3)) @ H.T   # some positions one period away (unwrapped)
    fluct = rng.normal(0.0, 0.02, (N, 3))
    return rng, frac, pos, fluct


def test_a_homogeneous_flow_is_flat_in_every_family_whatever_the_mean_field():
    """Equal fluctuations everywhere: every profile within sampling noise (max/min < 1.5 with 500
    particles a slab), and the same profiles with or without the affine field L x."""
    _, _, pos, fluct = _specimen()
    still = fluctuation_profiles(pos, fluct, np.zeros((3, 3)), H)
    moving = fluctuation_profiles(pos, fluct + pos @ L.T, L, H)
    assert set(still) == set(FAMILIES)
    for name in FAMILIES:
        np.testing.assert_allclose(moving[name], still[name], rtol=1e-9)
        assert still[name].max() / still[name].min() < 1.5
        assert np.mean(still[name]) == pytest.approx(1.0, abs=0.05)


def test_a_band_of_lattice_planes_is_found_in_its_family():
    """Fluctuations 3 times larger in the slabs 0.4 < s_y < 0.6 (a band normal to the second
    cell vector): the y family has the largest contrast (above 5), and the band's slabs are those
    above the mean."""
    _, frac, pos, fluct = _specimen(2)
    band = (frac[:, 1] > 0.4) & (frac[:, 1] < 0.6)
    fluct[band] *= 3.0
    prof = fluctuation_profiles(pos, fluct + pos @ L.T, L, H)
    name, c = contrast(prof)
    assert name == "y" and c > 5.0
    assert np.flatnonzero(prof["y"] > 1.0).tolist() == [4, 5]


def test_bad_shapes_and_too_few_particles_are_refused():
    _, _, pos, fluct = _specimen()
    with pytest.raises(ValueError, match="must be"):
        fluctuation_profiles(pos[:, :2], fluct[:, :2], L, H)
    with pytest.raises(ValueError, match="at least 5 particles"):
        fluctuation_profiles(pos[:40], fluct[:40], L, H)
