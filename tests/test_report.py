"""zerotouch.report: the paper's Tables I and II."""

from __future__ import annotations

import numpy as np
import pytest

import zerotouch
from zerotouch import metrics as m
from zerotouch import report


def split(seed: int, n_eps: int) -> m.MetricsResult:
    rng = np.random.default_rng(seed)
    lengths = rng.integers(3, 12, n_eps)
    ep = np.repeat(np.arange(n_eps), lengths)
    n = len(ep)
    ref = np.repeat(np.where(rng.random(n_eps) < 0.8, -rng.random(n_eps) * 4, np.nan), lengths)
    return report.evaluate_split(
        ep,
        wrench_pred=rng.normal(size=(n, 6)).astype(np.float32),
        wrench_target=rng.normal(size=(n, 6)).astype(np.float32),
        deformation_pred=rng.normal(size=(n, 3, 4, 3)).astype(np.float32),
        deformation_target=rng.normal(size=(n, 3, 4, 3)).astype(np.float32),
        fstar_pred=(rng.normal(size=n) - 2).astype(np.float32),
        fstar_reference=ref.astype(np.float32),
    )


def test_evaluate_split_matches_the_functions() -> None:
    r = split(0, 9)
    assert r.n_episodes == 9
    assert r.wrench is not None and len(r.wrench) == 9
    assert r.wrench_mae is not None
    assert r.wrench_mae["Fz"] == pytest.approx(np.nanmean(r.per_episode("Fz")), rel=1e-12)
    assert r.fstar_errors is not None
    assert r.fstar_errors["mae"] == pytest.approx(np.nanmean(r.per_episode("fstar_mae")), rel=1e-12)
    with pytest.raises(KeyError):
        r.per_episode("nope")


def test_offline_table_layout() -> None:
    results = {"Train": split(1, 7), "Val": split(2, 5), "Test": split(3, 4)}
    table = report.offline_table(results)
    md = table.to_markdown().splitlines()
    assert md[0] == "| Output | Metric | Train | Val | Test |"
    assert md[2] == "|  | Episodes | 7 | 5 | 4 |"
    fz = results["Val"].wrench_mae["Fz"]  # type: ignore[index]
    assert md[5] == f"| Fz | MAE [N] | {results['Train'].wrench_mae['Fz']:.3f} | {fz:.3f} | " + (  # type: ignore[index]
        f"{results['Test'].wrench_mae['Fz']:.3f} |"  # type: ignore[index]
    )
    assert md[6].startswith("| Mx | MAE [N m] |")
    assert md[9].startswith("| Deformation | MAE [normalized] |")
    assert md[10].startswith("| F* | Episode MAE [N] |")
    assert md[11].startswith("| F* | Signed error [N] |")
    tex = table.to_latex()
    lines = tex.splitlines()
    assert lines[0] == r"\begin{tabular}{llccc}" and lines[1] == r"\toprule"
    assert lines[2] == r"\textbf{Output} & \textbf{Metric} & \textbf{Train} & \textbf{Val} & \textbf{Test} \\"
    assert lines[3] == r" &  & \textbf{7} & \textbf{5} & \textbf{4} \\"
    assert lines[4] == r"\midrule"
    assert lines[5].startswith(r"$F_x$ & MAE [N] & ")
    assert lines[8].startswith(r"$M_x$ & MAE [N\,m] & ")
    assert lines[11] == r"\midrule" and lines[13] == r"\midrule"
    assert lines[14].startswith(r"$F^\star$ & Episode MAE [N]")
    assert lines[-2:] == [r"\bottomrule", r"\end{tabular}"]
    wrapped = table.to_latex(caption="Offline evaluation.", label="tab:full_eval")
    assert wrapped.startswith("\\begin{table}[t]\n\\centering\n\\caption{Offline evaluation.}")
    assert "\\label{tab:full_eval}" in wrapped and wrapped.rstrip().endswith(r"\end{table}")


