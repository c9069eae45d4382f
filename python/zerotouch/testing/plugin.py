"""The zerotouch pytest plugin (entry point ``pytest11: zerotouch``).

What it adds:

- fixture ``zerotouch_evaluate`` (session scope): ``zerotouch_evaluate(model,
  dataset, split=...)`` runs :func:`zerotouch.testing.evaluate` once per
  ``(model, dataset, split, options)`` in the session and returns the cached
  :class:`~zerotouch.testing.Evaluation` afterwards;
- fixture ``zerotouch_baseline``: ``zerotouch_baseline.check(result, metrics=[...],
  margin=...)`` compares with the JSON snapshot beside the test file
  (``<test dir>/baselines/<test module>/<test name>.json``) through
  :func:`~zerotouch.testing.assert_no_regression`; with
  ``--zerotouch-update-baselines`` it (re)writes the file instead;
- marker ``zerotouch_slow`` for tests that run a model over a dataset
  (deselect with ``-m "not zerotouch_slow"``);
- a terminal summary table of every zerotouch check of the run, with intervals.

It is dormant unless used: loading it imports nothing beyond ``zerotouch``'s own
light modules (numpy and the Rust core; never torch, MuJoCo or pandas), and it
writes nothing unless a zerotouch assertion ran or a baseline was written. It
is active only when its requirement (the ``testing`` extra: pytest >= 8) is
met; ``-p no:zerotouch`` turns it off.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from zerotouch.testing import Evaluation, MetricCheck


def _requirements_met() -> bool:
    """Whether the ``testing`` extra's requirement is installed (pytest >= 8)."""
    m = re.match(r"(\d+)", getattr(pytest, "__version__", ""))
    return m is not None and int(m.group(1)) >= 8


ENABLED: bool = _requirements_met()

_CHECKS_KEY = pytest.StashKey[list["MetricCheck"]]()
_WRITTEN_KEY = pytest.StashKey[list[Path]]()
_UPDATE_OPTION = "--zerotouch-update-baselines"


class EvaluationCache:
    """The ``zerotouch_evaluate`` fixture: a per-session cache of evaluations.

    Call it as ``zerotouch_evaluate(model, dataset, split=..., **options)``
    (arguments of :func:`zerotouch.testing.evaluate`). Models and datasets are
    keyed by identity (strings and paths by value) and kept alive for the
    session.

    Attributes:
        hits: calls answered from the cache.
        misses: calls that ran an evaluation.
    """

    def __init__(self) -> None:
        self._cache: dict[tuple[Any, ...], Evaluation] = {}
        self._alive: list[Any] = []
        self.hits = 0
        self.misses = 0

    def _key(self, obj: Any) -> tuple[str, Any]:
        if isinstance(obj, str | Path | int | float | bool | type(None)):
            return ("value", str(obj))
        self._alive.append(obj)
        return ("id", id(obj))

    def __call__(self, model: Any, dataset: Any, split: str | None = None, **options: Any) -> Evaluation:
        from zerotouch.testing import evaluate

        key = (self._key(model), self._key(dataset), split, tuple(sorted((k, repr(v)) for k, v in options.items())))
        if key in self._cache:
            self.hits += 1
            return self._cache[key]
        self.misses += 1
        ev = evaluate(model, dataset, split, **options)
        self._cache[key] = ev
        return ev

    def __len__(self) -> int:
        return len(self._cache)


class BaselineStore:
    """The ``zerotouch_baseline`` fixture: JSON snapshots beside the test file.

    Attributes:
        directory: folder of this test module's snapshots.
        default_name: file stem used when ``name`` is not given (the test's name).
        update: whether ``--zerotouch-update-baselines`` was given.
    """

    def __init__(self, directory: Path, default_name: str, update: bool, written: list[Path]) -> None:
        self.directory = directory
        self.default_name = default_name
        self.update = update
        self._written = written

    def path(self, name: str | None = None) -> Path:
        """The snapshot file of ``name`` (default: the test's name)."""
        stem = re.sub(r"[^A-Za-z0-9_.=-]+", "_", name or self.default_name).strip("_") or "baseline"
        return self.directory / f"{stem}.json"

    def check(
        self,
        result: Any,
        metrics: Any = ("Fz", "fstar_mae"),
        *,
        name: str | None = None,
        margin: Any = 0.0,
        confidence: float = 0.95,
        mode: str = "confidence",
        **options: Any,
    ) -> list[MetricCheck]:
        """Compare ``result`` with the stored snapshot (or write it when updating).

        Args:
            result: a :class:`~zerotouch.metrics.MetricsResult` or :class:`~zerotouch.testing.Evaluation`.
            metrics: error metrics to compare and store.
            name: snapshot name (default: the test's name).
            margin, confidence, mode, options: as :func:`~zerotouch.testing.assert_no_regression`.

        Returns:
            The checks (empty when the snapshot was written).
        """
        __tracebackhide__ = True
        from zerotouch.testing import Baseline, assert_no_regression
        from zerotouch.testing._assertions import _unwrap

        path = self.path(name)
        if self.update:
            Baseline.from_result(result, metrics).save(path)
            self._written.append(path)
            return []
        if not path.is_file():
            pytest.fail(
                f"zerotouch: no baseline file {path}; run pytest {_UPDATE_OPTION} to write it",
                pytrace=False,
            )
        baseline = Baseline.load(path)
        split = _unwrap(result, None)[1]
        if baseline.split is not None and split is not None and baseline.split != split:
            pytest.fail(
                f"zerotouch: baseline {path} is of split {baseline.split!r}, the result of split {split!r}",
                pytrace=False,
            )
        return assert_no_regression(
            result, baseline, metrics, margin=margin, confidence=confidence, mode=mode, **options
        )


