"""Phong reflectance (Eqn 2.11): I_r = Ka·Ia + (1/d²)·Kd·(N·L)·Id + Ks·Is·cosⁿ(V·R)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from core.runtime.compiled import elementwise, jit
from core.settings import need, setting


@dataclasses.dataclass(frozen=True)
class PhongMaterial:
    """A surface's Phong coefficients (Eqn 2.11) and its albedo (paint lightness).

    The diffuse term is scaled by ``albedo`` so a region's paint can be darker or lighter
    without changing how glossy it is. As settings (``material.*``) this is the planner's
    *nominal* material; the world's true materials per region use the same class.
    """

    ka: float = setting(0.1, "", "Ka: ambient reflection coefficient, 0-1")
    kd: float = setting(0.6, "", "Kd: diffuse reflection coefficient, 0-1")
    ks: float = setting(0.1, "", "Ks: specular reflection coefficient, 0-1")
    n: float = setting(10.0, "", "n: Phong shininess exponent (1 rough ... 1000 mirror-like)")
    albedo: float = setting(0.8, "", "albedo: paint lightness scaling ambient and diffuse, 0-1")

    @property
    def coefficients(self) -> tuple[float, float, float, float, float]:
        """(ka, kd, ks, n, albedo): the material as the compiled formulas take it."""
        return (float(self.ka), float(self.kd), float(self.ks), float(self.n),
                float(self.albedo))

    def __post_init__(self):
        for name in ("ka", "kd", "ks", "albedo"):
            value = getattr(self, name)
            need(isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= 1.0,
                 f"material.{name} must lie between 0 and 1 (got {value!r})")
        need(isinstance(self.n, (int, float)) and math.isfinite(self.n)
             and 1.0 <= self.n <= 10000.0,
             f"material.n (Phong exponent) must lie between 1 and 10000 (got {self.n!r}); "
             "about 5 for matte paint, 100+ for polish")


def reflect(directions, normals):
    """Mirror unit ``directions`` (n, 3) about unit ``normals`` (n, 3): R = 2(N·L)N − L."""
    dot = np.einsum("ij,ij->i", directions, normals)
    return 2.0 * dot[:, None] * normals - directions


def phong(normals, to_light, to_viewer, distance_mm, material: PhongMaterial, *,
          ambient=1.0, diffuse=1.0, specular=1.0, reference_mm=1.0):
    """Reflected intensity I_r of Eqn 2.11 at n surface points, one light and one viewer.

    ``I_r = Ka·albedo·Ia + (d_ref/d)²·(Kd·albedo·max(N·L, 0)·Id + Ks·Is·max(V·R, 0)ⁿ)``.
    The paper writes the fall-off on the diffuse term only; for a projector both the diffuse
    and the specular light fall off with the distance d from the source, so both carry it here.
    ``reference_mm`` is the distance at which Id and Is are given (1/d² becomes (d_ref/d)²).

    Parameters
    ----------
    normals, to_light, to_viewer : (n, 3) float
        Unit surface normal N, unit vector to the light L and unit vector to the viewer V.
    distance_mm : (n,) float
        Distance d from the light to each point (mm).
    material : PhongMaterial
    ambient, diffuse, specular : float
        Ia, Id, Is: ambient light and the source's diffuse and specular intensity.
    reference_mm : float
        Distance d_ref at which Id and Is hold.

    Returns
    -------
    (n,) float
        I_r at each point; 0 where the light is behind the surface, apart from the ambient.

    Examples
    --------
    >>> up = np.array([[0.0, 0.0, 1.0]])
    >>> matte = PhongMaterial(ka=0.0, kd=0.5, ks=0.0, n=1.0, albedo=1.0)
    >>> float(phong(up, up, up, np.array([2.0]), matte)[0])  # (1/2)² · 0.5
    0.125
    """
    return _phong(np.einsum("ij,ij->i", normals, to_light),
                  np.einsum("ij,ij->i", normals, to_viewer),
                  np.einsum("ij,ij->i", to_light, to_viewer), distance_mm, *material.coefficients,
                  ambient, diffuse, specular, reference_mm)


@jit
def phong_level(n_dot_l, n_dot_v, l_dot_v, distance_mm, material, light):
    """I_r of :func:`phong` at one point, from the cosines between N, L and V, the
    ``material`` (ka, kd, ks, n, albedo) (:attr:`PhongMaterial.coefficients`) and the
    ``light`` (Ia, Id, Is, d_ref).

    V·R = 2(N·L)(N·V) − L·V for the mirror direction R = 2(N·L)N − L (:func:`reflect`).
    """
    ka, kd, ks, n, albedo = material
    ambient, diffuse, specular, reference_mm = light
    lit = n_dot_l > 0
    cos_spec = min(max(2.0 * n_dot_l * n_dot_v - l_dot_v, 0.0), 1.0)
    falloff = (reference_mm / distance_mm) ** 2
    direct = (kd * albedo * max(n_dot_l, 0.0) * diffuse
              + (ks * specular * cos_spec ** n if lit else 0.0))
    return ka * albedo * ambient + falloff * direct


@jit
def _phong_each(out, c):
    """:func:`phong_level` at each element of the columns c."""
    for i in range(out.size):
        out[i] = phong_level(c[0][i], c[1][i], c[2][i], c[3][i],
                             (c[4][i], c[5][i], c[6][i], c[7][i], c[8][i]),
                             (c[9][i], c[10][i], c[11][i], c[12][i]))


_phong = elementwise(_phong_each)
