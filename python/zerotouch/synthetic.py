"""A seeded synthetic grasp-episode generator (numpy only).

It stands in for recorded tactile grasp data in the demo, the tests and the
benchmarks. Every episode is one grasp of one object, sampled at a fixed rate,
with time in seconds from the episode start:

1. **Approach** (0.6-1.5 s): the gripper is open and still (position 0). There
   is no contact: the normal force ``fz`` is a small constant sensor offset
   (uniform in +-0.03 N) plus white sensor noise (std ``noise``, 0.03 N).
2. **Closing**: the gripper closes at a constant speed (0.4-0.8 units/s, 0 =
   open, 1 = closed) until it touches the object at its width position
   ``g_c`` (0.25-0.5). From there it keeps closing, slower (30-60 % of the
   free speed), and the object is compressed: ``fz = -k * (g - g_c) ** p``
   (stiffness ``k`` and exponent ``p`` in 1-1.6 per object). Contact onset
   (``fz <= -0.2`` N) follows within a few frames.
3. **Transient peak**: the gripper stops where the compression reaches a peak
   ``F_peak = F_ss * (1 + overshoot)`` (overshoot 15-50 %). With the gripper
   still, the force relaxes exponentially (time constant 0.05-0.2 s) to the
   steady compression ``F_ss`` -- the viscoelastic transient the paper
   describes after closure, which is why F* is a median and not the peak.
4. **Hold** (1.5-3 s, the lift-and-hold): gripper still, ``fz`` steady at
   ``F_ss`` plus noise. The object's weight (0.05-0.5 kg) loads the shear
   components along the gravity direction in the gripper frame.
5. **Release** (0.4-0.8 s): the gripper opens and the compression unloads
   linearly to zero as it passes back through ``g_c``.

An **unsuccessful** trial (``unsuccessful_fraction`` of the episodes) slips
during the hold: 0.3-1.0 s after closure the force relaxes (0.1 s) to 0-30 %
of ``F_ss``; its ``success`` flag is false.

Objects come from a small catalogue (:data:`OBJECTS`: sponge, paper cup,
fruit, plastic bottle, box, can) with their own stiffness and target-force
ranges (|F_ss| from 1 to 9 N), so targets differ between objects and grasps.
The sampling rate is drawn per episode from ``sample_rates`` (10, 15, 30 Hz).
Gripper positions carry encoder noise (std 1e-4 units, well inside the default
``stable_tol`` of 1e-3), so with the default :func:`zerotouch.labels.extract_fstar`
parameters every episode is eligible (unless unsuccessful) and its F* lies
within noise of the designed steady force :attr:`EpisodeTable.steady_force`
(``F_ss`` plus the sensor offset; the tail of the transient makes F* about
0.01 N more negative on average). The gripper stops closing, and starts to
open, exactly on a frame.

Optional outputs: the six-axis wrench ``(Fx, Fy, Fz, Mx, My, Mz)`` with
``Fz = fz``, shear ``Fx, Fy`` = a per-episode fraction (+-15 %) of ``fz`` plus
the object's weight along the gravity direction during the hold, moments =
per-episode lever arms (+-0.2, sensor-reported units) times the forces, plus
noise; the gravity direction in the gripper frame (a per-episode unit vector
tilted up to 60 degrees from the approach axis); and 18 x 24 x 3 deformation
maps ``(dz, dx, dy)``: a Gaussian contact patch whose depth follows ``|fz|``
and whose shear follows ``Fx, Fy`` (big: 5 kB a frame, off by default).

Not modelled: vision (no images or patch tokens), arm motion, sensor drift,
hysteresis between episodes, and the closed loop of the controller.

:func:`simulate_predictions` turns the ground truth into model-like
predictions with a controllable per-episode bias and per-frame noise at given
error levels (for instance the paper's table: :data:`PAPER_LEVELS`), so
evaluation code can be run end to end on data whose answer is known.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from zerotouch._checks import fraction
from zerotouch.errors import InvalidInputError

__all__ = [
    "OBJECTS",
    "PAPER_LEVELS",
    "ABLATION_FZ_MAE",
    "WRENCH_COMPONENTS",
    "ObjectModel",
    "EpisodeTable",
    "SyntheticEpisodes",
    "PredictionLevels",
    "SyntheticPredictions",
    "generate_episodes",
    "simulate_predictions",
]

WRENCH_COMPONENTS: tuple[str, ...] = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
GRID: tuple[int, int] = (18, 24)


@dataclass(frozen=True)
class ObjectModel:
    """An object class: ranges the per-episode parameters are drawn from.

    Attributes:
        name: object name.
        stiffness: (low, high) compression stiffness ``k`` (N per gripper unit**p).
        force: (low, high) magnitude of the steady compression ``|F_ss|`` (N).
        mass: (low, high) mass in kg (loads the shear during the hold).
    """

    name: str
    stiffness: tuple[float, float]
    force: tuple[float, float]
    mass: tuple[float, float]


#: The object catalogue episodes are drawn from.
OBJECTS: tuple[ObjectModel, ...] = (
    ObjectModel("sponge", (15.0, 30.0), (1.0, 3.0), (0.02, 0.08)),
    ObjectModel("paper_cup", (40.0, 80.0), (1.5, 4.0), (0.05, 0.3)),
    ObjectModel("fruit", (40.0, 90.0), (2.0, 5.0), (0.1, 0.3)),
    ObjectModel("plastic_bottle", (60.0, 120.0), (3.0, 7.0), (0.1, 0.5)),
    ObjectModel("box", (80.0, 160.0), (3.0, 8.0), (0.1, 0.4)),
    ObjectModel("can", (150.0, 300.0), (4.0, 9.0), (0.2, 0.5)),
)


@dataclass(frozen=True)
class EpisodeTable:
    """The designed parameters of each episode (E,), in episode id order.

    Attributes:
        episode: int64 episode ids (ascending, ``first_id`` onwards).
        object_name: object class of each episode (see :data:`OBJECTS`).
        split: "train", "val" or "test".
        success: bool trial outcome.
        sample_rate: float64 sampling rate (Hz).
        n_frames: int64 frames in the episode.
        steady_force: float32 designed settled compression (N, negative): the
            noise-free ``fz`` once the transient has died out (``F_ss`` plus the
            sensor offset). The F* label of a successful episode is within
            noise of it.
        peak_force: float32 designed transient peak (N, more negative).
        stiffness: float64 ``k``; exponent: float64 ``p``.
        contact_position: float64 gripper position at first touch ``g_c``.
        closed_position: float64 gripper position where closing stopped.
        contact_time / closed_time / release_time: float64 seconds from the
            episode start at which contact begins, closing stops, release begins.
    """

    episode: npt.NDArray[np.int64]
    object_name: list[str]
    split: list[str]
    success: npt.NDArray[np.bool_]
    sample_rate: npt.NDArray[np.float64]
    n_frames: npt.NDArray[np.int64]
    steady_force: npt.NDArray[np.float32]
    peak_force: npt.NDArray[np.float32]
    stiffness: npt.NDArray[np.float64]
    exponent: npt.NDArray[np.float64]
    contact_position: npt.NDArray[np.float64]
    closed_position: npt.NDArray[np.float64]
    contact_time: npt.NDArray[np.float64]
    closed_time: npt.NDArray[np.float64]
    release_time: npt.NDArray[np.float64]


@dataclass(frozen=True)
class SyntheticEpisodes:
    """Synthetic grasp episodes: per-frame arrays (N frames, episodes contiguous
    and in id order) and the per-episode design.

    Attributes:
        fz: (N,) float32 normal force (N, compression negative).
        gripper: (N,) float32 gripper position (0 open, 1 closed).
        episode_index: (N,) int64 episode id per frame.
        frame_index: (N,) int64 frame offset within the episode.
        timestamp: (N,) float64 seconds from the episode start.
        success: (N,) bool trial outcome, constant within an episode.
        split: (N,) str split of each frame's episode ("train", "val", "test").
        gravity: (N, 3) float32 unit gravity direction in the gripper frame.
        wrench: (N, 6) float32 ``Fx, Fy, Fz, Mx, My, Mz`` (column 2 equals ``fz``),
            or None.
        deformation: (N, 18, 24, 3) float32 ``(dz, dx, dy)`` maps, or None.
        deform_scale: (3,) float32 per-channel deformation scale (for
            normalized deformation errors).
        episodes: the per-episode design (:class:`EpisodeTable`).
    """

    fz: npt.NDArray[np.float32]
    gripper: npt.NDArray[np.float32]
    episode_index: npt.NDArray[np.int64]
    frame_index: npt.NDArray[np.int64]
    timestamp: npt.NDArray[np.float64]
    success: npt.NDArray[np.bool_]
    split: npt.NDArray[np.str_]
    gravity: npt.NDArray[np.float32]
    wrench: npt.NDArray[np.float32] | None
    deformation: npt.NDArray[np.float32] | None
    deform_scale: npt.NDArray[np.float32]
    episodes: EpisodeTable

    def __len__(self) -> int:
        return int(self.fz.shape[0])

    def split_mask(self, split: str) -> npt.NDArray[np.bool_]:
        """Per-frame mask of the frames of one split.

        Args:
            split: "train", "val" or "test".

        Returns:
            (N,) bool.
        """
        return np.asarray(self.split == split)


def generate_episodes(
    n_episodes: int = 64,
    *,
    seed: int = 0,
    unsuccessful_fraction: float = 0.0,
    sample_rates: Sequence[float] = (10.0, 15.0, 30.0),
    noise: float = 0.03,
    wrench: bool = True,
    deformation: bool = False,
    splits: Mapping[str, float] | None = None,
    first_id: int = 0,
) -> SyntheticEpisodes:
    """Generate seeded synthetic grasp episodes (see the module docstring).

    Args:
        n_episodes: number of episodes (>= 1).
        seed: seed of the numpy random generator; equal seeds give equal data.
        unsuccessful_fraction: fraction of episodes (rounded) that slip during the
            hold and are marked unsuccessful.
        sample_rates: sampling rates (Hz) drawn from per episode.
        noise: std of the white force-sensor noise (N, >= 0).
        wrench: also generate the six-axis wrench.
        deformation: also generate 18 x 24 x 3 deformation maps (5 kB a frame).
        splits: split name -> share of the episodes; default train 0.7, val
            0.12, test 0.18 (about the paper's 187 / 31 / 46).
        first_id: id of the first episode (ids are consecutive).

    Returns:
        SyntheticEpisodes.

    Raises:
        InvalidInputError: a parameter out of range.
    """
    if int(n_episodes) < 1:
        raise InvalidInputError(f"n_episodes: expected >= 1, found {n_episodes}")
    n_ep = int(n_episodes)
    unsuccessful_fraction = fraction("unsuccessful_fraction", unsuccessful_fraction)
    rates_choice = np.asarray(sample_rates, dtype=np.float64)
    if rates_choice.ndim != 1 or rates_choice.size == 0 or not np.all(rates_choice >= 5.0):
        raise InvalidInputError(f"sample_rates: expected rates >= 5 Hz, found {list(rates_choice)}")
    if not (math.isfinite(noise) and noise >= 0):
        raise InvalidInputError(f"noise: expected a finite value >= 0, found {noise}")
    split_shares = dict(splits) if splits is not None else {"train": 0.7, "val": 0.12, "test": 0.18}
    if not split_shares or any(not (s >= 0) for s in split_shares.values()) or sum(split_shares.values()) <= 0:
        raise InvalidInputError(f"splits: expected non-negative shares, found {split_shares}")

    rng = np.random.default_rng(seed)
    u = rng.uniform

    # ---- per-episode design ------------------------------------------------
    obj = rng.integers(0, len(OBJECTS), n_ep)
    lo = lambda f: np.array([getattr(o, f)[0] for o in OBJECTS])[obj]  # noqa: E731
    hi = lambda f: np.array([getattr(o, f)[1] for o in OBJECTS])[obj]  # noqa: E731
    k = u(lo("stiffness"), hi("stiffness"))
    f_ss = -u(lo("force"), hi("force"))  # steady compression, negative
    mass = u(lo("mass"), hi("mass"))
    p = u(1.0, 1.6, n_ep)
    overshoot = u(0.15, 0.5, n_ep)
    f_peak = f_ss * (1.0 + overshoot)
    offset = u(-0.03, 0.03, n_ep)
    rate = rates_choice[rng.integers(0, rates_choice.size, n_ep)]

    t_approach = u(0.6, 1.5, n_ep)
    v_free = u(0.4, 0.8, n_ep)
    v_squeeze = v_free * u(0.3, 0.6, n_ep)
    g_c = u(0.25, 0.5, n_ep)
    d_peak = (-f_peak / k) ** (1.0 / p)
    g_f = g_c + d_peak
    t_contact = t_approach + g_c / v_free
    # The gripper stops, and starts to open, exactly on a frame (the squeeze speed
    # is adjusted to fit), as a position-controlled gripper reports it.
    t_closed = np.ceil((t_contact + d_peak / v_squeeze) * rate) / rate
    v_squeeze = d_peak / (t_closed - t_contact)
    tau = u(0.05, 0.2, n_ep)
    t_release = np.round((t_closed + u(1.5, 3.0, n_ep)) * rate) / rate
    v_open = u(0.5, 1.0, n_ep)
    t_end = t_release + u(0.4, 0.8, n_ep)

    n_bad = int(round(unsuccessful_fraction * n_ep))
    success = np.ones(n_ep, dtype=bool)
    success[rng.permutation(n_ep)[:n_bad]] = False
    t_slip = t_closed + u(0.3, 1.0, n_ep)
    slip_level = u(0.0, 0.3, n_ep)

    names = list(split_shares)
    shares = np.array([split_shares[s] for s in names], dtype=np.float64)
    split_id = rng.choice(len(names), size=n_ep, p=shares / shares.sum())

    # Gravity in the gripper frame: the approach axis (-z) tilted up to 60 degrees.
    tilt = np.radians(u(0.0, 60.0, n_ep))
    azim = u(0.0, 2 * np.pi, n_ep)
    grav = np.stack([np.sin(tilt) * np.cos(azim), np.sin(tilt) * np.sin(azim), -np.cos(tilt)], axis=1)

    n_frames = np.floor(t_end * rate).astype(np.int64) + 1

    # ---- per-frame signals (vectorized over all frames) ---------------------
    n = int(n_frames.sum())
    e = np.repeat(np.arange(n_ep), n_frames)
    starts = np.cumsum(n_frames) - n_frames
    frame = np.arange(n, dtype=np.int64) - starts[e]
    t = frame / rate[e]

    te, tc, tf, tr = t_approach[e], t_contact[e], t_closed[e], t_release[e]
    gc, gf = g_c[e], g_f[e]
    closing_free = (t >= te) & (t < tc)
    squeezing = (t >= tc) & (t < tf)
    holding = (t >= tf) & (t < tr)
    releasing = t >= tr
    g: np.ndarray = np.zeros(n)
    g = np.where(closing_free, v_free[e] * (t - te), g)
    g = np.where(squeezing, gc + v_squeeze[e] * (t - tc), g)
    g = np.where(holding, gf, g)
    g = np.where(releasing, np.maximum(gf - v_open[e] * (t - tr), 0.0), g)

    def hold_force(at: np.ndarray) -> np.ndarray:
        """Force with the gripper still, at times `at` (>= closure): the transient
        decaying to F_ss, and for unsuccessful trials the slip after t_slip."""
        settled = f_ss[e] + (f_peak[e] - f_ss[e]) * np.exp(-np.clip(at - tf, 0.0, None) / tau[e])
        slip = f_ss[e] * (slip_level[e] + (1 - slip_level[e]) * np.exp(-np.clip(at - t_slip[e], 0.0, None) / 0.1))
        return np.where(~success[e] & (at >= t_slip[e]), np.maximum(settled, slip), settled)

    force: np.ndarray = np.zeros(n)
    force = np.where(squeezing, -k[e] * np.clip(g - gc, 0.0, None) ** p[e], force)
    force = np.where(holding, hold_force(t), force)
    # Release: unload linearly from the force at release time to zero at g_c.
    force = np.where(releasing, hold_force(tr) * np.clip((g - gc) / (gf - gc), 0.0, 1.0), force)

    fz = force + offset[e] + rng.normal(0.0, noise, n)
    gripper = g + rng.normal(0.0, 1e-4, n)

    gravity = grav[e].astype(np.float32)
    wrench_out: npt.NDArray[np.float32] | None = None
    fx = fy = None
    if wrench or deformation:
        shear = u(-0.15, 0.15, (n_ep, 2))
        weight = np.where(holding, mass[e] * 9.81, 0.0)
        fx = shear[e, 0] * force + weight * grav[e, 0] + rng.normal(0, noise, n)
        fy = shear[e, 1] * force + weight * grav[e, 1] + rng.normal(0, noise, n)
    if wrench:
        assert fx is not None and fy is not None
        lever = u(-0.2, 0.2, (n_ep, 3))
        mx = lever[e, 1] * force - lever[e, 2] * fy + rng.normal(0, noise / 2, n)
        my = -lever[e, 0] * force + lever[e, 2] * fx + rng.normal(0, noise / 2, n)
        mz = lever[e, 0] * fy - lever[e, 1] * fx + rng.normal(0, noise / 4, n)
        wrench_out = np.stack([fx, fy, fz, mx, my, mz], axis=1).astype(np.float32)

    deform_scale = np.array([1.0, 0.25, 0.25], dtype=np.float32)
    deformation_out: npt.NDArray[np.float32] | None = None
    if deformation:
        assert fx is not None and fy is not None
        gh, gw = GRID
        center = np.stack([u(4, gh - 5, n_ep), u(5, gw - 6, n_ep)], axis=1)
        width = u(2.0, 4.0, n_ep)
        rows = np.arange(gh)[None, :, None]
        cols = np.arange(gw)[None, None, :]
        deformation_out = np.empty((n, gh, gw, 3), dtype=np.float32)
        for ep in range(n_ep):
            sl = slice(int(starts[ep]), int(starts[ep] + n_frames[ep]))
            patch = np.exp(
                -((rows - center[ep, 0]) ** 2 + (cols - center[ep, 1]) ** 2) / (2 * width[ep] ** 2)
            ).astype(np.float32)
            depth_scale = (-force[sl] / 5.0).astype(np.float32)[:, None, None]
            deformation_out[sl, :, :, 0] = depth_scale * patch
            deformation_out[sl, :, :, 1] = (fx[sl] * 0.05).astype(np.float32)[:, None, None] * patch
            deformation_out[sl, :, :, 2] = (fy[sl] * 0.05).astype(np.float32)[:, None, None] * patch
        deformation_out += rng.normal(0.0, 0.005, deformation_out.shape).astype(np.float32)

    ids = np.arange(first_id, first_id + n_ep, dtype=np.int64)
    split_names = np.array(names)[split_id]
    table = EpisodeTable(
        episode=ids,
        object_name=[OBJECTS[i].name for i in obj],
        split=split_names.tolist(),
        success=success,
        sample_rate=rate,
        n_frames=n_frames,
        steady_force=(f_ss + offset).astype(np.float32),
        peak_force=(f_peak + offset).astype(np.float32),
        stiffness=k,
        exponent=p,
        contact_position=g_c,
        closed_position=g_f,
        contact_time=t_contact,
        closed_time=t_closed,
        release_time=t_release,
    )
    return SyntheticEpisodes(
        fz=fz.astype(np.float32),
        gripper=gripper.astype(np.float32),
        episode_index=ids[e],
        frame_index=frame,
        timestamp=t,
        success=success[e],
        split=split_names[e],
        gravity=gravity,
        wrench=wrench_out,
        deformation=deformation_out,
        deform_scale=deform_scale,
        episodes=table,
    )


@dataclass(frozen=True)
class PredictionLevels:
    """Target error levels of simulated predictions.

    Attributes:
        wrench_mae: expected episode-averaged MAE per wrench component
            (Fx, Fy, Fz in N; Mx, My, Mz in N m).
        deformation_mae: expected normalized deformation MAE.
        fstar_mae: expected per-episode |F^* - F*| (N); must exceed
            ``|fstar_signed|``.
        fstar_signed: expected per-episode signed error F^* - F* (N; negative =
            stronger compression asked for).
    """

    wrench_mae: tuple[float, float, float, float, float, float]
    deformation_mae: float
    fstar_mae: float
    fstar_signed: float


#: The error levels of the paper's final model (Table II), per split.
PAPER_LEVELS: dict[str, PredictionLevels] = {
    "train": PredictionLevels((0.058, 0.059, 0.111, 0.120, 0.127, 0.043), 0.157, 0.074, -0.015),
    "val": PredictionLevels((0.117, 0.150, 0.531, 0.405, 0.635, 0.221), 0.393, 0.451, -0.348),
    "test": PredictionLevels((0.385, 0.292, 0.828, 0.649, 0.849, 0.352), 0.610, 0.679, -0.490),
}

#: The paper's architecture ablation (Table I): variant -> (train, val) Fz MAE in N.
ABLATION_FZ_MAE: dict[str, tuple[float, float]] = {
    "state_only": (0.651, 2.017),
    "pooled_rgb": (0.185, 1.115),
    "attention_film": (0.173, 0.828),
    "tactile_map": (0.108, 0.752),
    "full": (0.117, 0.531),
}


@dataclass(frozen=True)
class SyntheticPredictions:
    """Model-like per-frame predictions (same frames as the episodes).

    Attributes:
        wrench: (N, 6) float32 predicted wrench.
        fstar: (N,) float32 predicted F* per frame.
        deformation: (N, 18, 24, 3) float32 predicted deformation, or None.
    """

    wrench: npt.NDArray[np.float32]
    fstar: npt.NDArray[np.float32]
    deformation: npt.NDArray[np.float32] | None


_HALF_NORMAL = math.sqrt(2.0 / math.pi)


def _folded_mean(mu: float, sigma: float) -> float:
    """E|X| for X ~ N(mu, sigma^2)."""
    if sigma <= 0:
        return abs(mu)
    z = mu / sigma
    return sigma * _HALF_NORMAL * math.exp(-0.5 * z * z) + mu * math.erf(z / math.sqrt(2.0))


def _sigma_for(mae: float, mu: float) -> float:
    """The sigma with E|N(mu, sigma^2)| = mae (bisection; mae > |mu|)."""
    lo, hi = 0.0, max(mae, 1e-12) / _HALF_NORMAL + 1.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if _folded_mean(mu, mid) < mae:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def simulate_predictions(
    data: SyntheticEpisodes,
    levels: PredictionLevels | str = "val",
    *,
    seed: int = 1,
    episode_share: float = 0.5,
    fstar_frame_noise: float = 0.02,
    reference_fstar: npt.ArrayLike | None = None,
) -> SyntheticPredictions:
    """Model-like predictions from the ground truth at given error levels.

    Wrench component q: ``pred = truth + b_e + n_t`` with a per-episode bias
    ``b_e ~ N(0, episode_share * s^2)`` and per-frame noise
    ``n_t ~ N(0, (1 - episode_share) * s^2)``, ``s = mae_q / sqrt(2/pi)``, so the
    expected episode-averaged MAE is ``levels.wrench_mae[q]``. Deformation: the
    same per cell, in units of ``data.deform_scale``. F*: every frame of episode
    ``e`` predicts ``ref_e + mu + eps_e + eta_t`` with ``mu = levels.fstar_signed``,
    ``eps_e ~ N(0, sigma^2)`` (sigma chosen so that ``E|mu + eps_e|`` equals
    ``levels.fstar_mae``) and small frame noise ``eta_t`` (std
    ``fstar_frame_noise``), so the per-episode median has the requested signed
    and absolute errors in expectation.

    Args:
        data: episodes from :func:`generate_episodes`.
        levels: a :class:`PredictionLevels`, or a key of :data:`PAPER_LEVELS`.
        seed: seed of the noise.
        episode_share: share (0-1) of the wrench/deformation error variance that
            is a per-episode bias rather than frame noise.
        fstar_frame_noise: std of the per-frame F* noise (N).
        reference_fstar: optional (E,) per-episode F* to centre the F*
            predictions on (e.g. extracted labels; NaN falls back to the
            design); default the designed steady force.

    Returns:
        SyntheticPredictions.
    """
    if isinstance(levels, str):
        if levels not in PAPER_LEVELS:
            raise InvalidInputError(f"levels: expected one of {sorted(PAPER_LEVELS)}, found {levels!r}")
        levels = PAPER_LEVELS[levels]
    share = fraction("episode_share", episode_share)
    if not levels.fstar_mae > abs(levels.fstar_signed):
        raise InvalidInputError(
            f"levels: expected fstar_mae > |fstar_signed|, found {levels.fstar_mae} and {levels.fstar_signed}"
        )
    rng = np.random.default_rng(seed)
    ids = data.episodes.episode
    e = np.searchsorted(ids, data.episode_index)
    n, n_ep = len(data), ids.size

    def noisy(truth: np.ndarray, mae: float, per_episode_shape: tuple[int, ...]) -> np.ndarray:
        s = mae / _HALF_NORMAL
        bias = rng.normal(0.0, s * math.sqrt(share), (n_ep, *per_episode_shape))
        frame = rng.normal(0.0, s * math.sqrt(1.0 - share), truth.shape)
        return truth + bias[e] + frame

    truth_wrench = data.wrench
    if truth_wrench is None:
        truth_wrench = np.zeros((n, 6), dtype=np.float32)
        truth_wrench[:, 2] = data.fz
    scale = np.asarray(levels.wrench_mae, dtype=np.float64)
    wrench = noisy(truth_wrench / scale, 1.0, (6,)) * scale

    deformation = None
    if data.deformation is not None:
        d_scale = data.deform_scale.astype(np.float64)
        deformation = (noisy(data.deformation / d_scale, levels.deformation_mae, (1, 1, 3)) * d_scale).astype(
            np.float32
        )

    ref = data.episodes.steady_force.astype(np.float64)
    if reference_fstar is not None:
        given = np.asarray(reference_fstar, dtype=np.float64)
        if given.shape != (n_ep,):
            raise InvalidInputError(f"reference_fstar: expected shape ({n_ep},), found {given.shape}")
        ref = np.where(np.isfinite(given), given, ref)
    sigma = _sigma_for(levels.fstar_mae, levels.fstar_signed)
    episode_fstar = ref + levels.fstar_signed + rng.normal(0.0, sigma, n_ep)
    fstar = episode_fstar[e] + rng.normal(0.0, fstar_frame_noise, n)
    return SyntheticPredictions(
        wrench=wrench.astype(np.float32),
        fstar=fstar.astype(np.float32),
        deformation=deformation,
    )
