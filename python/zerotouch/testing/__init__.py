"""Model-quality checks for pytest: uncertainty-aware assertions on the episode metrics.

A 30-episode split is small: a model's Fz MAE moves by tenths of a newton
between two evaluations of the same quality. These helpers assert on the
episode-level metrics with their uncertainty, so a check fails for real
regressions and not for noise, and a failure says which episodes got worse:

- :func:`assert_metric` -- a metric of :class:`~zerotouch.metrics.MetricsResult`
  (``Fx`` ... ``Mz``, ``deformation``, ``fstar_mae``, ``fstar_signed``) against a
  threshold: in ``"confidence"`` mode (default) the episode-level bootstrap
  interval (:func:`zerotouch.metrics.bootstrap_ci`) must clear it, in
  ``"point"`` mode the value.
- :func:`assert_no_regression` -- a new result against a baseline (a result or a
  JSON :class:`Baseline`), with a paired bootstrap over the shared episodes.
- :func:`assert_success_rate`, :func:`assert_success_no_regression` -- closed-loop
  success counts with Wilson (and Newcombe) intervals.
- :func:`evaluate` -- run a model over one split of a dataset into an
  :class:`Evaluation` (result + split name).

Failures raise :class:`MetricAssertionError` (an ``AssertionError``) whose message
gives the metric, value, interval, threshold, split and the 5 worst episodes.

The pytest plugin (:mod:`zerotouch.testing.plugin`, entry point ``zerotouch``)
adds the fixtures ``zerotouch_evaluate`` and ``zerotouch_baseline``, the option
``--zerotouch-update-baselines``, the marker ``zerotouch_slow`` and a summary
table of every check. ``import zerotouch`` does not import this module.
"""

from __future__ import annotations

from zerotouch.testing._assertions import (
    ALIASES,
    METRICS,
    MODES,
    Evaluation,
    MetricAssertionError,
    MetricCheck,
    WorstEpisode,
    assert_metric,
    assert_no_regression,
    assert_success_no_regression,
    assert_success_rate,
    episode_values,
    newcombe_interval,
    recorded_checks,
)
from zerotouch.testing._baselines import Baseline
from zerotouch.testing._evaluate import evaluate, select_split

__all__ = [
    "ALIASES",
    "METRICS",
    "MODES",
    "Baseline",
    "Evaluation",
    "MetricAssertionError",
    "MetricCheck",
    "WorstEpisode",
    "assert_metric",
    "assert_no_regression",
    "assert_success_no_regression",
    "assert_success_rate",
    "episode_values",
    "evaluate",
    "newcombe_interval",
    "recorded_checks",
    "select_split",
]
