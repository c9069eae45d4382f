"""Scale-out on Ray (the optional ``ray`` extra): dataset evaluation and grasp trials.

* :func:`evaluate_dataset_ray` evaluates a decoder over a LeRobot dataset with
  ``ray.data``: blocks are read from the dataset's parquet files, ``map_batches``
  runs the Rust decoder on each block and folds it into a
  :class:`zerotouch.metrics.MetricsAccumulator`, and the driver merges the block
  accumulators. The F* references and eligible frames need whole episodes, so the
  driver computes them first from the light force/gripper columns (no images) and
  ships them to the workers as one object.
  Blocks are merged in the order of their first frame ``index`` (whatever order Ray
  finishes them in), which is exactly one local pass: an accumulator merged with a
  later shard continues the episodes of the earlier one. The result is
  bit-identical to :func:`zerotouch.report.evaluate_split` over all frames.
* :func:`run_grasp_benchmark_ray` runs the closed-loop grasp benchmark's trials as
  Ray tasks (one task per trial, through the benchmark's per-trial job).

Neither calls ``ray.init``: connect first (``ray.init()`` locally or
``ray.init(address="auto")`` on a cluster); Ray starts a local instance otherwise.
"""

from __future__ import annotations

import io
import math
import pickle
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from zerotouch.errors import InvalidInputError

__all__ = ["evaluate_dataset_ray", "run_grasp_benchmark_ray"]


def _ray() -> Any:
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError("zerotouch.distributed needs ray: pip install 'zerotouch[ray]'") from exc
    return ray


