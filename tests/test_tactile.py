"""The elastic-pad model against hand computations and an independent loop reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zerotouch.tactile import PadModel, pad_grid, pad_maps

PAD = PadModel(height=0.030, width=0.024)


def _reference(points, normal, tangential, m: PadModel):
    """Cell-by-cell loop over the documented formulas."""
    dz = np.zeros((m.gh, m.gw))
    dx = np.zeros((m.gh, m.gw))
    dy = np.zeros((m.gh, m.gw))
    p = np.zeros((m.gh, m.gw))
    for r in range(m.gh):
        for c in range(m.gw):
            u = (c + 0.5) * m.width / m.gw - m.width / 2
            v = (r + 0.5) * m.height / m.gh - m.height / 2
            for (pu, pv), n, (tx, ty) in zip(points, normal, tangential):
                n = max(n, 0.0)
                a = (3 * n * m.indenter_radius / (4 * m.modulus)) ** (1 / 3)
                a = min(max(a, m.min_radius), m.max_radius)
                r2 = (u - pu) ** 2 + (v - pv) ** 2
                k = math.exp(-r2 / (2 * (a + m.spread) ** 2))
                dz[r, c] -= n / m.normal_stiffness * k
                dx[r, c] += tx / m.shear_stiffness * k
                dy[r, c] += ty / m.shear_stiffness * k
                if r2 < a * a:
                    p[r, c] += 3 * n / (2 * math.pi * a * a) * math.sqrt(1 - r2 / (a * a))
    return np.stack([dz, dx, dy], -1), 1 - np.exp(-p / m.pressure_ref)


def test_no_contact_is_flat() -> None:
    d, c = pad_maps(np.zeros((0, 2)), [], np.zeros((0, 2)), PAD)
    assert d.shape == (18, 24, 3) and c.shape == (18, 24)
    assert d.dtype == np.float32 and c.dtype == np.float32
    assert not d.any() and not c.any()


def test_point_at_cell_centre_peaks_at_minus_force_over_stiffness() -> None:
    u, v = pad_grid(PAD)
    r, c = 7, 11
    d, contact = pad_maps([[u[r, c], v[r, c]]], [4.0], [[0.0, 0.0]], PAD)
    assert d[r, c, 0] == pytest.approx(-4.0 / PAD.normal_stiffness, rel=1e-6)
    assert np.unravel_index(np.argmin(d[..., 0]), d.shape[:2]) == (r, c)
    assert contact[r, c] == contact.max() > 0.5
    # far corner: no contact, negligible displacement
    assert contact[0, 0] == 0.0
    a = float(PAD.contact_radius(np.array([4.0]))[0])
    u0, v0 = u[0, 0] - u[r, c], v[0, 0] - v[r, c]
    expected = -4.0 / PAD.normal_stiffness * math.exp(-(u0**2 + v0**2) / (2 * (a + PAD.spread) ** 2))
    assert d[0, 0, 0] == pytest.approx(expected, rel=1e-5)
    assert abs(d[0, 0, 0]) < 0.25 * abs(d[r, c, 0])


def test_shear_follows_tangential_force_sign() -> None:
    d, _ = pad_maps([[0.0, 0.0]], [2.0], [[1.5, -0.5]], PAD)
    assert d[..., 1].max() > 0 and d[..., 1].min() >= 0
    assert d[..., 2].min() < 0 and d[..., 2].max() <= 0
    np.testing.assert_allclose(d[..., 1] / d[..., 2], -3.0, rtol=1e-5)


def test_negative_normal_force_is_no_compression() -> None:
    d, c = pad_maps([[0.0, 0.0]], [-3.0], [[0.0, 0.0]], PAD)
    assert not d[..., 0].any() and not c.any()


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-0.012, 0.012), st.floats(-0.015, 0.015), st.floats(0.0, 30.0),
            st.floats(-5.0, 5.0), st.floats(-5.0, 5.0),
        ),
        min_size=1,
        max_size=4,
    )
)
def test_matches_loop_reference(contacts) -> None:
    pts = [(a, b) for a, b, *_ in contacts]
    n = [x[2] for x in contacts]
    t = [(x[3], x[4]) for x in contacts]
    d, c = pad_maps(pts, n, t, PAD)
    d_ref, c_ref = _reference(pts, n, t, PAD)
    np.testing.assert_allclose(d, d_ref, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(c, c_ref, rtol=1e-5, atol=1e-6)


def test_superposition_of_points() -> None:
    a = pad_maps([[0.003, 0.001]], [2.0], [[0.2, 0.1]], PAD)
    b = pad_maps([[-0.004, -0.006]], [5.0], [[-0.3, 0.0]], PAD)
    ab = pad_maps([[0.003, 0.001], [-0.004, -0.006]], [2.0, 5.0], [[0.2, 0.1], [-0.3, 0.0]], PAD)
    np.testing.assert_allclose(ab[0], a[0] + b[0], rtol=1e-5, atol=1e-7)


def test_bad_input_names_the_arguments() -> None:
    with pytest.raises(ValueError, match="points, normal, tangential"):
        pad_maps([[0.0, 0.0]], [1.0, 2.0], [[0.0, 0.0]], PAD)
    with pytest.raises(ValueError, match="finite"):
        pad_maps([[np.nan, 0.0]], [1.0], [[0.0, 0.0]], PAD)
