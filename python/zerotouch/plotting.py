"""Figures for one grasp episode: the force-target crossing and the six-axis wrench.

Needs matplotlib (the ``plot`` extra: ``pip install 'zerotouch[plot]'``); it is
imported only when a function here is called.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["plot_force_crossing", "plot_wrench", "WRENCH_COMPONENTS", "demo_figures"]

#: Wrench component names and units, in SPEC order.
WRENCH_COMPONENTS = (
    ("Fx", "N"), ("Fy", "N"), ("Fz", "N"), ("Mx", "N·m"), ("My", "N·m"), ("Mz", "N·m"),
)

RECORDED = "C0"
PREDICTED = "C1"


def _pyplot() -> Any:
    try:
        import matplotlib.pyplot as plt
    except ImportError as err:  # pragma: no cover - exercised only without matplotlib
        raise ImportError(
            "zerotouch.plotting needs matplotlib; install it with "
            "pip install 'zerotouch[plot]'"
        ) from err
    return plt


def _series(values: Any, name: str, n: int | None = None) -> npt.NDArray[np.float64]:
    from zerotouch.errors import InvalidInputError

    a = np.asarray(values, dtype=np.float64)
    if a.ndim != 1 or (n is not None and a.shape[0] != n):
        want = "a 1-d array" if n is None else f"shape ({n},)"
        raise InvalidInputError(f"{name}: expected {want}, found shape {a.shape}")
    return a


def _first_at_or_below(values: npt.NDArray[np.float64], threshold: float | None) -> int:
    if threshold is None or not np.isfinite(threshold):
        return -1
    hit = np.flatnonzero(values <= threshold)
    return int(hit[0]) if hit.size else -1


def _frame(value: Any) -> int:
    return -1 if value is None else int(value)


def plot_force_crossing(
    fz: Any,
    fz_hat: Any,
    fstar: float | None,
    fstar_hat: float | None,
    *,
    timestamp: Any = None,
    crossing: Any = None,
    ax: Any = None,
    title: str | None = None,
) -> tuple[Any, Any]:
    """The paper's force-crossing figure for one episode.

    Recorded Fz (solid) and predicted F̂z (dashed), the recorded target F* and the
    predicted target F̂* as horizontal lines (same colours, solid / dashed), and a
    vertical marker at each crossing (where the force first reaches its target).

    Args:
        fz: (T,) recorded normal force of the episode, N (compression negative).
        fz_hat: (T,) predicted normal force, N.
        fstar: reference F* in N (None/NaN: not drawn).
        fstar_hat: predicted (latched) F̂* in N (None/NaN: not drawn).
        timestamp: (T,) time in seconds for the x axis (default: frame index).
        crossing: the crossing frames (offsets into the episode, -1/None = none):
            a ``(predicted_frame, reference_frame)`` pair, or a mapping with those
            keys (e.g. ``CrossingAnalysis.row(episode)``). None computes them
            here as the first frame with ``fz_hat <= fstar_hat`` and with
            ``fz <= fstar``.
        ax: matplotlib Axes to draw into (default: a new figure).
        title: optional axes title.

    Returns:
        ``(figure, axes)``.
    """
    plt = _pyplot()
    z = _series(fz, "fz")
    zh = _series(fz_hat, "fz_hat", len(z))
    x = np.arange(len(z)) if timestamp is None else _series(timestamp, "timestamp", len(z))
    if crossing is None:
        pred = _first_at_or_below(zh, fstar_hat)
        ref = _first_at_or_below(z, fstar)
    elif isinstance(crossing, Mapping):
        pred = _frame(crossing.get("predicted_frame"))
        ref = _frame(crossing.get("reference_frame"))
    else:
        pred, ref = (_frame(c) for c in crossing)
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 3.6), layout="constrained")
    else:
        fig = ax.figure
    ax.plot(x, z, "-", color=RECORDED, lw=1.8, label=r"recorded $F_z$")
    ax.plot(x, zh, "--", color=PREDICTED, lw=1.8, label=r"predicted $\hat F_z$")
    if fstar is not None and np.isfinite(fstar):
        ax.axhline(fstar, color=RECORDED, ls="-", lw=1.0, alpha=0.8,
                   label=rf"recorded $F^\star$ = {fstar:.2f} N")
    if fstar_hat is not None and np.isfinite(fstar_hat):
        ax.axhline(fstar_hat, color=PREDICTED, ls="--", lw=1.0, alpha=0.8,
                   label=rf"predicted $\hat F^\star$ = {fstar_hat:.2f} N")
    for frame, color, name in [(ref, RECORDED, r"$F_z \leq F^\star$"),
                               (pred, PREDICTED, r"$\hat F_z \leq \hat F^\star$")]:
        if 0 <= frame < len(x):
            ax.axvline(x[frame], color=color, ls=":", lw=1.5, label=f"crossing {name}")
    ax.set_xlabel("time [s]" if timestamp is not None else "frame")
    ax.set_ylabel(r"$F_z$ [N]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", loc="lower left")
    if title is not None:
        ax.set_title(title)
    return fig, ax


def plot_wrench(
    wrench: Any,
    wrench_hat: Any,
    *,
    timestamp: Any = None,
    title: str | None = None,
) -> tuple[Any, Any]:
    """Recorded versus predicted six-axis wrench, one panel per component.

    Args:
        wrench: (T, 6) recorded wrench ``Fx, Fy, Fz, Mx, My, Mz`` (N, N·m).
        wrench_hat: (T, 6) predicted wrench.
        timestamp: (T,) time in seconds for the x axis (default: frame index).
        title: optional figure title.

    Returns:
        ``(figure, axes)`` with ``axes`` a (2, 3) array: forces on the top row,
        moments on the bottom row.
    """
    from zerotouch.errors import InvalidInputError

    plt = _pyplot()
    w = np.asarray(wrench, dtype=np.float64)
    wh = np.asarray(wrench_hat, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 6:
        raise InvalidInputError(f"wrench: expected shape (T, 6), found {w.shape}")
    if wh.shape != w.shape:
        raise InvalidInputError(f"wrench_hat: expected shape {w.shape}, found {wh.shape}")
    x = np.arange(len(w)) if timestamp is None else _series(timestamp, "timestamp", len(w))
    fig, axes = plt.subplots(2, 3, figsize=(10, 5), sharex=True, layout="constrained")
    for k, (ax, (name, unit)) in enumerate(zip(axes.flat, WRENCH_COMPONENTS)):
        ax.plot(x, w[:, k], "-", color=RECORDED, lw=1.5, label="recorded")
        ax.plot(x, wh[:, k], "--", color=PREDICTED, lw=1.5, label="predicted")
        ax.set_title(name)
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time [s]" if timestamp is not None else "frame")
    axes[0, 0].legend(fontsize="small")
    if title is not None:
        fig.suptitle(title)
    return fig, axes


# --- figures of the end-to-end demo (zerotouch demo) ---------------------------------------


def _pca2(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    xc = x - x.mean(axis=0)
    _, _, vt = np.linalg.svd(xc, full_matrices=False)
    return xc @ vt[:2].T


def _episode_median_latents(
    latent: npt.NDArray[Any], episode_index: npt.NDArray[np.int64], contact: npt.NDArray[np.bool_]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    ids = np.unique(episode_index)
    rows = []
    for e in ids:
        m = (episode_index == e) & contact
        if not m.any():
            m = episode_index == e
        rows.append(np.median(latent[m], axis=0))
    return ids, np.asarray(rows, dtype=np.float64)


def demo_figures(
    fig_dir: str | Path, ds: Any, pred: Mapping[str, npt.NDArray[np.float32]], ref: npt.NDArray[np.float32], cross: Any,
    split_of: npt.NDArray[Any], variant: str,
) -> dict[str, str]:
    """The figures of the end-to-end demo report (:mod:`zerotouch.pipeline`).

    Writes ``deformation_maps.png`` (recorded vs predicted tactile map at the frame
    of peak compression, dense variants only), ``force_crossing.png``, ``wrench.png``
    and ``latent_pca.png`` (PCA of episode-median contact latents) into ``fig_dir``.

    Args:
        fig_dir: output folder (must exist).
        ds: the :class:`zerotouch.datasets.GraspDataset` of the demo.
        pred: the decoder's per-frame predictions (``wrench``, ``latent``, and
            ``deformation`` in sensor units / ``contact`` for dense variants).
        ref: per-frame reference F* (NaN: none).
        cross: the :func:`zerotouch.control.crossing_analysis` result of the test episodes.
        split_of: per-episode split names (``ds.episode_values("split")``).
        variant: the decoder variant shown.

    Returns:
        figure name -> file name (relative to ``fig_dir``).
    """
    fig_dir = Path(fig_dir)
    import matplotlib

    matplotlib.use("Agg")
    plt = _pyplot()

    figs: dict[str, str] = {}
    test_ids = np.unique(ds.episode_index[split_of == "test"])
    # an episode with a reference F*, else the first test episode
    with_ref = [e for e in test_ids if np.isfinite(ref[ds.episode_index == e]).any()]
    ep = int(with_ref[0] if with_ref else test_ids[0])
    m = ds.episode_index == ep
    ts = ds.timestamp[m]
    # deformation maps: recorded vs predicted at the frame of peak compression
    if "deformation" in pred and ds.deformation is not None:
        k = int(np.argmin(ds.fz[m]))
        rec, hat = ds.deformation[m][k], pred["deformation"][m][k]
        fig, axes = plt.subplots(2, 4, figsize=(12, 5))
        names = ["dz [mm]", "dx [mm]", "dy [mm]", "contact"]
        for j in range(4):
            a = rec[..., j] if j < 3 else ds.contact[m][k]
            b = hat[..., j] if j < 3 else pred["contact"][m][k]
            lim = float(max(np.abs(a).max(), np.abs(b).max(), 1e-6))
            cmap, vmin = ("viridis", 0.0) if j == 3 else ("coolwarm", -lim)
            for row, img in enumerate((a, b)):
                im = axes[row, j].imshow(img, cmap=cmap, vmin=vmin, vmax=lim)
                axes[row, j].set_title(f"{'recorded' if row == 0 else 'predicted'} {names[j]}", fontsize=9)
                axes[row, j].axis("off")
            fig.colorbar(im, ax=axes[:, j], shrink=0.6)
        fig.suptitle(f"Tactile map, test episode {ep}, frame {k} (peak compression)")
        fig.savefig(fig_dir / "deformation_maps.png", dpi=110)
        plt.close(fig)
        figs["deformation_maps"] = "deformation_maps.png"
    # force crossing
    at = int(np.flatnonzero(cross.episode == ep)[0]) if ep in set(cross.episode.tolist()) else None
    fstar = float(ref[m][0]) if np.isfinite(ref[m][0]) else None
    fstar_hat = float(cross.fstar_hat[at]) if at is not None and np.isfinite(cross.fstar_hat[at]) else None
    fig, _ = plot_force_crossing(ds.fz[m], pred["wrench"][m, 2], fstar, fstar_hat, timestamp=ts, title=f"Force crossing, test episode {ep}")
    fig.savefig(fig_dir / "force_crossing.png", dpi=110)
    plt.close(fig)
    figs["force_crossing"] = "force_crossing.png"
    # six-axis wrench
    fig, _ = plot_wrench(ds.wrench[m], pred["wrench"][m], timestamp=ts, title=f"Six-axis wrench, test episode {ep}")
    fig.savefig(fig_dir / "wrench.png", dpi=110)
    plt.close(fig)
    figs["wrench"] = "wrench.png"
    # PCA of episode-median contact latents
    ids, lat = _episode_median_latents(pred["latent"], ds.episode_index, ds.fz <= -0.2)
    xy = _pca2(lat)
    obj = dict(zip(ds.episodes["episode_index"], ds.episodes["object"]))
    spl = dict(zip(ds.episodes["episode_index"], ds.episodes["split"]))
    fig, ax = plt.subplots(figsize=(6, 5))
    markers = {"train": "o", "validation": "s", "test": "^"}
    objects = sorted(set(obj.values()))
    colors = plt.get_cmap("tab10")
    for e, (x, y) in zip(ids, xy):
        ax.scatter(x, y, marker=markers.get(spl[e], "o"), color=colors(objects.index(obj[e]) % 10), s=40)
    for j, o in enumerate(objects):
        ax.scatter([], [], color=colors(j % 10), label=o)
    for s, mk in markers.items():
        ax.scatter([], [], marker=mk, color="gray", label=s)
    ax.legend(fontsize=8)
    ax.set_title(f"PCA of episode-median contact latents ({variant})")
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    fig.savefig(fig_dir / "latent_pca.png", dpi=110)
    plt.close(fig)
    figs["latent_pca"] = "latent_pca.png"
    return figs