def _labels(ds: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(index, F* reference per frame, eligible per frame) from whole episodes."""
    from zerotouch import labels as zl
    from zerotouch.training import fstar_targets

    fstar, _, _ = fstar_targets(ds)
    eligible = np.asarray(zl.precontact_mask(ds.fz, ds.episode_index), dtype=bool)
    return np.asarray(ds.index, dtype=np.int64), fstar.astype(np.float32), eligible


class _BlockEvaluator:
    """One block of frames -> one serialized accumulator (the decoder is loaded once
    per worker process and cached)."""

    _cache: dict[tuple[str, str | int], Any] = {}

    def __init__(self, model_path: str, labels: Any, keys: dict[str, str], patch: int, encoder: str | None = None) -> None:
        import zerotouch
        from zerotouch.encoders import ModelEncoder, PatchEncoder

        key = (model_path, encoder if encoder is not None else patch)
        if key not in self._cache:
            self._cache.clear()
            enc = ModelEncoder(encoder, num_threads=1) if encoder is not None else PatchEncoder(patch=patch)
            self._cache[key] = (zerotouch.ContactDecoder.load(model_path, num_threads=1), enc)
        self.decoder, self.encoder = self._cache[key]
        ray = _ray()
        if isinstance(labels, ray.ObjectRef):
            labels = ray.get(labels)
        self.lut_index, self.fstar, self.eligible = labels
        self.keys = keys

    def __call__(self, table: Any) -> dict[str, Any]:
        from PIL import Image

        from zerotouch.datasets.lerobot import _to_numpy
        from zerotouch.datasets.evaluate import predict_frames
        from zerotouch.metrics import MetricsAccumulator

        k = self.keys
        index = _to_numpy(table.column("index"), [1]).astype(np.int64)
        order = np.argsort(index, kind="stable")
        index = index[order]
        episode = _to_numpy(table.column("episode_index"), [1]).astype(np.int64)[order]
        state = _to_numpy(table.column(k["state"]), [int(k["state_dim"])]).astype(np.float32).reshape(len(index), -1)[order]
        wrench = _to_numpy(table.column(k["wrench"]), [6]).astype(np.float32)[order]
        gravity = _to_numpy(table.column(k["gravity"]), [3]).astype(np.float32)[order]
        data = table.column(k["image"]).combine_chunks().field("bytes")
        images = []
        for r in order:
            with Image.open(io.BytesIO(data[int(r)].as_py())) as im:
                images.append(np.asarray(im.convert("RGB"), dtype=np.uint8))
        tokens = self.encoder(np.stack(images))
        pred = predict_frames(self.decoder, tokens, state[:, int(k["gripper_index"])], gravity)
        pos = np.searchsorted(self.lut_index, index)
        acc = MetricsAccumulator()
        acc.update(episode, wrench_pred=pred["wrench"], wrench_target=wrench, fstar_pred=pred["fstar"],
                   fstar_reference=self.fstar[pos], eligible=self.eligible[pos])
        return {"first": np.array([index[0]], np.int64), "frames": np.array([len(index)], np.int64),
                "state": np.array([pickle.dumps(acc)], dtype=object)}


def _evaluate_block(table: Any, *, model: str, labels: Any, keys: dict[str, str], patch: int, encoder: str | None = None) -> dict[str, Any]:
    return _BlockEvaluator(model, labels, keys, patch, encoder)(table)


def evaluate_dataset_ray(
    root: str | Path,
    model: str | Path,
    *,
    patch: int = 16,
    encoder: str | Path | None = None,
    concurrency: int = 2,
    blocks: int | None = None,
    **load_kwargs: Any,
) -> Any:
    """Wrench and F* metrics of a decoder over a whole LeRobot dataset on Ray.

    Args:
        root: dataset folder (image cameras stored in the parquet files).
        model: decoder checkpoint path (loaded once per Ray actor).
        patch: :class:`zerotouch.encoders.PatchEncoder` patch size (as in training),
            used when ``encoder`` is None.
        encoder: a DINOv2-architecture encoder folder (e.g. the bundled model's
            ``zerotouch.data.bundled_model_dir() / "encoder"``), run by
            :class:`zerotouch.encoders.ModelEncoder`; None: the patch encoder.
        concurrency: at most this many blocks evaluated at once.
        blocks: number of read blocks (``override_num_blocks``; default: Ray's).
        **load_kwargs: feature-name mapping for :func:`~zerotouch.datasets.load_lerobot`.

    Returns:
        The :class:`zerotouch.metrics.MetricsResult`, bit-identical to
        :func:`zerotouch.report.evaluate_split` over all frames in file order.
    """
    ray = _ray()
    from zerotouch.datasets.lerobot import load_lerobot
    from zerotouch.metrics import MetricsAccumulator

    if not 1 <= concurrency <= 4096:
        raise InvalidInputError(f"concurrency: expected in [1, 4096], found {concurrency}")
    if blocks is not None and not 1 <= blocks <= 1 << 20:
        raise InvalidInputError(f"blocks: expected in [1, 1048576], found {blocks}")
    ds = load_lerobot(root, **load_kwargs)  # light columns only; images are read by the workers
    if not ds.has_images or ds.info["features"][ds.image_key]["dtype"] != "image":
        raise InvalidInputError(f"root: expected an image camera stored in the parquet files, found {ds.image_key!r}")
    state_key = load_kwargs.get("state_key", "observation.state")
    assert ds.state is not None
    keys = {
        "state": state_key, "state_dim": str(ds.state.shape[1]), "gripper_index": str(load_kwargs.get("gripper_index", 0)),
        "wrench": load_kwargs.get("wrench_key", "observation.wrench"), "gravity": load_kwargs.get("gravity_key", "observation.gravity"),
        "image": ds.image_key,
    }
    for name in ("wrench", "gravity"):
        if keys[name] not in ds.info["features"]:
            raise InvalidInputError(f"{name}_key: the Ray path reads {name} as its own feature, found none named {keys[name]!r}")
    labels_ref = ray.put(_labels(ds))  # sorted by index (load_lerobot's order)
    files = [str(f) for f in ds._files]  # noqa: SLF001
    columns = ["index", "episode_index", keys["state"], keys["wrench"], keys["gravity"], keys["image"]]
    read = ray.data.read_parquet(files, columns=columns, override_num_blocks=blocks)
    # a plain function (fused with the read into one task per block); Ray resolves
    # the labels object once per task
    out = read.map_batches(
        _evaluate_block, fn_kwargs={"model": str(model), "labels": labels_ref, "keys": keys, "patch": patch,
                   "encoder": None if encoder is None else str(encoder)},
        batch_size=None, batch_format="pyarrow", compute=ray.data.TaskPoolStrategy(size=concurrency),
    )
    rows = out.take_all()
    rows.sort(key=lambda r: int(r["first"]))
    acc = MetricsAccumulator()
    for r in rows:
        acc.merge(pickle.loads(r["state"]))
    if sum(int(r["frames"]) for r in rows) != len(ds):
        raise InvalidInputError(f"root: expected {len(ds)} frames from the blocks, found {sum(int(r['frames']) for r in rows)}")
    return acc.compute()


def run_grasp_benchmark_ray(
    *,
    conditions: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    trials: int = 20,
    seed: int = 0,
    fixed_force: float | None = None,
    record: bool = False,
    num_cpus: float = 1.0,
) -> Any:
    """The closed-loop grasp benchmark with one Ray task per trial.

    Same trials, seeds and result as :func:`zerotouch.sim.benchmark.run_grasp_benchmark`
    (without an estimator: the learned estimator renders in-process).

    Args:
        conditions: condition keys (default the paper's three).
        methods: method keys (default the benchmark's).
        trials: trials per condition (1..100000).
        seed: benchmark seed.
        fixed_force: target of ``fixed_force`` (default: calibrated on the driver).
        record: keep per-tick traces.
        num_cpus: CPUs reserved per task.

    Returns:
        A :class:`zerotouch.sim.benchmark.BenchmarkResult`.
    """
    ray = _ray()
    from zerotouch.sim import benchmark as bm

    if isinstance(trials, bool) or not isinstance(trials, int) or not 1 <= trials <= 100_000:
        raise InvalidInputError(f"trials: expected an integer in [1, 100000], found {trials!r}")
    t0 = time.perf_counter()
    spec, search = bm.ProtocolSpec(), bm.ReferenceSpec()
    conditions = list(conditions) if conditions is not None else list(bm.PAPER_CONDITIONS)
    methods = list(methods) if methods is not None else list(bm.DEFAULT_METHODS)
    for c in conditions:
        if c not in bm.CONDITIONS:
            raise InvalidInputError(f"conditions: expected keys of {sorted(bm.CONDITIONS)}, found {c!r}")
    for m in methods:
        if m not in bm.METHOD_NAMES or m == "estimator":
            raise InvalidInputError(f"methods: expected names from {[n for n in bm.METHOD_NAMES if n != 'estimator']}, found {m!r}")
    if fixed_force is None:
        fixed_force = bm.calibrate_fixed_force(spec=spec, search=search)[0] if "fixed_force" in methods else -4.0
        if not math.isfinite(fixed_force):
            fixed_force = -4.0
    jobs = [
        bm._Job(bm.make_trial(c, i, seed=seed), tuple(methods), float(fixed_force), None, spec, search, record, seed)  # noqa: SLF001
        for c in conditions
        for i in range(trials)
    ]
    task = ray.remote(num_cpus=num_cpus)(bm._run_job)  # noqa: SLF001
    results = ray.get([task.remote(j) for j in jobs])
    return bm.BenchmarkResult(
        conditions=conditions, methods=methods, trials=[t for r in results for t in r.trials],
        references={(j.trial.condition, j.trial.index): r.reference for j, r in zip(jobs, results)},
        fixed_force=float(fixed_force), seed=seed, n_trials=trials, wall_time=time.perf_counter() - t0,
    )
