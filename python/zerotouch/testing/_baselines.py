"""JSON snapshot files of per-episode metric values (baselines for :func:`assert_no_regression`)."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from zerotouch.errors import InvalidInputError
from zerotouch.testing._assertions import _canonical, _column, _unwrap

__all__ = ["BASELINE_FORMAT", "BASELINE_VERSION", "Baseline"]

BASELINE_FORMAT = "zerotouch-baseline"
BASELINE_VERSION = 1
_MAX_EPISODES = 10_000_000


@dataclass(frozen=True)
class Baseline:
    """Per-episode values of some metrics of one evaluation, as stored in a JSON file.

    It stands in for a :class:`~zerotouch.metrics.MetricsResult` as the
    ``baseline`` of :func:`~zerotouch.testing.assert_no_regression` (the paired
    bootstrap needs the per-episode values, so they are stored, not only the means).

    File layout (``version`` 1)::

        {"format": "zerotouch-baseline", "version": 1, "split": "val", "label": "...",
         "metrics": {"Fz": {"value": 0.53, "episode": [3, 7, ...], "values": [0.41, null, ...]}}}

    ``null`` is an episode without a value (NaN).

    Attributes:
        split: split name, or None.
        label: free text (model, dataset).
        metrics: metric name -> ``(episode (E,) int64, values (E,) float64, value)``.
    """

    split: str | None
    label: str = ""
    metrics: dict[str, tuple[np.ndarray, np.ndarray, float]] = field(default_factory=dict)

    def column(self, name: str) -> tuple[np.ndarray, np.ndarray, float]:
        """``(episode, values, value)`` of metric ``name``.

        Raises:
            InvalidInputError: the baseline does not hold that metric.
        """
        canon = _canonical(name)
        if canon not in self.metrics:
            raise InvalidInputError(f"name: the baseline has no {canon!r} metric (it holds {sorted(self.metrics)})")
        return self.metrics[canon]

    @classmethod
    def from_result(
        cls, result: Any, metrics: Sequence[str], *, split: str | None = None, label: str = ""
    ) -> Baseline:
        """Snapshot metrics of a result.

        Args:
            result: a :class:`~zerotouch.metrics.MetricsResult` or :class:`~zerotouch.testing.Evaluation`.
            metrics: metric names to keep.
            split: split name (default: the :class:`Evaluation`'s).
            label: free text.

        Returns:
            The :class:`Baseline`.
        """
        res, split = _unwrap(result, split)
        if not label:
            label = str(getattr(result, "label", "") or "")
        out: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}
        for m in [metrics] if isinstance(metrics, str) else metrics:
            canon = _canonical(m)
            col = _column(res, canon)
            out[canon] = (col.episode.copy(), col.values.copy(), col.value)
        return cls(split, label, out)

    def to_json(self) -> dict[str, Any]:
        """The JSON document (see the class docstring)."""

        def num(x: float) -> float | None:
            return None if math.isnan(x) else float(x)

        return {
            "format": BASELINE_FORMAT,
            "version": BASELINE_VERSION,
            "split": self.split,
            "label": self.label,
            "metrics": {
                name: {"value": num(value), "episode": [int(e) for e in ep], "values": [num(float(v)) for v in vals]}
                for name, (ep, vals, value) in sorted(self.metrics.items())
            },
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the JSON file (parent folders are created; written atomically).

        Returns:
            The path written.
        """
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=1, allow_nan=False) + "\n", encoding="utf-8")
        os.replace(tmp, p)
        return p

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Baseline:
        """Read a baseline file.

        Raises:
            FileNotFoundError: no such file.
            InvalidInputError: not a zerotouch baseline, unknown version or malformed.
        """
        p = Path(path)
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise InvalidInputError(f"path: expected a JSON baseline file, found invalid JSON in {p}: {e}") from None
        return cls.from_json(doc, source=str(p))

    @classmethod
    def from_json(cls, doc: Any, *, source: str = "document") -> Baseline:
        """Parse a baseline JSON document (see :meth:`to_json`)."""
        if not isinstance(doc, dict) or doc.get("format") != BASELINE_FORMAT:
            raise InvalidInputError(f"{source}: expected format {BASELINE_FORMAT!r}, found {type(doc).__name__}")
        if doc.get("version") != BASELINE_VERSION:
            raise InvalidInputError(f"{source}: expected version {BASELINE_VERSION}, found {doc.get('version')!r}")
        split = doc.get("split")
        if split is not None and not isinstance(split, str):
            raise InvalidInputError(f"{source}: expected 'split' a string or null, found {split!r}")
        raw = doc.get("metrics")
        if not isinstance(raw, dict):
            raise InvalidInputError(f"{source}: expected 'metrics' an object, found {type(raw).__name__}")
        metrics: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}
        for name, m in raw.items():
            canon = _canonical(name)
            if not isinstance(m, dict) or not isinstance(m.get("episode"), list) or not isinstance(m.get("values"), list):
                raise InvalidInputError(f"{source}: metric {name!r}: expected 'episode' and 'values' lists")
            ep_list, val_list = m["episode"], m["values"]
            if len(ep_list) != len(val_list) or len(ep_list) > _MAX_EPISODES:
                raise InvalidInputError(
                    f"{source}: metric {name!r}: expected as many values as episodes (at most {_MAX_EPISODES}), "
                    f"found {len(val_list)} values for {len(ep_list)} episodes"
                )
            if not all(isinstance(e, int) and not isinstance(e, bool) for e in ep_list):
                raise InvalidInputError(f"{source}: metric {name!r}: expected integer episode ids")
            ep = np.asarray(ep_list, dtype=np.int64)
            if np.unique(ep).size != ep.size:
                raise InvalidInputError(f"{source}: metric {name!r}: expected unique episode ids")
            try:
                vals = np.array([math.nan if v is None else float(v) for v in val_list], dtype=np.float64)
            except (TypeError, ValueError):
                raise InvalidInputError(f"{source}: metric {name!r}: expected numbers or null as values") from None
            value = m.get("value")
            finite = vals[np.isfinite(vals)]
            val = float(value) if isinstance(value, int | float) else (float(finite.mean()) if finite.size else math.nan)
            order = np.argsort(ep, kind="stable")
            metrics[canon] = (ep[order], vals[order], val)
        return cls(split, str(doc.get("label") or ""), metrics)