def test_offline_table_with_intervals_and_pandas() -> None:
    import pandas  # noqa: F401  (a test dependency: the test must not be skipped)
    results = {"Train": split(4, 10), "Val": split(5, 6)}
    table = report.offline_table(results, ci=True, n_resamples=300, seed=2)
    row = table.to_markdown().splitlines()[5]
    val = results["Val"]
    lo, hi = m.bootstrap_ci(val.per_episode("Fz"), n_resamples=300, seed=2)
    assert f"{val.wrench_mae['Fz']:.3f} [{lo:.3f}, {hi:.3f}] |" in row  # type: ignore[index]
    df = table.to_pandas()
    assert df.index.names == ["Output", "Metric"]
    assert list(df.columns) == ["Train", "Train low", "Train high", "Val", "Val low", "Val high"]
    assert df.loc[("Fz", "MAE [N]"), "Val"] == val.wrench_mae["Fz"]  # type: ignore[index]
    assert df.loc[("Fz", "MAE [N]"), "Val low"] == lo
    assert df.attrs["episodes"] == {"Train": 10, "Val": 6}


def test_offline_table_missing_metrics() -> None:
    ep = np.array([0, 0, 1])
    w = np.zeros((3, 6), np.float32)
    only_wrench = report.evaluate_split(ep, wrench_pred=w, wrench_target=w + 1)
    table = report.offline_table({"Train": only_wrench, "Val": split(6, 3)})
    md = table.to_markdown()
    assert "| Deformation | MAE [normalized] | -- |" in md
    alone = report.offline_table({"Train": only_wrench}).to_markdown()
    assert "Deformation" not in alone and "F*" not in alone
    with pytest.raises(zerotouch.InvalidInputError):
        report.offline_table({})
    with pytest.raises(zerotouch.InvalidInputError):
        report.offline_table({"Train": 1.0})  # type: ignore[dict-item]


PAPER_ABLATION = [
    ("State only", 0.651, 2.017),
    ("Pooled RGB + state", 0.185, 1.115),
    ("Attention + FiLM", 0.173, 0.828),
    ("+ tactile-map loss", 0.108, 0.752),
    ("+ wrench token", 0.117, 0.531),
]


def test_ablation_table_reproduces_the_paper() -> None:
    table = report.ablation_table(PAPER_ABLATION)
    md = table.to_markdown().splitlines()
    assert md[0] == "| Model | Train Fz MAE [N] | Val Fz MAE [N] | ΔVal [%] |"
    assert md[2] == "| State only | 0.651 | 2.017 | 0.0 |"
    assert md[3] == "| Pooled RGB + state | 0.185 | 1.115 | 44.7 |"
    assert md[4] == "| Attention + FiLM | 0.173 | 0.828 | 58.9 |"
    assert md[5] == "| + tactile-map loss | **0.108** | 0.752 | 62.7 |"
    assert md[6] == "| + wrench token | 0.117 | **0.531** | **73.7** |"
    tex = table.to_latex().splitlines()
    assert tex[0] == r"\begin{tabular}{lccc}"
    assert tex[2] == r"\textbf{Model} & \textbf{Train} & \textbf{Val} & \textbf{$\Delta$ Val} \\"
    assert tex[3] == r"& \multicolumn{2}{c}{\textbf{$F_z$ MAE (N)}} & \textbf{(\%)} \\"
    assert tex[5] == r"State only & 0.651 & 2.017 & 0.0 \\"
    assert tex[9] == r"+ wrench token & 0.117 & \textbf{0.531} & \textbf{73.7} \\"
    plain = report.ablation_table(dict((n, (t, v)) for n, t, v in PAPER_ABLATION), bold_best=False)
    assert "**" not in plain.to_markdown()


def test_ablation_table_from_results() -> None:
    import pandas  # noqa: F401  (a test dependency: the test must not be skipped)
    base, model = split(7, 8), split(8, 8)
    table = report.ablation_table([("A_1 & co", base, base), ("B", model, model)], ci=True, seed=1)
    tex = table.to_latex()
    assert r"A\_1 \& co" in tex
    df = table.to_pandas()
    assert df.index.name == "Model"
    want = m.reduction_percent(base.wrench_mae["Fz"], model.wrench_mae["Fz"])  # type: ignore[index]
    assert df.loc["B", "ΔVal %"] == pytest.approx(want)
    lo, hi = m.bootstrap_ci(model.per_episode("Fz"), seed=1)
    assert df.loc["B", "Val low"] == lo and df.loc["B", "Val high"] == hi
    mz = report.ablation_table([("A", 1.0, 2.0)], component="Mz").to_latex()
    assert r"$M_z$ MAE (N\,m)" in mz
    with pytest.raises(zerotouch.InvalidInputError, match="component"):
        report.ablation_table(PAPER_ABLATION, component="Fw")
    with pytest.raises(zerotouch.InvalidInputError, match="baseline"):
        report.ablation_table([("A", 1.0, 0.0), ("B", 1.0, 1.0)])
