"""LeRobotDataset v3.0 on disk: a writer and a reader that need only pyarrow.

The layout is the one ``lerobot`` (>= 0.4, ``CODEBASE_VERSION = "v3.0"``) reads::

    root/
      meta/info.json                               codebase_version, fps, features, ...
      meta/stats.json                              per-feature min/max/mean/std/count
      meta/tasks.parquet                           task string (index) -> task_index
      meta/episodes/chunk-000/file-000.parquet     one row per episode
      data/chunk-000/file-000.parquet              one row per frame

Frame columns: ``index``, ``episode_index``, ``frame_index``, ``timestamp``,
``task_index`` and one column per feature of ``info.json``. Feature storage follows the
Hugging Face ``datasets`` types that ``lerobot`` maps features to: shape ``(1,)`` -> a
scalar column, ``(n,)`` -> a fixed-size list, ``(h, w[, c])`` -> nested lists, ``image``
-> a ``{bytes, path}`` struct holding a PNG. Episode rows carry ``episode_index``,
``tasks``, ``length``, ``dataset_from_index``/``dataset_to_index``,
``data/chunk_index``/``data/file_index`` and ``meta/episodes/chunk_index``/``file_index``,
plus this package's own columns under ``zerotouch/`` (split, object, success, ...).
``info["splits"]`` maps split names to ``"start:end"`` episode ranges.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CODEBASE_VERSION",
    "GraspDataset",
    "LeRobotWriter",
    "load_lerobot",
    "write_lerobot",
]

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"

WRIST = "observation.images.wrist"
STATE = "observation.state"
GRAVITY = "observation.gravity"
WRENCH = "observation.wrench"
DEFORMATION = "observation.tactile.deformation"
CONTACT = "observation.tactile.contact"
ACTION = "action"
WRENCH_NAMES = ["Fx", "Fy", "Fz", "Mx", "My", "Mz"]

_INDEX_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def _pa() -> Any:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq  # noqa: F401
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError("zerotouch.datasets needs pyarrow: pip install 'zerotouch[data]'") from exc
    return pa


def _png(image: NDArray[np.uint8]) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _unpng(data: bytes) -> NDArray[np.uint8]:
    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def _column(values: NDArray[Any], dtype: str) -> Any:
    """An arrow array for one feature column (storage of its ``datasets`` type)."""
    pa = _pa()
    arrow = {"float32": pa.float32(), "int64": pa.int64(), "bool": pa.bool_()}[dtype]
    n = values.shape[0]
    shape = values.shape[1:]
    flat = pa.array(np.ascontiguousarray(values).reshape(-1), type=arrow)
    if len(shape) == 0 or shape == (1,):
        return flat
    if len(shape) == 1:
        return pa.FixedSizeListArray.from_arrays(flat, shape[0])
    # Nested variable-size lists: the storage of datasets.Array2D / Array3D.
    arr = flat
    for dim in reversed(shape):
        count = arr.__len__() // dim
        offsets = pa.array(np.arange(count + 1, dtype=np.int32) * dim, type=pa.int32())
        arr = pa.ListArray.from_arrays(offsets, arr)
    assert len(arr) == n
    return arr


def _hf_feature(ft: Mapping[str, Any]) -> dict[str, Any]:
    """The ``datasets`` serialisation of a feature (stored in the parquet metadata)."""
    dtype, shape = ft["dtype"], list(ft["shape"])
    if dtype == "image":
        return {"_type": "Image"}
    if shape == [1]:
        return {"dtype": dtype, "_type": "Value"}
    if len(shape) == 1:
        return {"feature": {"dtype": dtype, "_type": "Value"}, "length": shape[0], "_type": "Sequence"}
    return {"shape": shape, "dtype": dtype, "_type": f"Array{len(shape)}D"}


def _stats(values: NDArray[Any], *, image: bool = False) -> dict[str, Any]:
    if image:
        x = values.astype(np.float64) / 255.0  # (n, h, w, 3) -> per channel, shape (3, 1, 1)
        axes = (0, 1, 2)
        red = lambda f: f(x, axis=axes).reshape(3, 1, 1).tolist()  # noqa: E731
        return {"min": red(np.min), "max": red(np.max), "mean": red(np.mean), "std": red(np.std), "count": [int(values.shape[0])]}
    x = values.astype(np.float64)
    if x.ndim == 1:
        x = x[:, None]
    return {
        "min": x.min(axis=0).tolist(),
        "max": x.max(axis=0).tolist(),
        "mean": x.mean(axis=0).tolist(),
        "std": x.std(axis=0).tolist(),
        "count": [int(values.shape[0])],
    }


@dataclass
class _Episode:
    index: int
    length: int
    task: str
    meta: dict[str, Any]


class LeRobotWriter:
    """Write frames episode by episode into a LeRobotDataset v3.0 folder.

    Args:
        root: output folder (created; must be empty or absent).
        features: feature name -> ``{"dtype", "shape", "names"}`` (LeRobot style),
            without the index columns, which are added.
        fps: frames per second.
        robot_type: free-form robot name stored in ``info.json``.
    """

    def __init__(self, root: str | Path, features: Mapping[str, Mapping[str, Any]], *, fps: int, robot_type: str | None = None) -> None:
        self.root = Path(root)
        if self.root.exists() and any(self.root.iterdir()):
            raise ValueError(f"root: expected an empty or missing folder, found {self.root} with files")
        self.features = {k: {"dtype": v["dtype"], "shape": list(v["shape"]), "names": v.get("names")} for k, v in features.items()}
        self.fps = int(fps)
        self.robot_type = robot_type
        self._episodes: list[_Episode] = []
        self._columns: dict[str, list[NDArray[Any]]] = {k: [] for k in self.features}
        self._tasks: dict[str, int] = {}

    def add_episode(self, frames: Mapping[str, NDArray[Any]], *, task: str, meta: Mapping[str, Any] | None = None) -> int:
        """Append one episode.

        Args:
            frames: feature name -> (T, *shape) array (images: (T, H, W, 3) uint8).
            task: the episode's task string.
            meta: extra per-episode values (scalars or strings), stored as
                ``zerotouch/<key>`` columns of the episodes table.

        Returns:
            The new episode's index.
        """
        missing = set(self.features) - set(frames)
        if missing:
            raise ValueError(f"frames: expected every feature, missing {sorted(missing)}")
        lengths = {len(np.asarray(frames[k])) for k in self.features}
        if len(lengths) != 1:
            raise ValueError(f"frames: expected the same number of frames per feature, found {sorted(lengths)}")
        length = lengths.pop()
        if length == 0:
            raise ValueError("frames: expected at least one frame, found 0")
        for k, ft in self.features.items():
            arr = np.asarray(frames[k])
            shape = tuple(ft["shape"])
            if tuple(arr.shape[1:]) != shape and not (shape == (1,) and arr.ndim == 1):
                raise ValueError(f"frames[{k!r}]: expected (T, {', '.join(map(str, shape))}), found {arr.shape}")
            self._columns[k].append(arr)
        self._tasks.setdefault(task, len(self._tasks))
        ep = _Episode(len(self._episodes), length, task, dict(meta or {}))
        self._episodes.append(ep)
        return ep.index

    def finalize(self, *, splits: Mapping[str, tuple[int, int]] | None = None) -> Path:
        """Write every file and return the dataset root.

        Args:
            splits: split name -> (first episode, end episode) ranges; default one
                ``train`` split over all episodes.

        Returns:
            The dataset root folder.
        """
        pa = _pa()
        import pyarrow.parquet as pq

        if not self._episodes:
            raise ValueError("no episode was added")
        root = self.root
        (root / "meta").mkdir(parents=True, exist_ok=True)
        n_frames = sum(e.length for e in self._episodes)
        n_eps = len(self._episodes)
        all_features = {**self.features, **_INDEX_FEATURES}

        # data/chunk-000/file-000.parquet
        cols: dict[str, Any] = {}
        stats: dict[str, Any] = {}
        for k, ft in self.features.items():
            values = np.concatenate(self._columns[k], axis=0)
            if ft["dtype"] == "image":
                cols[k] = pa.array(
                    [{"bytes": _png(img), "path": None} for img in values],
                    type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
                )
                stats[k] = _stats(values, image=True)
            else:
                values = values.astype(ft["dtype"])
                cols[k] = _column(values, ft["dtype"])
                stats[k] = _stats(values.reshape(values.shape[0], -1) if values.ndim > 2 else values)
                if values.ndim > 2:
                    stats[k] = {s: np.asarray(v).reshape(*ft["shape"]).tolist() if s != "count" else v for s, v in stats[k].items()}
        episode_index = np.concatenate([np.full(e.length, e.index, np.int64) for e in self._episodes])
        frame_index = np.concatenate([np.arange(e.length, dtype=np.int64) for e in self._episodes])
        index = np.arange(n_frames, dtype=np.int64)
        timestamp = (frame_index / self.fps).astype(np.float32)
        task_index = np.concatenate([np.full(e.length, self._tasks[e.task], np.int64) for e in self._episodes])
        for k, v in [("timestamp", timestamp), ("frame_index", frame_index), ("episode_index", episode_index), ("index", index), ("task_index", task_index)]:
            cols[k] = pa.array(v)
            stats[k] = _stats(v)
        hf_meta = {"info": {"features": {k: _hf_feature(ft) for k, ft in all_features.items()}}}
        table = pa.table(cols).replace_schema_metadata({"huggingface": json.dumps(hf_meta)})
        data_file = root / DATA_PATH.format(chunk_index=0, file_index=0)
        data_file.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, data_file)

        # meta/episodes/chunk-000/file-000.parquet
        starts = np.cumsum([0] + [e.length for e in self._episodes])
        ep_cols: dict[str, Any] = {
            "episode_index": pa.array([e.index for e in self._episodes], pa.int64()),
            "tasks": pa.array([[e.task] for e in self._episodes], pa.list_(pa.string())),
            "length": pa.array([e.length for e in self._episodes], pa.int64()),
            "data/chunk_index": pa.array([0] * n_eps, pa.int64()),
            "data/file_index": pa.array([0] * n_eps, pa.int64()),
            "dataset_from_index": pa.array(starts[:-1], pa.int64()),
            "dataset_to_index": pa.array(starts[1:], pa.int64()),
            "meta/episodes/chunk_index": pa.array([0] * n_eps, pa.int64()),
            "meta/episodes/file_index": pa.array([0] * n_eps, pa.int64()),
        }
        meta_keys = sorted({k for e in self._episodes for k in e.meta})
        for k in meta_keys:
            ep_cols[f"zerotouch/{k}"] = pa.array([e.meta.get(k) for e in self._episodes])
        ep_file = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
        ep_file.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(ep_cols), ep_file)

        # meta/tasks.parquet: index = task string, column task_index (pandas layout)
        import pandas as pd

        tasks = pd.DataFrame({"task_index": list(self._tasks.values())}, index=pd.Index(list(self._tasks), name="task"))
        tasks.to_parquet(root / "meta" / "tasks.parquet")

        if splits is None:
            splits = {"train": (0, n_eps)}
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": self.robot_type,
            "total_episodes": n_eps,
            "total_frames": int(n_frames),
            "total_tasks": len(self._tasks),
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": self.fps,
            "splits": {name: f"{a}:{b}" for name, (a, b) in splits.items()},
            "data_path": DATA_PATH,
            "video_path": None,
            "features": all_features,
        }
        (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        (root / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))
        return root


def write_lerobot(
    root: str | Path,
    episodes: Sequence[Mapping[str, NDArray[Any]]],
    features: Mapping[str, Mapping[str, Any]],
    *,
    fps: int,
    tasks: Sequence[str],
    meta: Sequence[Mapping[str, Any]] | None = None,
    splits: Mapping[str, tuple[int, int]] | None = None,
    robot_type: str | None = None,
) -> Path:
    """Write whole episodes as a LeRobotDataset v3.0 folder (see :class:`LeRobotWriter`).

    Args:
        root: output folder.
        episodes: one mapping feature -> (T, *shape) array per episode.
        features: feature specs (``dtype``, ``shape``, ``names``).
        fps: frames per second.
        tasks: one task string per episode.
        meta: optional per-episode metadata.
        splits: split name -> (first, end) episode ranges.
        robot_type: robot name for ``info.json``.

    Returns:
        The dataset root.
    """
    writer = LeRobotWriter(root, features, fps=fps, robot_type=robot_type)
    for i, ep in enumerate(episodes):
        writer.add_episode(ep, task=tasks[i], meta=None if meta is None else meta[i])
    return writer.finalize(splits=splits)


def _to_numpy(col: Any, shape: Sequence[int]) -> NDArray[Any]:
    """Arrow column (scalar, fixed-size list or nested lists) -> (N, *shape) array."""
    import pyarrow as pa

    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if isinstance(arr, pa.ExtensionArray):
        arr = arr.storage
    n = len(arr)
    while pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type) or pa.types.is_large_list(arr.type):
        arr = arr.flatten()
    flat = arr.to_numpy(zero_copy_only=False)
    if tuple(shape) == (1,):
        return flat.reshape(n)
    return flat.reshape(n, *shape)


@dataclass
class GraspDataset:
    """Frames of a grasp dataset as numpy arrays (one row per frame, file order).

    Attributes:
        root: dataset folder.
        fps: frames per second.
        episode_index: (N,) int64 episode ids.
        frame_index: (N,) int64 frame offsets within the episode.
        timestamp: (N,) float32 seconds.
        gripper: (N,) float32 gripper position (first entry of ``observation.state``).
        gravity: (N, 3) float32 gravity direction in the gripper frame.
        wrench: (N, 6) float32 fingertip wrench, ``Fx, Fy, Fz, Mx, My, Mz``.
        deformation: (N, gh, gw, 3) float32 ``(dz, dx, dy)`` or None.
        contact: (N, gh, gw) float32 or None.
        action: (N,) float32 commanded gripper position or None.
        episodes: per-episode table (pandas DataFrame): ``episode_index``, ``length``,
            ``split`` and every ``zerotouch/`` column without the prefix.
        info: the parsed ``meta/info.json``.
    """

    root: Path
    fps: int
    episode_index: NDArray[np.int64]
    frame_index: NDArray[np.int64]
    timestamp: NDArray[np.float32]
    gripper: NDArray[np.float32]
    gravity: NDArray[np.float32]
    wrench: NDArray[np.float32]
    deformation: NDArray[np.float32] | None
    contact: NDArray[np.float32] | None
    action: NDArray[np.float32] | None
    episodes: Any
    info: dict[str, Any]
    _rows: NDArray[np.int64] = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    _image_key: str | None = field(repr=False, default=None)

    @property
    def fz(self) -> NDArray[np.float32]:
        """(N,) normal force ``Fz`` (compression negative), newtons."""
        return self.wrench[:, 2]

    def __len__(self) -> int:
        return int(self.episode_index.shape[0])

    @property
    def has_images(self) -> bool:
        """Whether the dataset stores a wrist image feature."""
        return self._image_key is not None

    def images(self, frames: Sequence[int] | NDArray[np.integer] | None = None) -> NDArray[np.uint8]:
        """Decode wrist images (read lazily from the parquet file).

        Args:
            frames: positions in this dataset (default: all frames).

        Returns:
            (n, H, W, 3) uint8 images.
        """
        import pyarrow.parquet as pq

        if self._image_key is None:
            raise ValueError(f"images: the dataset at {self.root} has no image feature")
        pos = np.arange(len(self)) if frames is None else np.asarray(frames, dtype=np.int64).reshape(-1)
        rows = self._rows[pos]
        table = pq.read_table(self.root / DATA_PATH.format(chunk_index=0, file_index=0), columns=[self._image_key])
        col = table.column(0).combine_chunks()
        data = col.field("bytes")
        return np.stack([_unpng(data[int(r)].as_py()) for r in rows]) if len(rows) else np.zeros((0, 0, 0, 3), np.uint8)

    def select(self, mask: NDArray[np.bool_]) -> GraspDataset:
        """Frames where ``mask`` is true (a new dataset sharing the files).

        Args:
            mask: (N,) bool.

        Returns:
            The subset.
        """
        m = np.asarray(mask, dtype=bool)
        keep_eps = np.unique(self.episode_index[m])
        eps = self.episodes[self.episodes["episode_index"].isin(keep_eps)].reset_index(drop=True)
        pick = lambda a: None if a is None else a[m]  # noqa: E731
        return GraspDataset(
            self.root, self.fps, self.episode_index[m], self.frame_index[m], self.timestamp[m], self.gripper[m],
            self.gravity[m], self.wrench[m], pick(self.deformation), pick(self.contact), pick(self.action),
            eps, self.info, self._rows[m], self._image_key,
        )

    def split(self, name: str) -> GraspDataset:
        """Frames of the episodes in split ``name`` (e.g. ``train``, ``validation``, ``test``)."""
        ids = self.episodes.loc[self.episodes["split"] == name, "episode_index"].to_numpy()
        if ids.size == 0:
            raise ValueError(f"split: expected one of {sorted(set(self.episodes['split']))}, found {name!r}")
        return self.select(np.isin(self.episode_index, ids))

    def episode_values(self, column: str) -> NDArray[Any]:
        """A per-episode column broadcast to frames, e.g. ``success`` -> (N,) bool."""
        lut = dict(zip(self.episodes["episode_index"].to_numpy(), self.episodes[column].to_numpy()))
        return np.array([lut[e] for e in self.episode_index])


def _split_of(info: Mapping[str, Any], n_eps: int) -> NDArray[np.object_]:
    out = np.full(n_eps, "train", dtype=object)
    for name, rng in (info.get("splits") or {}).items():
        a, b = (int(x) for x in str(rng).split(":"))
        out[a:b] = name
    return out


def load_lerobot(
    root: str | Path,
    *,
    split: str | None = None,
    state_key: str = STATE,
    gravity_key: str = GRAVITY,
    wrench_key: str = WRENCH,
    deformation_key: str = DEFORMATION,
    contact_key: str = CONTACT,
    image_key: str | None = WRIST,
    action_key: str | None = ACTION,
) -> GraspDataset:
    """Load a LeRobotDataset v3.0 folder into numpy arrays (no ``lerobot`` needed).

    Works on this package's generated datasets and on a user's recording that has a
    state, a gravity and a wrench feature (tactile and image features are optional).

    Args:
        root: dataset folder (with ``meta/info.json``).
        split: keep only the episodes of this split (``info["splits"]`` or the
            ``zerotouch/split`` episode column); None keeps every frame.
        state_key: feature whose first entry is the gripper position.
        gravity_key: (3,) gravity direction in the gripper frame.
        wrench_key: (6,) wrench ``Fx..Mz``.
        deformation_key: tactile deformation feature (optional).
        contact_key: tactile contact feature (optional).
        image_key: wrist image feature (optional; decoded lazily by ``.images()``).
        action_key: action feature (optional).

    Returns:
        A :class:`GraspDataset`.

    Raises:
        FileNotFoundError: if ``meta/info.json`` is missing.
        ValueError: if the version is not v3.x or a required feature is missing.
    """
    import pandas as pd
    import pyarrow.parquet as pq

    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"root: expected a LeRobotDataset folder with meta/info.json, found {root}")
    info = json.loads(info_path.read_text())
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise ValueError(f"root: expected codebase_version v3.x, found {version!r}")
    features = info["features"]
    for key in (state_key, gravity_key, wrench_key):
        if key not in features:
            raise ValueError(f"root: expected feature {key!r}, found {sorted(features)}")
    data_files = sorted((root / "data").glob("*/*.parquet"))
    numeric = [k for k in (state_key, gravity_key, wrench_key, deformation_key, contact_key, action_key) if k and k in features]
    cols = ["index", "episode_index", "frame_index", "timestamp", *numeric]
    table = pq.concat_tables([pq.read_table(f, columns=cols) for f in data_files]) if len(data_files) > 1 else pq.read_table(data_files[0], columns=cols)

    def get(key: str) -> NDArray[Any]:
        return _to_numpy(table.column(key), features[key]["shape"])

    state = get(state_key).astype(np.float32)
    gripper = state.reshape(len(state), -1)[:, 0]
    episode_index = get("episode_index").astype(np.int64)

    ep_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    episodes = pd.concat([pd.read_parquet(f) for f in ep_files], ignore_index=True)
    episodes = episodes[[c for c in episodes.columns if not c.startswith("stats/")]]
    episodes = episodes.rename(columns={c: c[len("zerotouch/"):] for c in episodes.columns if c.startswith("zerotouch/")})
    if "split" not in episodes.columns:
        order = np.argsort(episodes["episode_index"].to_numpy())
        split_arr = np.empty(len(episodes), dtype=object)
        split_arr[order] = _split_of(info, len(episodes))
        episodes["split"] = split_arr

    ds = GraspDataset(
        root=root,
        fps=int(info["fps"]),
        episode_index=episode_index,
        frame_index=get("frame_index").astype(np.int64),
        timestamp=get("timestamp").astype(np.float32),
        gripper=np.ascontiguousarray(gripper, dtype=np.float32),
        gravity=get(gravity_key).astype(np.float32),
        wrench=get(wrench_key).astype(np.float32),
        deformation=get(deformation_key).astype(np.float32) if deformation_key in features else None,
        contact=get(contact_key).astype(np.float32) if contact_key in features else None,
        action=get(action_key).astype(np.float32).reshape(len(state), -1)[:, 0] if action_key and action_key in features else None,
        episodes=episodes,
        info=info,
        _rows=np.arange(len(state), dtype=np.int64),
        _image_key=image_key if image_key and image_key in features and features[image_key]["dtype"] == "image" else None,
    )
    return ds.split(split) if split is not None else ds
