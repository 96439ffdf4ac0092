"""Phong (Eqn 2.11): Lambert's cosine, 1/d² fall-off, the specular lobe, and validation."""

import numpy as np
import pytest

from core.errors import InputError
from core.model.reflectance import PhongMaterial, phong, reflect

UP = np.array([[0.0, 0.0, 1.0]])


def material(ka, kd, ks, n, albedo=1.0):
    """A :class:`PhongMaterial` by its coefficients in order (albedo 1 unless given)."""
    return PhongMaterial(ka=ka, kd=kd, ks=ks, n=n, albedo=albedo)


def unit(v):
    v = np.atleast_2d(np.asarray(v, float))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_diffuse_follows_lambert_cosine_and_inverse_square():
    angles = np.radians([0, 30, 60, 80])
    light = np.column_stack([np.sin(angles), np.zeros(4), np.cos(angles)])
    normals = np.repeat(UP, 4, axis=0)
    i = phong(normals, light, normals, np.full(4, 600.0), material(0.0, 0.7, 0.0, 1.0, 0.5),
              reference_mm=600.0)
    np.testing.assert_allclose(i, 0.35 * np.cos(angles), rtol=1e-12)
    far = phong(UP, UP, UP, np.array([1200.0]), material(0.0, 0.7, 0.0, 1.0),
                reference_mm=600.0)
    assert far[0] == pytest.approx(0.7 / 4)


def test_specular_peaks_at_the_mirror_direction_with_cos_power_n():
    light = unit([1.0, 0.0, 1.0])  # 45° from the normal
    mirror = reflect(light, UP)
    np.testing.assert_allclose(mirror, unit([-1.0, 0.0, 1.0]))
    off = unit([-np.sin(np.radians(55)), 0.0, np.cos(np.radians(55))])  # 10° off the mirror
    peak = phong(UP, light, mirror, np.ones(1), material(0.0, 0.0, 0.9, 50.0))[0]
    beside = phong(UP, light, off, np.ones(1), material(0.0, 0.0, 0.9, 50.0))[0]
    assert peak == pytest.approx(0.9)
    assert beside == pytest.approx(0.9 * np.cos(np.radians(10)) ** 50)


def test_light_behind_the_surface_leaves_only_the_ambient():
    i = phong(UP, -UP, UP, np.ones(1), material(0.2, 0.7, 0.9, 10.0, 0.5), ambient=0.3)
    assert i[0] == pytest.approx(0.2 * 0.5 * 0.3)


@pytest.mark.parametrize("kwargs", [{"ka": -0.1}, {"kd": 1.5}, {"ks": float("nan")},
                                    {"albedo": 2.0}, {"n": 0.5}, {"n": 1e6}])
def test_material_outside_its_range_is_refused(kwargs):
    with pytest.raises(InputError, match="material."):
        PhongMaterial(**kwargs)
