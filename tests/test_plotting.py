"""zerotouch.plotting draws the expected artists (Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from zerotouch import InvalidInputError  # noqa: E402
from zerotouch.control import crossing_analysis  # noqa: E402
from zerotouch.plotting import plot_force_crossing, plot_wrench  # noqa: E402


def episode() -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(60)
    fz = -np.maximum(t - 15, 0) * 0.12
    fz_hat = -np.maximum(t - 13, 0) * 0.1 + 0.05
    return fz, fz_hat


def lines(ax: matplotlib.axes.Axes) -> tuple[list, list, list]:
    data = [ln for ln in ax.lines if len(ln.get_xdata()) > 2]
    horizontal = [ln for ln in ax.lines
                  if len(ln.get_ydata()) == 2 and ln.get_ydata()[0] == ln.get_ydata()[1]
                  and list(ln.get_xdata()) == [0, 1]]
    vertical = [ln for ln in ax.lines
                if len(ln.get_xdata()) == 2 and ln.get_xdata()[0] == ln.get_xdata()[1]
                and list(ln.get_ydata()) == [0, 1]]
    return data, horizontal, vertical


def test_force_crossing_artists(tmp_path: Path) -> None:
    fz, fz_hat = episode()
    fig, ax = plot_force_crossing(fz, fz_hat, -3.0, -2.5, title="episode 3")
    data, horizontal, vertical = lines(ax)
    assert [ln.get_linestyle() for ln in data] == ["-", "--"]
    np.testing.assert_array_equal(data[0].get_ydata(), fz)
    assert sorted(ln.get_ydata()[0] for ln in horizontal) == [-3.0, -2.5]
    # Crossings computed here: fz <= -3 first at t = 40; fz_hat <= -2.5 first at t = 39.
    assert sorted(ln.get_xdata()[0] for ln in vertical) == [39, 40]
    assert ax.get_xlabel() == "frame" and "[N]" in ax.get_ylabel()
    assert ax.get_title() == "episode 3" and ax.get_legend() is not None
    fig.savefig(tmp_path / "crossing.png")
    assert (tmp_path / "crossing.png").stat().st_size > 0
    plt.close(fig)


def test_force_crossing_from_analysis_row_with_timestamps() -> None:
    fz, fz_hat = episode()
    fstar_hat_frames = np.full(60, -2.5, np.float32)
    r = crossing_analysis(fz, fz_hat, fstar_hat_frames, None, np.zeros(60, np.int64),
                          fstar_reference=[-3.0], closing_start=[10], n_resamples=0)
    row = r.row(0)
    ts = np.arange(60) / 30.0
    fig, ax = plt.subplots()
    out_fig, out_ax = plot_force_crossing(fz, fz_hat, row["fstar"], row["fstar_hat"],
                                          timestamp=ts, crossing=row, ax=ax)
    assert out_ax is ax and out_fig is fig
    _, _, vertical = lines(ax)
    assert sorted(ln.get_xdata()[0] for ln in vertical) == [39 / 30.0, 40 / 30.0]
    assert ax.get_xlabel() == "time [s]"
    plt.close(fig)


def test_force_crossing_missing_targets_and_crossings() -> None:
    fz, fz_hat = episode()
    fig, ax = plot_force_crossing(fz, fz_hat, None, float("nan"), crossing=(-1, None))
    data, horizontal, vertical = lines(ax)
    assert (len(data), len(horizontal), len(vertical)) == (2, 0, 0)
    plt.close(fig)
    with pytest.raises(InvalidInputError, match="^fz_hat"):
        plot_force_crossing(fz, fz_hat[:3], -1.0, -1.0)


def test_wrench_six_panels() -> None:
    rng = np.random.default_rng(0)
    w = rng.normal(size=(40, 6))
    fig, axes = plot_wrench(w, w + 0.1, timestamp=np.arange(40) / 30.0, title="wrench")
    assert axes.shape == (2, 3)
    names = [ax.get_title() for ax in axes.flat]
    assert names == ["Fx", "Fy", "Fz", "Mx", "My", "Mz"]
    assert axes[0, 2].get_ylabel() == "Fz [N]" and axes[1, 0].get_ylabel() == "Mx [N·m]"
    for k, ax in enumerate(axes.flat):
        assert [ln.get_linestyle() for ln in ax.lines] == ["-", "--"]
        np.testing.assert_allclose(ax.lines[1].get_ydata(), w[:, k] + 0.1)
    plt.close(fig)
    with pytest.raises(InvalidInputError, match="^wrench"):
        plot_wrench(w[:, :5], w[:, :5])
    with pytest.raises(InvalidInputError, match="^wrench_hat"):
        plot_wrench(w, w[:10])
