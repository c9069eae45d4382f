"""LeRobotDataset v3.0 on disk: a writer and a reader that need only pyarrow.

The layout is the one ``lerobot`` (>= 0.4, ``CODEBASE_VERSION = "v3.0"``) reads::

    root/
      meta/info.json                               codebase_version, fps, features, ...
      meta/stats.json                              per-feature min/max/mean/std/count/q01..q99
      meta/tasks.parquet                           task string (index) -> task_index
      meta/episodes/chunk-000/file-000.parquet     one row per episode (+ stats/* columns)
      data/chunk-000/file-000.parquet              one row per frame
      videos/<key>/chunk-000/file-000.mp4          video cameras (read only)

Frame columns: ``index``, ``episode_index``, ``frame_index``, ``timestamp``,
``task_index`` and one column per feature of ``info.json``. Feature storage follows the
Hugging Face ``datasets`` types that ``lerobot`` maps features to: shape ``(1,)`` -> a
scalar column, ``(n,)`` -> a fixed-size list, ``(h, w[, c])`` -> nested lists, ``image``
-> a ``{bytes, path}`` struct holding a PNG, ``string`` -> a string column. Episode
rows carry ``episode_index``, ``tasks``, ``length``, ``dataset_from_index``/
``dataset_to_index``, ``data/chunk_index``/``data/file_index``,
``meta/episodes/chunk_index``/``file_index`` and the per-episode statistics
``stats/<feature>/<min|max|mean|std|count|q01|q10|q50|q90|q99>`` that lerobot's own
writer stores and that ``lerobot-edit-dataset`` aggregates into ``stats.json``.

Zerotouch's per-episode metadata (split, success, object, ...) is stored per frame in
the string feature ``zerotouch.episode`` (a JSON object, the same on every frame of an
episode), because lerobot's editing tools rebuild the episodes table and
``info["splits"]`` but copy every frame column. The reader rebuilds the episode table
from it (older datasets: the ``zerotouch/*`` episode columns, then ``info["splits"]``).
See docs/spec-extensions.md ("LeRobot feature conventions").
"""

from __future__ import annotations

import io
import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from zerotouch.errors import InvalidInputError

__all__ = [
    "CODEBASE_VERSION",
    "EPISODE_META",
    "GraspDataset",
    "LeRobotWriter",
    "load_lerobot",
    "tactile_names",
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
EPISODE_META = "zerotouch.episode"
WRENCH_NAMES = ["Fx", "Fy", "Fz", "Mx", "My", "Mz"]
GRAVITY_NAMES = ["gx", "gy", "gz"]
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)

_INDEX_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
_META_FEATURE = {"dtype": "string", "shape": [1], "names": None}


def tactile_names(rows: int, cols: int, channels: Sequence[str] | None) -> list[str]:
    """Names of a flattened tactile map's entries, row-major ``(row, col[, channel])``.

    ``deformation[r, c, k]`` is entry ``(r * cols + c) * 3 + k`` and named
    ``"{channel}_r{r:02d}_c{c:02d}"`` (channels ``dz, dx, dy``); ``contact[r, c]`` is
    entry ``r * cols + c`` and named ``"contact_r{r:02d}_c{c:02d}"``.
    """
    chans = list(channels) if channels else ["contact"]
    return [f"{ch}_r{r:02d}_c{c:02d}" for r in range(rows) for c in range(cols) for ch in chans]


_GRID_NAME = re.compile(r"^(?P<ch>[A-Za-z0-9]+)_r(?P<r>\d+)_c(?P<c>\d+)$")


def _grid_of(names: Any, size: int) -> tuple[int, int, int] | None:
    """(rows, cols, channels) of a flat tactile feature from its names, if they say."""
    if not isinstance(names, list) or len(names) != size or not names:
        return None
    m = [_GRID_NAME.match(str(n)) for n in names]
    if not all(m):
        return None
    rows = 1 + max(int(x.group("r")) for x in m if x)
    cols = 1 + max(int(x.group("c")) for x in m if x)
    chans = len({x.group("ch") for x in m if x})
    return (rows, cols, chans) if rows * cols * chans == size else None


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
    arrow = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_()}[dtype]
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


