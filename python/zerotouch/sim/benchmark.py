"""The closed-loop grasp benchmark: conditions x methods x seeded trials.

:func:`run_grasp_benchmark` runs every method on the same seeded trials of every
condition (paired design), computes the reference F* of each trial's
configuration where a method needs it (cached per configuration within the run),
and returns a :class:`BenchmarkResult` with a paper-style success table (Wilson
95 % intervals from :func:`zerotouch.metrics.wilson_interval`) and per-trial logs.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing as mp
import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from zerotouch.sim.methods import METHOD_LABELS, METHOD_NAMES, Estimator, make_method
from zerotouch.sim.protocol import (
    CONDITIONS,
    PAPER_CONDITIONS,
    SEEN_CONDITIONS,
    ProtocolSpec,
    TrialConfig,
    TrialResult,
    make_trial,
    run_trial,
)
from zerotouch.sim.reference import Reference, ReferenceSpec, find_reference

DEFAULT_METHODS = ("binary", "fixed_force", "oracle", "estimated")
"""The four methods of a default run (``estimator`` joins when one is given)."""

_NEEDS_REFERENCE = frozenset({"oracle", "estimated", "estimator"})


@dataclass
class BenchmarkResult:
    """Trials and tables of one benchmark run.

    Attributes:
        conditions: condition keys, in table order.
        methods: method keys, in table order.
        trials: every :class:`TrialResult` (traces kept only with ``record``).
        references: reference F* per ``(condition, index)``, N (NaN: none found).
        fixed_force: the target used by ``fixed_force``, N.
        seed: benchmark seed.
        n_trials: trials per condition.
        wall_time: seconds for the whole run.
        confidence: interval confidence.
    """

    conditions: list[str]
    methods: list[str]
    trials: list[TrialResult]
    references: dict[tuple[str, int], float]
    fixed_force: float
    seed: int
    n_trials: int
    wall_time: float
    confidence: float = 0.95

    def counts(self) -> dict[tuple[str, str], tuple[int, int]]:
        """``(method, condition) -> (successes, trials)``."""
        out: dict[tuple[str, str], tuple[int, int]] = {}
        for m in self.methods:
            for c in self.conditions:
                rs = [t for t in self.trials if t.method == m and t.condition == c]
                out[(m, c)] = (sum(t.success for t in rs), len(rs))
        return out

    def table(self) -> list[dict[str, Any]]:
        """One row per ``(method, condition)``: ``k``, ``n``, ``rate``, ``low``,
        ``high`` (Wilson interval) and outcome counts."""
        from zerotouch.metrics import wilson_interval

        rows = []
        for (m, c), (k, n) in self.counts().items():
            lo, hi = wilson_interval(k, n, confidence=self.confidence) if n else (math.nan, math.nan)
            rs = [t for t in self.trials if t.method == m and t.condition == c]
            row: dict[str, Any] = {
                "method": m,
                "condition": c,
                "k": k,
                "n": n,
                "rate": k / n if n else math.nan,
                "low": float(lo),
                "high": float(hi),
            }
            for outcome in ("damaged", "dropped", "slipped", "not_lifted"):
                row[outcome] = sum(t.outcome == outcome for t in rs)
            rows.append(row)
        return rows

    def table_markdown(self, *, outcomes: bool = False) -> str:
        """The success table as Markdown, like the paper's Table III.

        Each cell is ``k/n (p%) [lo, hi]`` with the Wilson interval in percent.

        Args:
            outcomes: add a second table with the failure modes per cell.

        Returns:
            Markdown text.
        """
        from zerotouch.sim.protocol import CONDITIONS as conds

        rows = {(r["method"], r["condition"]): r for r in self.table()}
        head = "| Method | " + " | ".join(conds[c].label if c in conds else c for c in self.conditions) + " |"
        lines = [head, "|---|" + "---|" * len(self.conditions)]
        for m in self.methods:
            label = METHOD_LABELS.get(m, m)
            if m == "fixed_force":
                label = f"{label} ({self.fixed_force:.1f} N)"
            cells = []
            for c in self.conditions:
                r = rows[(m, c)]
                cells.append(
                    f"{r['k']}/{r['n']} ({100.0 * r['rate']:.0f}%) "
                    f"[{100.0 * r['low']:.0f}, {100.0 * r['high']:.0f}]"
                )
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        if outcomes:
            lines += ["", "Failures (damaged / dropped / slipped / not lifted):", ""]
            lines += [head, "|---|" + "---|" * len(self.conditions)]
            for m in self.methods:
                cells = [
                    "{damaged} / {dropped} / {slipped} / {not_lifted}".format(**rows[(m, c)])
                    for c in self.conditions
                ]
                lines.append(f"| {METHOD_LABELS.get(m, m)} | " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"

    def to_dataframe(self) -> Any:
        """The per-trial summaries as a ``pandas.DataFrame`` (needs pandas)."""
        import pandas as pd

        return pd.DataFrame([t.summary() for t in self.trials])

    def save(self, out: str | os.PathLike[str]) -> Path:
        """Write ``table.md``, ``trials.json`` and (when traces were recorded)
        ``traces.npz`` into the directory ``out``.

        Args:
            out: output directory (created if needed).

        Returns:
            The directory path.
        """
        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        (d / "table.md").write_text(self.table_markdown(outcomes=True))
        meta = {
            "seed": self.seed,
            "n_trials": self.n_trials,
            "conditions": self.conditions,
            "methods": self.methods,
            "fixed_force": self.fixed_force,
            "wall_time": self.wall_time,
            "table": self.table(),
            "references": [
                {"condition": c, "index": i, "fstar": _json_float(f)}
                for (c, i), f in sorted(self.references.items())
            ],
            "trials": [{k: _json_float(v) for k, v in t.summary().items()} for t in self.trials],
        }
        (d / "trials.json").write_text(json.dumps(meta, indent=1))
        traces = {
            f"{t.condition}/{t.method}/{t.index}/{k}": v
            for t in self.trials
            if t.trace is not None
            for k, v in t.trace.items()
        }
        if traces:
            np.savez_compressed(d / "traces.npz", **traces)  # type: ignore[arg-type]
        return d


def _json_float(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


TRIALS_LOG = "trials.jsonl"
"""Name of the per-trial log written into ``out`` as the trials finish."""


def check_output_dir(out: str | os.PathLike[str]) -> Path:
    """Create ``out`` if needed and make sure files can be written into it.

    Called before any trial runs, so that a bad folder fails in a second rather
    than after the whole benchmark.

    Args:
        out: output directory.

    Returns:
        The directory path.

    Raises:
        InvalidInputError: ``out`` cannot be created or written to (the message
            names the folder and the reason).
    """
    from zerotouch.errors import InvalidInputError

    d = Path(out)
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise InvalidInputError(
            f"out: expected a writable directory, found {str(d)!r} ({e.strerror or type(e).__name__})"
        ) from e
    return d


class TrialLog:
    """Appends one JSON line per finished trial to ``out/trials.jsonl``.

    Results survive an interrupted or failing run; :meth:`BenchmarkResult.save`
    writes the complete ``trials.json`` and ``table.md`` at the end.

    Args:
        out: output directory (checked with :func:`check_output_dir`; an
            existing ``trials.jsonl`` is replaced).
    """

    def __init__(self, out: str | os.PathLike[str]) -> None:
        self.path = check_output_dir(out) / TRIALS_LOG
        self.path.write_text("")

    def append(self, trials: Iterable[TrialResult]) -> None:
        """Append the summaries of ``trials`` (flushed at once)."""
        with self.path.open("a") as f:
            for t in trials:
                f.write(json.dumps({k: _json_float(v) for k, v in t.summary().items()}) + "\n")


@dataclass(frozen=True)
class _Job:
    trial: TrialConfig
    methods: tuple[str, ...]
    fixed_force: float
    estimator: Estimator | None
    spec: ProtocolSpec
    search: ReferenceSpec
    record: bool
    seed: int
    model: str | None = None
    fstar_scale: float | None = None


@dataclass
class _JobResult:
    trials: list[TrialResult] = field(default_factory=list)
    reference: float = math.nan


def _run_job(job: _Job) -> _JobResult:
    out = _JobResult()
    if _NEEDS_REFERENCE & set(job.methods):
        out.reference = find_reference(job.trial, spec=job.spec, search=job.search).fstar
    for name in job.methods:
        method = make_method(
            name,
            fixed_force=job.fixed_force,
            estimator=job.estimator,
            seed=job.seed,
            step=job.search.step,
            model=job.model,
            fstar_scale=job.fstar_scale,
        )
        out.trials.append(
            run_trial(job.trial, method, spec=job.spec, fstar_ref=out.reference, record=job.record)
        )
    return out


def calibrate_fixed_force(
    *,
    spec: ProtocolSpec | None = None,
    search: ReferenceSpec | None = None,
    conditions: Iterable[str] = SEEN_CONDITIONS,
) -> tuple[float, dict[str, Reference]]:
    """The one force a practitioner would fix after trying the seen objects.

    Runs the reference search on the nominal (unperturbed, centred) configuration
    of each seen condition and returns the strongest (most negative) F* found.

    Args:
        spec: protocol parameters.
        search: reference-search parameters.
        conditions: the seen conditions to calibrate on.

    Returns:
        ``(force, references)``; ``force`` is NaN when no reference was found.
    """
    refs = {}
    for name in conditions:
        cond = replace(
            CONDITIONS[name],
            offset_range=(0.0, 0.0),
            position_jitter=0.0,
            yaw_range=0.0,
            tilt_range=0.0,
            object_variation=0.0,
        )
        refs[name] = find_reference(make_trial(cond, 0), spec=spec, search=search)
    forces = [r.fstar for r in refs.values() if math.isfinite(r.fstar)]
    return (min(forces) if forces else math.nan), refs


def run_grasp_benchmark(
    *,
    conditions: Sequence[str] = PAPER_CONDITIONS,
    methods: Sequence[str] | None = None,
    trials: int = 20,
    seed: int = 0,
    estimator: Estimator | None = None,
    fixed_force: float | None = None,
    workers: int | None = None,
    record: bool = False,
    progress: bool = True,
    out: str | os.PathLike[str] | None = None,
    spec: ProtocolSpec | None = None,
    search: ReferenceSpec | None = None,
    model: str | os.PathLike[str] | None = None,
    fstar_scale: float | None = None,
) -> BenchmarkResult:
    """Run the closed-loop grasp benchmark.

    Args:
        conditions: condition keys (:data:`zerotouch.sim.protocol.CONDITIONS`);
            default the paper's three.
        methods: method keys (:data:`zerotouch.sim.methods.METHOD_NAMES`); default
            :data:`DEFAULT_METHODS`, plus ``"estimator"`` when ``estimator`` is given.
        trials: trials per condition.
        seed: benchmark seed (trial configurations and estimate noise).
        estimator: ``estimator(obs) -> (fz_hat, fstar_hat)`` for the ``estimator``
            method (see :mod:`zerotouch.sim.methods` for the obs dict). With an
            estimator the run is single-process.
        fixed_force: target of ``fixed_force``, N; ``None`` calibrates it on the
            seen objects (:func:`calibrate_fixed_force`).
        workers: processes (default: ``min(2, os.cpu_count())``; 1 = in-process).
        record: keep per-tick traces (saved to ``traces.npz`` with ``out``).
        progress: show a progress bar (needs tqdm; silently off without it).
        out: directory to write ``table.md``, ``trials.json`` (+ traces) into;
            it is checked before the first trial, and every trial is appended to
            ``trials.jsonl`` as it finishes.
        spec: protocol parameters.
        search: reference-search parameters.
        model: the model folder of the ``learned`` method (default: the bundled
            one, ``zerotouch.data.bundled_model_dir()``); each process loads it
            once.
        fstar_scale: the ``learned`` method's grip safety factor
            (``TerminationController(fstar_scale=)``); None: the model folder's
            ``controller.json`` (1 without one).

    Returns:
        The :class:`BenchmarkResult`.

    Raises:
        ValueError: unknown condition or method, an empty ``conditions`` or
            ``methods``, ``trials < 1``, or the ``estimator`` method without an
            estimator; :class:`zerotouch.InvalidInputError` (a ``ValueError``)
            when ``out`` is not a writable directory.
        FileNotFoundError: ``learned`` without a model folder (none given and
            none bundled) or with an incomplete one.
    """
    t0 = time.perf_counter()
    spec = spec or ProtocolSpec()
    search = search or ReferenceSpec()
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials: expected an integer >= 1, found {trials!r}")
    conditions = list(conditions)
    if not conditions:
        raise ValueError(f"conditions: expected at least one of {sorted(CONDITIONS)}, found none")
    if methods is not None and not list(methods):
        raise ValueError(f"methods: expected at least one of {list(METHOD_NAMES)}, found none")
    for c in conditions:
        if c not in CONDITIONS:
            raise ValueError(f"conditions: expected keys of {sorted(CONDITIONS)}, found {c!r}")
    if methods is None:
        methods = list(DEFAULT_METHODS) + (["estimator"] if estimator is not None else [])
    methods = list(methods)
    for m in methods:
        if m not in METHOD_NAMES:
            raise ValueError(f"methods: expected names from {list(METHOD_NAMES)}, found {m!r}")
    if "estimator" in methods and estimator is None:
        raise ValueError("estimator: expected a callable for method 'estimator', found None")
    model_dir: str | None = None
    if "learned" in methods:
        from zerotouch.sim.estimator import default_model_dir
        from zerotouch.sim.methods import _learned_model

        model_dir = str(default_model_dir() if model is None else Path(model))
        _learned_model(model_dir)  # fails now, not in a worker, on a bad folder
    if fstar_scale is not None:
        import zerotouch

        # the controller's own check (InvalidInputError naming fstar_scale), before any trial
        zerotouch.TerminationController(step=1e-3, closed_position=1.0, fstar_scale=fstar_scale)
        fstar_scale = float(fstar_scale)
    log = TrialLog(out) if out is not None else None  # checks the folder before any simulation
    if fixed_force is None:
        fixed_force = calibrate_fixed_force(spec=spec, search=search)[0] if "fixed_force" in methods else -4.0
        if not math.isfinite(fixed_force):
            fixed_force = -4.0
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    if estimator is not None:
        workers = 1

    jobs = [
        _Job(make_trial(c, i, seed=seed), tuple(methods), float(fixed_force), estimator, spec, search, record, seed, model_dir, fstar_scale)
        for c in conditions
        for i in range(trials)
    ]
    results: list[_JobResult] = []
    bar = _progress(len(jobs), progress)
    def done(r: _JobResult) -> None:
        results.append(r)
        if log is not None:
            log.append(r.trials)
        bar.update(1)

    if workers <= 1:
        for job in jobs:
            done(_run_job(job))
    else:
        ctx = mp.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            for r in pool.map(_run_job, jobs, chunksize=1):
                done(r)
    bar.close()
    all_trials = [t for r in results for t in r.trials]
    refs = {(j.trial.condition, j.trial.index): r.reference for j, r in zip(jobs, results)}
    result = BenchmarkResult(
        conditions=conditions,
        methods=methods,
        trials=all_trials,
        references=refs,
        fixed_force=float(fixed_force),
        seed=seed,
        n_trials=trials,
        wall_time=time.perf_counter() - t0,
    )
    if out is not None:
        result.save(out)
    return result


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ImportError:
        return _NoBar()
    return tqdm(total=total, desc="grasp-bench", unit="trial")
