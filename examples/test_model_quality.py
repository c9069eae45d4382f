"""Model-quality checks of the bundled ZeroTouch model (encoder + decoder), in pytest.

Run with ``pytest examples/test_model_quality.py`` (the zerotouch pytest plugin
is active once zerotouch is installed; it prints a table of every metric checked).

The split is a small freshly simulated validation split (MuJoCo scene, wrist images
rendered headless; ``zerotouch.datasets.generator``), so the checks take seconds.
``zerotouch_evaluate("full", ...)`` runs the bundled model folder in Rust: the
wrist images through its DINOv2-architecture encoder (``zerotouch.VisualEncoder``),
the tokens through its ``full`` decoder.
With 6 episodes the bootstrap intervals are wide: ``assert_metric`` in its default
``confidence`` mode asks that the whole 95 % interval clears the threshold, so
the check does not flip with the noise of a small split.

``examples/baselines/test_model_quality/`` holds the JSON snapshots of
``zerotouch_baseline``; ``pytest examples/ --zerotouch-update-baselines`` rewrites them.
"""

from __future__ import annotations

import pytest

from zerotouch.testing import assert_metric, assert_no_regression


@pytest.fixture(scope="session")
def validation_split(tmp_path_factory):
    """Six simulated validation episodes (held-out grasps, object and colour variations)."""
    from zerotouch.datasets import load_lerobot
    from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset

    root = tmp_path_factory.mktemp("zerotouch-example") / "dataset"
    generate_dataset(root, episode_specs(0, 6, 0, seed=2024), GeneratorConfig(), progress=False)
    return load_lerobot(root)


@pytest.mark.zerotouch_slow
def test_bundled_model_fz_and_fstar(zerotouch_evaluate, zerotouch_baseline, validation_split):
    # The three lines: evaluate (cached for the session), assert with uncertainty,
    # compare with the stored baseline episode by episode.
    ev = zerotouch_evaluate("full", validation_split, split="validation")
    assert_metric(ev, "Fz", below=2.5)
    assert_metric(ev, "fstar_mae", below=3.0)
    zerotouch_baseline.check(ev, metrics=["Fz", "fstar_mae"], margin=0.05)


@pytest.mark.zerotouch_slow
def test_full_model_no_worse_than_state_only(zerotouch_evaluate, validation_split):
    # The ablation as a check: the full model's Fz error is no worse than the
    # state-only baseline's on the same episodes (paired bootstrap).
    full = zerotouch_evaluate("full", validation_split, split="validation")
    state_only = zerotouch_evaluate("state_only", validation_split, split="validation")
    assert_no_regression(full, state_only, metrics=["Fz"], margin=0.0)