def _stats(values: NDArray[Any], *, image: bool = False) -> dict[str, NDArray[Any]]:
    """lerobot's statistics of one feature over frames (``get_feature_stats`` layout).

    Vectors: per entry, shape ``(n,)`` (``(1,)`` for scalars); images: per channel of
    the [0, 1]-scaled pixels, shape ``(3, 1, 1)``; ``count`` is ``[frames]``. The
    quantiles ``q01 q10 q50 q90 q99`` are exact (``numpy.quantile``, linear).
    """
    if image:
        x = values.astype(np.float64).reshape(-1, values.shape[-1]) / 255.0
        shape: tuple[int, ...] = (values.shape[-1], 1, 1)
    else:
        x = values.astype(np.float64).reshape(values.shape[0], -1)
        shape = (x.shape[1],)
    out = {
        "min": x.min(axis=0).reshape(shape),
        "max": x.max(axis=0).reshape(shape),
        "mean": x.mean(axis=0).reshape(shape),
        "std": x.std(axis=0).reshape(shape),
        "count": np.array([int(values.shape[0])], dtype=np.int64),
    }
    q = np.quantile(x, QUANTILES, axis=0)
    for level, row in zip(QUANTILES, q):
        out[f"q{int(round(level * 100)):02d}"] = row.reshape(shape)
    return out


@dataclass
class _Episode:
    index: int
    length: int
    task: str
    meta: dict[str, Any]