if ENABLED:

    def pytest_addoption(parser: pytest.Parser) -> None:
        group = parser.getgroup("zerotouch", "zerotouch model-quality checks")
        group.addoption(
            _UPDATE_OPTION,
            action="store_true",
            default=False,
            help="rewrite the zerotouch metric baseline files (JSON beside the tests) from this run",
        )

    def pytest_configure(config: pytest.Config) -> None:
        config.addinivalue_line(
            "markers",
            "zerotouch_slow: the test runs a model over a dataset (deselect with -m 'not zerotouch_slow')",
        )
        config.stash[_CHECKS_KEY] = []
        config.stash[_WRITTEN_KEY] = []

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Any:
        import dataclasses

        from zerotouch.testing import _assertions

        sink: list[MetricCheck] = []
        _assertions._SINKS.append(sink)
        try:
            yield
        finally:
            if _assertions._SINKS and _assertions._SINKS[-1] is sink:
                _assertions._SINKS.pop()
            if sink and _CHECKS_KEY in item.config.stash:
                item.config.stash[_CHECKS_KEY].extend(dataclasses.replace(c, nodeid=item.nodeid) for c in sink)

    @pytest.fixture(scope="session")
    def zerotouch_evaluate() -> EvaluationCache:
        """``zerotouch_evaluate(model, dataset, split=...)``: :func:`zerotouch.testing.evaluate`, cached per session."""
        return EvaluationCache()

    @pytest.fixture
    def zerotouch_update_baselines(request: pytest.FixtureRequest) -> bool:
        """Whether ``--zerotouch-update-baselines`` was given."""
        return bool(request.config.getoption(_UPDATE_OPTION))

    @pytest.fixture
    def zerotouch_baseline(request: pytest.FixtureRequest, zerotouch_update_baselines: bool) -> BaselineStore:
        """JSON metric baselines beside the test file (see :class:`BaselineStore`)."""
        path = Path(str(request.node.path))
        directory = path.parent / "baselines" / path.stem
        return BaselineStore(
            directory, request.node.name, zerotouch_update_baselines, request.config.stash[_WRITTEN_KEY]
        )

    def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
        checks = config.stash.get(_CHECKS_KEY, [])
        written = config.stash.get(_WRITTEN_KEY, [])
        if not checks and not written:
            return
        tr = terminalreporter
        if checks:
            tr.write_sep("=", "zerotouch metric checks")
            for line in summary_lines(checks):
                tr.write_line(line)
        for p in written:
            tr.write_line(f"zerotouch: wrote baseline {p}")


def _num(x: float) -> str:
    return "nan" if math.isnan(x) else f"{x:.4g}"


def summary_lines(checks: list[MetricCheck]) -> list[str]:
    """The rows of the summary table (header first)."""
    head = ["result", "split", "metric", "value", "interval", "threshold", "mode", "n", "test"]
    rows = [head]
    for c in checks:
        kind = {"regression": "Δ ", "success_regression": "Δ "}.get(c.kind, "")
        rows.append([
            "pass" if c.passed else "FAIL",
            c.split or "-",
            f"{kind}{c.metric}",
            _num(c.value),
            f"{c.confidence:.0%} {c.interval_text()}",
            c.threshold_text(),
            c.mode,
            str(c.n),
            c.nodeid,
        ])
    widths = [max(len(r[i]) for r in rows) for i in range(len(head) - 1)]
    return ["  ".join(cell.ljust(w) for cell, w in zip(r[:-1], widths, strict=True)) + "  " + r[-1] for r in rows]
