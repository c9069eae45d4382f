"""Elastic-pad model: a tactile deformation map from the contacts on a finger pad.

The simulated tactile sensor is a flat elastomer pad of ``width x height`` metres on
the inner face of a fingertip, sampled on the SPEC grid of ``gh x gw = 18 x 24`` cells
(row-major; row ``r`` runs along the pad's ``v`` axis, column ``c`` along ``u``; cell
centres are at ``u_c = (c + 0.5) * width / gw - width / 2`` and
``v_r = (r + 0.5) * height / gh - height / 2``).

Each contact point ``k`` on the pad -- its position ``(u_k, v_k)`` in pad coordinates
(metres), its normal force ``N_k >= 0`` (compression magnitude, newtons) and its
tangential force ``(T_xk, T_yk)`` along the pad's ``u``/``v`` axes -- loads the
elastomer like a Hertzian sphere-on-half-space contact:

* contact radius ``a_k = clip((3 N_k R / (4 E*))^(1/3), a_min, a_max)`` with the
  effective indenter radius ``R`` and the effective modulus ``E*``;
* the surface displacement spreads as a Gaussian kernel whose width is the contact
  radius plus the elastomer's spreading length ``ell`` (the Boussinesq far field of a
  point load decays smoothly over a length of the order of the layer thickness):
  ``K_k(r) = exp(-r^2 / (2 (a_k + ell)^2))``;
* normal displacement (mm, along the pad's outward normal, negative = pressed in):
  ``dz = -sum_k (N_k / k_n) K_k``; tangential (shear) displacement (mm):
  ``dx = sum_k (T_xk / k_t) K_k``, ``dy = sum_k (T_yk / k_t) K_k`` with the normal and
  tangential pad stiffnesses ``k_n``, ``k_t`` (N/mm);
* contact map: the Hertz pressure ``p_k(r) = p0_k sqrt(1 - r^2/a_k^2)`` inside the disc
  (``p0_k = 3 N_k / (2 pi a_k^2)``), summed over points, squashed to [0, 1] as
  ``contact = 1 - exp(-p / p_ref)``.

Every channel is linear in the forces for a fixed contact radius, so the summed
normal force over the pad is ``-k_n * sum(dz) / sum(K)`` of a single contact, and the
pad is a smooth, physically plausible picture of where and how hard the finger
presses -- the role the DM-Tac W2 sensor plays in the paper. It is a model, not a
calibrated sensor simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["PadModel", "pad_grid", "pad_maps"]


@dataclass(frozen=True)
class PadModel:
    """Parameters of the elastic-pad model (SI units unless stated).

    Attributes:
        gh: grid rows (SPEC: 18).
        gw: grid columns (SPEC: 24).
        width: pad extent along ``u`` (columns), metres.
        height: pad extent along ``v`` (rows), metres.
        indenter_radius: effective Hertz radius ``R`` of the contacting surface, m.
        modulus: effective modulus ``E*`` of the elastomer, Pa.
        min_radius: lower clip ``a_min`` of the contact radius, m.
        max_radius: upper clip ``a_max`` of the contact radius, m.
        spread: elastomer spreading length ``ell``, m.
        normal_stiffness: ``k_n``, N per mm of peak normal displacement.
        shear_stiffness: ``k_t``, N per mm of peak shear displacement.
        pressure_ref: ``p_ref`` of the contact-map squashing, Pa.
    """

    gh: int = 18
    gw: int = 24
    width: float = 0.024
    height: float = 0.018
    indenter_radius: float = 0.02
    modulus: float = 2.0e5
    min_radius: float = 0.0008
    max_radius: float = 0.008
    spread: float = 0.002
    normal_stiffness: float = 20.0
    shear_stiffness: float = 40.0
    pressure_ref: float = 2.0e4

    def contact_radius(self, normal: NDArray[np.float64]) -> NDArray[np.float64]:
        """Hertz contact radius ``a`` (m) for normal forces ``normal`` (N, >= 0).

        Args:
            normal: (P,) normal-force magnitudes.

        Returns:
            (P,) contact radii clipped to ``[min_radius, max_radius]``.
        """
        a = np.cbrt(3.0 * np.maximum(normal, 0.0) * self.indenter_radius / (4.0 * self.modulus))
        return np.clip(a, self.min_radius, self.max_radius)


def pad_grid(model: PadModel = PadModel()) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cell-centre coordinates of the pad grid.

    Args:
        model: the pad model (grid size and extent).

    Returns:
        ``(u, v)``: two (gh, gw) arrays of cell-centre coordinates in metres.
    """
    u = (np.arange(model.gw) + 0.5) * model.width / model.gw - model.width / 2
    v = (np.arange(model.gh) + 0.5) * model.height / model.gh - model.height / 2
    uu, vv = np.meshgrid(u, v)
    return uu, vv


def pad_maps(
    points: ArrayLike,
    normal: ArrayLike,
    tangential: ArrayLike,
    model: PadModel = PadModel(),
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Deformation and contact maps of the pad for a set of contact points.

    Args:
        points: (P, 2) contact positions ``(u, v)`` in pad coordinates, metres.
        normal: (P,) normal-force magnitudes, newtons (compression >= 0; negative
            values are treated as 0).
        tangential: (P, 2) tangential forces along ``u`` and ``v``, newtons.
        model: the pad model.

    Returns:
        ``(deformation, contact)``: (gh, gw, 3) float32 ``(dz, dx, dy)`` in mm and
        (gh, gw) float32 contact map in [0, 1]. With no points both are zero.

    Raises:
        ValueError: if the shapes disagree or a value is not finite.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    fn: NDArray[np.float64] = np.asarray(normal, dtype=np.float64).reshape(-1)
    ft = np.asarray(tangential, dtype=np.float64).reshape(-1, 2)
    if not (pts.shape[0] == fn.shape[0] == ft.shape[0]):
        raise ValueError(
            f"points, normal, tangential: expected the same number of contacts, "
            f"found {pts.shape[0]}, {fn.shape[0]}, {ft.shape[0]}"
        )
    if not (np.isfinite(pts).all() and np.isfinite(fn).all() and np.isfinite(ft).all()):
        raise ValueError("points, normal, tangential: expected finite values")
    deformation = np.zeros((model.gh, model.gw, 3), dtype=np.float64)
    pressure = np.zeros((model.gh, model.gw), dtype=np.float64)
    if pts.shape[0] > 0:
        fn = np.maximum(fn, 0.0)
        uu, vv = pad_grid(model)
        r2 = (uu[None] - pts[:, 0, None, None]) ** 2 + (vv[None] - pts[:, 1, None, None]) ** 2
        a = model.contact_radius(fn)[:, None, None]
        kernel = np.exp(-r2 / (2.0 * (a + model.spread) ** 2))  # (P, gh, gw)
        deformation[..., 0] = -np.einsum("p,pij->ij", fn / model.normal_stiffness, kernel)
        deformation[..., 1] = np.einsum("p,pij->ij", ft[:, 0] / model.shear_stiffness, kernel)
        deformation[..., 2] = np.einsum("p,pij->ij", ft[:, 1] / model.shear_stiffness, kernel)
        p0 = 3.0 * fn[:, None, None] / (2.0 * np.pi * a**2)
        pressure = (p0 * np.sqrt(np.clip(1.0 - r2 / a**2, 0.0, None))).sum(axis=0)
    contact = 1.0 - np.exp(-pressure / model.pressure_ref)
    return deformation.astype(np.float32), contact.astype(np.float32)