def _jsonable(meta: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in meta.items():
        if isinstance(v, np.generic):
            v = v.item()
        if not isinstance(v, (str, int, float, bool)) and v is not None:
            raise InvalidInputError(f"meta[{k!r}]: expected a str, int, float, bool or None, found {type(v).__name__}")
        out[str(k)] = v
    return out


class LeRobotWriter:
    """Write frames episode by episode into a LeRobotDataset v3.0 folder.

    Args:
        root: output folder (created; must be empty or absent).
        features: feature name -> ``{"dtype", "shape", "names"}`` (LeRobot style),
            without the index columns and ``zerotouch.episode``, which are added.
            A 1-d feature accepts frames of any shape with that many entries
            (e.g. an (18, 24, 3) tactile map for a (1296,) feature, flattened
            row-major).
        fps: frames per second.
        robot_type: free-form robot name stored in ``info.json``.
    """

    def __init__(self, root: str | Path, features: Mapping[str, Mapping[str, Any]], *, fps: int, robot_type: str | None = None) -> None:
        self.root = Path(root)
        if self.root.exists() and any(self.root.iterdir()):
            raise ValueError(f"root: expected an empty or missing folder, found {self.root} with files")
        if EPISODE_META in features:
            raise InvalidInputError(f"features: {EPISODE_META!r} is added by the writer, found it in features")
        self.features = {k: {"dtype": v["dtype"], "shape": list(v["shape"]), "names": v.get("names")} for k, v in features.items()}
        for k, ft in self.features.items():
            if "/" in k:
                raise InvalidInputError(f"features: expected names without '/', found {k!r}")
            if ft["dtype"] not in ("image", "float32", "float64", "int64", "bool"):
                raise InvalidInputError(f"features[{k!r}]['dtype']: expected image, float32, float64, int64 or bool, found {ft['dtype']!r}")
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
            meta: extra per-episode values (str, int, float, bool), stored as the
                JSON ``zerotouch.episode`` frame feature.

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
        arrays = {}
        for k, ft in self.features.items():
            arr = np.asarray(frames[k])
            shape = tuple(ft["shape"])
            if len(shape) == 1 and ft["dtype"] != "image" and arr.ndim >= 1 and int(np.prod(arr.shape[1:], dtype=np.int64)) == shape[0]:
                arr = arr.reshape(length, shape[0])
            if tuple(arr.shape[1:]) != shape:
                raise ValueError(f"frames[{k!r}]: expected (T, {', '.join(map(str, shape))}), found {arr.shape}")
            arrays[k] = arr
        ep_meta = _jsonable(meta or {})
        for k, arr in arrays.items():
            self._columns[k].append(arr)
        self._tasks.setdefault(task, len(self._tasks))
        ep = _Episode(len(self._episodes), length, task, ep_meta)
        self._episodes.append(ep)
        return ep.index

    def finalize(self, *, splits: Mapping[str, tuple[int, int]] | None = None) -> Path:
        """Write every file and return the dataset root.

        Args:
            splits: split name -> (first episode, end episode) ranges; default one
                ``train`` split over all episodes. Each episode's split is also
                stored in its ``zerotouch.episode`` metadata (key ``split``) unless
                the metadata names one already.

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
        if splits is None:
            splits = {"train": (0, n_eps)}
        for name, (a, b) in splits.items():
            for e in self._episodes[int(a):int(b)]:
                e.meta.setdefault("split", name)
        all_features = {**self.features, EPISODE_META: dict(_META_FEATURE), **_INDEX_FEATURES}
        bounds = np.cumsum([0] + [e.length for e in self._episodes])

        cols: dict[str, Any] = {}
        stats: dict[str, Any] = {}
        ep_stats: list[dict[str, dict[str, NDArray[Any]]]] = [{} for _ in self._episodes]

        def add_stats(k: str, values: NDArray[Any], image: bool = False) -> None:
            stats[k] = _stats(values, image=image)
            for i in range(n_eps):
                ep_stats[i][k] = _stats(values[bounds[i]:bounds[i + 1]], image=image)

        for k, ft in self.features.items():
            values = np.concatenate(self._columns[k], axis=0)
            if ft["dtype"] == "image":
                cols[k] = pa.array(
                    [{"bytes": _png(img), "path": None} for img in values],
                    type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
                )
                add_stats(k, values, image=True)
            else:
                values = values.astype(ft["dtype"])
                cols[k] = _column(values, ft["dtype"])
                add_stats(k, values)
                if values.ndim > 2:  # N-d features: stats keep the feature's shape
                    for st in [stats[k], *(e[k] for e in ep_stats)]:
                        for s in list(st):
                            if s != "count":
                                st[s] = st[s].reshape(*ft["shape"])
        cols[EPISODE_META] = pa.array(
            [json.dumps(e.meta, sort_keys=True) for e in self._episodes for _ in range(e.length)], pa.string()
        )
        episode_index = np.concatenate([np.full(e.length, e.index, np.int64) for e in self._episodes])
        frame_index = np.concatenate([np.arange(e.length, dtype=np.int64) for e in self._episodes])
        index = np.arange(n_frames, dtype=np.int64)
        timestamp = (frame_index / self.fps).astype(np.float32)
        task_index = np.concatenate([np.full(e.length, self._tasks[e.task], np.int64) for e in self._episodes])
        for k, v in [("timestamp", timestamp), ("frame_index", frame_index), ("episode_index", episode_index), ("index", index), ("task_index", task_index)]:
            cols[k] = pa.array(v)
            add_stats(k, v)
        hf_meta = {"info": {"features": {k: _hf_feature(ft) for k, ft in all_features.items()}}}
        table = pa.table(cols).replace_schema_metadata({"huggingface": json.dumps(hf_meta)})
        data_file = root / DATA_PATH.format(chunk_index=0, file_index=0)
        data_file.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, data_file)

        # meta/episodes/chunk-000/file-000.parquet (lerobot's columns, stats/* included)
        ep_cols: dict[str, Any] = {
            "episode_index": pa.array([e.index for e in self._episodes], pa.int64()),
            "tasks": pa.array([[e.task] for e in self._episodes], pa.list_(pa.string())),
            "length": pa.array([e.length for e in self._episodes], pa.int64()),
            "data/chunk_index": pa.array([0] * n_eps, pa.int64()),
            "data/file_index": pa.array([0] * n_eps, pa.int64()),
            "dataset_from_index": pa.array(bounds[:-1], pa.int64()),
            "dataset_to_index": pa.array(bounds[1:], pa.int64()),
        }
        for k in stats:
            for s in stats[k]:
                ep_cols[f"stats/{k}/{s}"] = pa.array([e[k][s].tolist() for e in ep_stats])
        ep_cols["meta/episodes/chunk_index"] = pa.array([0] * n_eps, pa.int64())
        ep_cols["meta/episodes/file_index"] = pa.array([0] * n_eps, pa.int64())
        ep_file = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
        ep_file.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(ep_cols), ep_file)

        # meta/tasks.parquet: index = task string, column task_index (pandas layout)
        import pandas as pd

        tasks = pd.DataFrame({"task_index": list(self._tasks.values())}, index=pd.Index(list(self._tasks), name="task"))
        tasks.to_parquet(root / "meta" / "tasks.parquet")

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
        serial = {k: {s: v.tolist() for s, v in st.items()} for k, st in stats.items()}
        (root / "meta" / "stats.json").write_text(json.dumps(serial, indent=4))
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
    if flat.size != n * int(np.prod(shape, dtype=np.int64)):
        raise InvalidInputError(f"expected {n} frames of shape {list(shape)}, found {flat.size} values")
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
        gripper: (N,) float32 gripper position (entry ``gripper_index`` of the state).
        gravity: (N, 3) float32 gravity direction in the gripper frame.
        wrench: (N, 6) float32 fingertip wrench, ``Fx, Fy, Fz, Mx, My, Mz``.
        deformation: (N, gh, gw, 3) float32 ``(dz, dx, dy)`` or None.
        contact: (N, gh, gw) float32 or None.
        action: (N,) float32 commanded gripper position (entry ``action_gripper_index``
            of the action) or None.
        episodes: per-episode table (pandas DataFrame): ``episode_index``, ``length``,
            ``split``, ``task`` and every zerotouch metadata key.
        info: the parsed ``meta/info.json``.
        state: (N, S) float32, the whole state vector.
        actions: (N, A) float32, the whole action vector, or None.
        index: (N,) int64 global frame ``index`` (frames are in this order).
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
    state: NDArray[np.float32] | None = None
    actions: NDArray[np.float32] | None = None
    _files: tuple[Path, ...] = field(repr=False, default=())
    _file_of: NDArray[np.int64] = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    index: NDArray[np.int64] | None = None

    @property
    def fz(self) -> NDArray[np.float32]:
        """(N,) normal force ``Fz`` (compression negative), newtons."""
        return self.wrench[:, 2]

    def __len__(self) -> int:
        return int(self.episode_index.shape[0])

    @property
    def has_images(self) -> bool:
        """Whether the dataset stores a wrist image (or video) feature."""
        return self._image_key is not None

    @property
    def image_key(self) -> str | None:
        """The camera feature read by :meth:`images`."""
        return self._image_key

    def images(self, frames: Sequence[int] | NDArray[np.integer] | None = None) -> NDArray[np.uint8]:
        """Decode wrist images: PNG frames from the parquet files, or video frames
        (``dtype: video``) with pyav.

        Args:
            frames: positions in this dataset (default: all frames).

        Returns:
            (n, H, W, 3) uint8 images.
        """
        if self._image_key is None:
            raise ValueError(f"images: the dataset at {self.root} has no image feature")
        pos = np.arange(len(self)) if frames is None else np.asarray(frames, dtype=np.int64).reshape(-1)
        if pos.size and (pos.min() < 0 or pos.max() >= len(self)):
            raise InvalidInputError(f"frames: expected positions in [0, {len(self)}), found {int(pos.min())}..{int(pos.max())}")
        ft = self.info["features"][self._image_key]
        if len(pos) == 0:
            h, w = (int(x) for x in ft["shape"][:2])
            return np.zeros((0, h, w, 3), np.uint8)
        if ft["dtype"] == "video":
            return self._video_images(pos)
        import pyarrow.parquet as pq

        out: list[NDArray[np.uint8] | None] = [None] * len(pos)
        files = self._file_of[pos]
        for f in np.unique(files):
            sel = np.flatnonzero(files == f)
            col = pq.read_table(self._files[int(f)], columns=[self._image_key]).column(0).combine_chunks()
            data = col.field("bytes")
            for j in sel:
                out[j] = _unpng(data[int(self._rows[pos[j]])].as_py())
        return np.stack(out)  # type: ignore[arg-type]

    def _video_images(self, pos: NDArray[np.int64]) -> NDArray[np.uint8]:
        key = self._image_key
        assert key is not None
        eps = self.episodes.set_index("episode_index")
        need = [f"videos/{key}/chunk_index", f"videos/{key}/file_index", f"videos/{key}/from_timestamp"]
        missing = [c for c in need if c not in eps.columns]
        if missing:
            raise InvalidInputError(f"{self.root / 'meta' / 'episodes'}: expected columns {need} for the video {key!r}, missing {missing}")
        path_tpl = self.info.get("video_path") or VIDEO_PATH
        want: dict[Path, list[tuple[int, float]]] = {}
        for j, p in enumerate(pos):
            ep = eps.loc[int(self.episode_index[p])]
            path = self.root / path_tpl.format(video_key=key, chunk_index=int(ep[need[0]]), file_index=int(ep[need[1]]))
            want.setdefault(path, []).append((j, float(ep[need[2]]) + float(self.timestamp[p])))
        out: list[NDArray[np.uint8] | None] = [None] * len(pos)
        tol = 0.5 / self.fps
        for path, items in want.items():
            times, frames = _decode_video(path)
            for j, t in items:
                k = int(np.argmin(np.abs(times - t)))
                if abs(times[k] - t) > tol:
                    raise InvalidInputError(f"{path}: expected a frame at {t:.4f} s, nearest is {times[k]:.4f} s")
                out[j] = frames[k]
        return np.stack(out)  # type: ignore[arg-type]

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
            eps, self.info, self._rows[m], self._image_key, pick(self.state), pick(self.actions),
            self._files, self._file_of[m], pick(self.index),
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

    def fstar_success(self) -> NDArray[np.bool_] | None:
        """The per-frame ``success`` flags that F* labelling reads (``extract_fstar(success=)``).

        ``success`` where the dataset has that column, and-ed with
        ``demonstration`` where it has that one: a generator's *firm* episodes
        (:func:`zerotouch.datasets.generator.record_firm_episode`) close harder than
        the configuration needs, so their settled force is not an F* label.
        ``None`` when the dataset has neither column (every episode counts).
        """
        flags = [self.episode_values(c).astype(bool) for c in ("success", "demonstration") if c in self.episodes.columns]
        if not flags:
            return None
        return np.logical_and.reduce(flags) if len(flags) > 1 else flags[0]


_VIDEO_CACHE: dict[tuple[str, float], tuple[NDArray[np.float64], NDArray[np.uint8]]] = {}


def _decode_video(path: Path) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
    """All frames of a video file with pyav: (times in s, (F, H, W, 3) uint8 RGB)."""
    if not path.is_file():
        raise FileNotFoundError(f"video: expected {path}, found no file")
    key = (str(path), path.stat().st_mtime)
    if key in _VIDEO_CACHE:
        return _VIDEO_CACHE[key]
    try:
        import av
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise ImportError("video cameras need pyav: pip install av (its wheel bundles FFmpeg)") from exc
    times: list[float] = []
    frames: list[NDArray[np.uint8]] = []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        for frame in container.decode(stream):
            if frame.pts is not None and frame.time_base is not None:
                times.append(float(frame.pts * frame.time_base))
            else:
                times.append(float(frame.time or 0.0))
            frames.append(np.asarray(frame.to_ndarray(format="rgb24"), dtype=np.uint8))
    stacked: NDArray[np.uint8] = np.stack(frames) if frames else np.zeros((0, 0, 0, 3), np.uint8)
    result = (np.asarray(times, dtype=np.float64), stacked)
    _VIDEO_CACHE.clear()  # keep one decoded file
    _VIDEO_CACHE[key] = result
    return result


def _split_of(info: Mapping[str, Any], n_eps: int, where: Path) -> NDArray[np.object_]:
    out = np.full(n_eps, "train", dtype=object)
    splits = info.get("splits") or {}
    if not isinstance(splits, Mapping):
        raise InvalidInputError(f"{where}: key 'splits': expected an object of 'start:end' ranges, found {type(splits).__name__}")
    for name, rng in splits.items():
        try:
            a, b = (int(x) for x in str(rng).split(":"))
        except ValueError:
            raise InvalidInputError(f"{where}: key 'splits.{name}': expected 'start:end', found {rng!r}") from None
        out[a:b] = name
    return out


def _read_info(root: Path) -> tuple[dict[str, Any], Path]:
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise FileNotFoundError(f"root: expected a LeRobotDataset folder with meta/info.json, found {root}")
    try:
        info = json.loads(info_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"{info_path}: expected valid JSON, found a parse error ({exc})") from None
    if not isinstance(info, dict):
        raise InvalidInputError(f"{info_path}: expected a JSON object, found {type(info).__name__}")
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise InvalidInputError(f"{info_path}: key 'codebase_version': expected v3.x, found {version!r}")
    features = info.get("features")
    if not isinstance(features, dict):
        raise InvalidInputError(f"{info_path}: key 'features': expected an object, found {type(features).__name__}")
    for k, ft in features.items():
        if not isinstance(ft, dict) or "dtype" not in ft or not isinstance(ft.get("shape"), (list, tuple)):
            raise InvalidInputError(f"{info_path}: key 'features.{k}': expected an object with 'dtype' and a 'shape' list, found {ft!r}")
        if not all(isinstance(d, int) and d > 0 for d in ft["shape"]):
            raise InvalidInputError(f"{info_path}: key 'features.{k}.shape': expected positive integers, found {ft['shape']!r}")
    fps = info.get("fps")
    if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not fps > 0:
        raise InvalidInputError(f"{info_path}: key 'fps': expected a positive number, found {fps!r}")
    for k in ("index", "episode_index", "frame_index", "timestamp"):
        if k not in features:
            raise InvalidInputError(f"{info_path}: key 'features.{k}': expected the index feature, found none")
    return info, info_path


def _names(ft: Mapping[str, Any]) -> list[str] | None:
    names = ft.get("names")
    if isinstance(names, dict):  # lerobot v2 style {"motors": [...]}
        vals = list(names.values())
        names = vals[0] if len(vals) == 1 else None
    return [str(n) for n in names] if isinstance(names, list) else None


def _find_in_state(features: Mapping[str, Any], state_key: str, wanted: Sequence[str]) -> list[int] | None:
    """Positions of ``wanted`` names inside the state vector's names, if all there."""
    names = _names(features.get(state_key, {}))
    if names is None or not all(w in names for w in wanted):
        return None
    return [names.index(w) for w in wanted]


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
    gripper_index: int = 0,
    action_gripper_index: int = -1,
) -> GraspDataset:
    """Load any LeRobotDataset v3.0 folder into numpy arrays (no ``lerobot`` needed).

    Works on this package's datasets and on a recording lerobot wrote (several chunks
    and files, image or video cameras) that has a state, a gravity and a wrench --
    as their own features, or as named entries of the state vector (names
    ``Fx..Mz`` and ``gx gy gz``). Tactile and camera features are optional.

    Args:
        root: dataset folder (with ``meta/info.json``).
        split: keep only the episodes of this split (``zerotouch.episode`` metadata,
            the ``zerotouch/split`` episode column, then ``info["splits"]``); None
            keeps every frame.
        state_key: the state vector feature; ``gripper_index`` picks the gripper.
        gravity_key: (3,) gravity direction in the gripper frame.
        wrench_key: (6,) wrench ``Fx..Mz``.
        deformation_key: tactile deformation feature (optional; (gh, gw, 3) or flat
            with :func:`tactile_names` names).
        contact_key: tactile contact feature (optional).
        image_key: wrist camera (``image`` or ``video``; decoded lazily by
            ``.images()``); None: no camera.
        action_key: action feature (optional; kept whole in ``.actions``).
        gripper_index: position of the gripper in the state vector.
        action_gripper_index: position of the gripper command in the action vector.

    Returns:
        A :class:`GraspDataset`.

    Raises:
        FileNotFoundError: if ``meta/info.json`` is missing.
        InvalidInputError: malformed metadata (naming the file and the key), a
            missing feature or a feature of the wrong shape.
    """
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    info, info_path = _read_info(root)
    features = info["features"]

    def need(key: str, shape: tuple[int, ...] | None = None) -> None:
        if key not in features:
            raise InvalidInputError(f"{info_path}: key 'features.{key}': expected the feature, found only {sorted(features)}")
        if shape is not None and tuple(features[key]["shape"]) != shape:
            raise InvalidInputError(f"{info_path}: key 'features.{key}.shape': expected {list(shape)}, found {list(features[key]['shape'])}")

    need(state_key)
    if len(features[state_key]["shape"]) != 1:
        raise InvalidInputError(f"{info_path}: key 'features.{state_key}.shape': expected a vector, found {features[state_key]['shape']}")
    n_state = int(features[state_key]["shape"][0])
    if not -n_state <= gripper_index < n_state:
        raise InvalidInputError(f"gripper_index: expected in [{-n_state}, {n_state}), found {gripper_index}")
    wrench_in_state = _find_in_state(features, state_key, WRENCH_NAMES) if wrench_key not in features else None
    gravity_in_state = _find_in_state(features, state_key, GRAVITY_NAMES) if gravity_key not in features else None
    if wrench_in_state is None:
        need(wrench_key, (6,))
    if gravity_in_state is None:
        need(gravity_key, (3,))

    data_tpl = str(info.get("data_path") or DATA_PATH)
    data_files = sorted((root / "data").glob("**/*.parquet"))
    if not data_files:
        raise InvalidInputError(f"{root / 'data'}: expected parquet data files ({data_tpl}), found none")
    numeric = [k for k in (state_key, gravity_key, wrench_key, deformation_key, contact_key, action_key) if k and k in features]
    cols = ["index", "episode_index", "frame_index", "timestamp", *numeric]
    with_meta = EPISODE_META in features
    if with_meta:
        cols.append(EPISODE_META)
    tables, file_of, rows = [], [], []
    for i, f in enumerate(data_files):
        try:
            t = pq.read_table(f, columns=cols)
        except (pa.ArrowInvalid, KeyError) as exc:
            raise InvalidInputError(f"{f}: expected the columns {cols}, found an error ({exc})") from None
        tables.append(t)
        file_of.append(np.full(t.num_rows, i, np.int64))
        rows.append(np.arange(t.num_rows, dtype=np.int64))
    table = pa.concat_tables(tables) if len(tables) > 1 else tables[0]
    file_arr, row_arr = np.concatenate(file_of), np.concatenate(rows)
    order = np.argsort(_to_numpy(table.column("index"), [1]).astype(np.int64), kind="stable")

    def get(key: str) -> NDArray[Any]:
        try:
            return _to_numpy(table.column(key), features[key]["shape"])[order]
        except InvalidInputError as exc:
            raise InvalidInputError(f"{data_files[0].parent}: column {key!r}: {exc}") from None

    state = get(state_key).astype(np.float32).reshape(len(order), -1)
    episode_index = get("episode_index").astype(np.int64)
    wrench = state[:, wrench_in_state] if wrench_in_state is not None else get(wrench_key).astype(np.float32)
    gravity = state[:, gravity_in_state] if gravity_in_state is not None else get(gravity_key).astype(np.float32)

    def tactile(key: str, channels: int) -> NDArray[np.float32] | None:
        if not key or key not in features:
            return None
        arr = get(key).astype(np.float32)
        shape = tuple(features[key]["shape"])
        if len(shape) == 1:
            grid = _grid_of(_names(features[key]), shape[0])
            if grid is None or grid[2] != max(channels, 1):
                raise InvalidInputError(f"{info_path}: key 'features.{key}.names': expected the flat tactile names (rows, cols, {channels or 1} channels), found {str(features[key].get('names'))[:80]}")
            return arr.reshape(len(arr), grid[0], grid[1], channels) if channels else arr.reshape(len(arr), grid[0], grid[1])
        expected = 3 if channels else 2
        if len(shape) != expected or (channels and shape[-1] != channels):
            raise InvalidInputError(f"{info_path}: key 'features.{key}.shape': expected {'(gh, gw, 3)' if channels else '(gh, gw)'}, found {list(shape)}")
        return arr

    deformation = tactile(deformation_key, 3)
    contact = tactile(contact_key, 0)

    actions = None
    action = None
    if action_key and action_key in features:
        actions = get(action_key).astype(np.float32).reshape(len(order), -1)
        if not -actions.shape[1] <= action_gripper_index < actions.shape[1]:
            raise InvalidInputError(f"action_gripper_index: expected in [{-actions.shape[1]}, {actions.shape[1]}), found {action_gripper_index}")
        action = np.ascontiguousarray(actions[:, action_gripper_index])

    # the episodes table
    ep_dir = root / "meta" / "episodes"
    ep_files = sorted(ep_dir.glob("**/*.parquet"))
    if not ep_files:
        raise InvalidInputError(f"{ep_dir}: expected the episodes parquet files (meta/episodes/chunk-*/file-*.parquet), found none")
    episodes = pd.concat([pd.read_parquet(f) for f in ep_files], ignore_index=True)
    for k in ("episode_index", "length"):
        if k not in episodes.columns:
            raise InvalidInputError(f"{ep_files[0]}: key {k!r}: expected the episodes column, found only {sorted(episodes.columns)[:12]}")
    episodes = episodes[[c for c in episodes.columns if not c.startswith("stats/")]]
    episodes = episodes.rename(columns={c: c[len("zerotouch/"):] for c in episodes.columns if c.startswith("zerotouch/")})
    episodes = episodes.sort_values("episode_index", kind="stable").reset_index(drop=True)
    if "tasks" in episodes.columns:
        episodes["task"] = [str(list(t)[0]) if t is not None and len(t) else "" for t in episodes["tasks"]]
    if with_meta:
        meta_col = table.column(EPISODE_META).to_pylist()
        first: dict[int, dict[str, Any]] = {}
        ep_sorted = episode_index
        meta_sorted = [meta_col[int(r)] for r in order]
        starts = np.flatnonzero(np.r_[True, ep_sorted[1:] != ep_sorted[:-1]])
        for s_ in starts:
            e = int(ep_sorted[s_])
            if e not in first:
                try:
                    val = json.loads(meta_sorted[s_] or "{}")
                except json.JSONDecodeError:
                    raise InvalidInputError(f"{root / 'data'}: column {EPISODE_META!r} of episode {e}: expected a JSON object, found {meta_sorted[s_]!r:.60}") from None
                if not isinstance(val, dict):
                    raise InvalidInputError(f"{root / 'data'}: column {EPISODE_META!r} of episode {e}: expected a JSON object, found {type(val).__name__}")
                first[e] = val
        keys = sorted({k for v in first.values() for k in v})
        for k in keys:
            episodes[k] = [first.get(int(e), {}).get(k) for e in episodes["episode_index"]]
    if "split" not in episodes.columns or episodes["split"].isna().any():
        fallback = _split_of(info, len(episodes), info_path)
        if "split" in episodes.columns:
            episodes["split"] = [s if isinstance(s, str) else f for s, f in zip(episodes["split"], fallback)]
        else:
            episodes["split"] = fallback

    image = None
    if image_key and image_key in features:
        ft = features[image_key]
        if ft["dtype"] in ("image", "video"):
            if len(ft["shape"]) != 3:
                raise InvalidInputError(f"{info_path}: key 'features.{image_key}.shape': expected (H, W, 3), found {ft['shape']}")
            image = image_key

    ds = GraspDataset(
        root=root,
        fps=int(info["fps"]),
        episode_index=episode_index,
        frame_index=get("frame_index").astype(np.int64),
        timestamp=get("timestamp").astype(np.float32),
        gripper=np.ascontiguousarray(state[:, gripper_index], dtype=np.float32),
        gravity=np.ascontiguousarray(gravity, dtype=np.float32),
        wrench=np.ascontiguousarray(wrench, dtype=np.float32),
        deformation=deformation,
        contact=contact,
        action=action,
        episodes=episodes,
        info=info,
        _rows=row_arr[order],
        _image_key=image,
        state=state,
        actions=actions,
        _files=tuple(data_files),
        _file_of=file_arr[order],
        index=get("index").astype(np.int64),
    )
    return ds.split(split) if split is not None else ds
