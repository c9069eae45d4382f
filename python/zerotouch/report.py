"""The paper's evaluation tables, as Markdown, LaTeX (booktabs) and pandas.

- :func:`evaluate_split` computes a :class:`~zerotouch.metrics.MetricsResult`
  for one split from per-frame predictions and targets.
- :func:`offline_table` renders Table I of the paper: Output | Metric | Train |
  Val | Test, with a header row of episode counts per split and rows Fx ... Mz
  MAE, Deformation MAE [normalized], F* Episode MAE and Signed error.
- :func:`offline_goals` checks the relative offline goals (F* episode MAE and ``Fz``
  MAE on contact frames, each at most 10 % of the split's mean magnitude) overall and
  per group (e.g. per test shift), with bootstrap intervals.
- :func:`ablation_table` renders Table II: Model | Train Fz MAE | Val Fz MAE |
  ΔVal %, where Δ is :func:`~zerotouch.metrics.reduction_percent` relative to the
  first (baseline) row.

Both return a :class:`Table` with ``to_markdown()``, ``to_latex()`` and
``to_pandas()``. With ``ci=True`` every cell also shows the episode-level
bootstrap interval, e.g. ``0.531 [0.412, 0.663]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from zerotouch.errors import InvalidInputError
from zerotouch.metrics import (
    WRENCH_COMPONENTS,
    MetricsAccumulator,
    MetricsResult,
    bootstrap_ci,
    reduction_percent,
)

if TYPE_CHECKING:
    import pandas as pd  # type: ignore[import-untyped]

__all__ = ["Table", "evaluate_split", "offline_table", "ablation_table", "offline_goals", "GoalReport"]


def evaluate_split(
    episode_index: Any,
    *,
    wrench_pred: Any = None,
    wrench_target: Any = None,
    mask: Any = None,
    deformation_pred: Any = None,
    deformation_target: Any = None,
    deformation_scale: Any = None,
    fstar_pred: Any = None,
    fstar_reference: Any = None,
    eligible: Any = None,
    fz: Any = None,
    contact_threshold: float = 0.2,
) -> MetricsResult:
    """All episode-level metrics of one split in one pass.

    Args:
        episode_index: (N,) int64 episode id per frame.
        wrench_pred, wrench_target: optional (N, 6) wrench prediction and target.
        mask: optional (N,) bool frame mask (wrench and deformation).
        deformation_pred, deformation_target: optional (N, gh, gw, 3) or (N, G, 3).
        deformation_scale: optional (3,) per-channel divisor of the deformation error.
        fstar_pred, fstar_reference: optional (N,) per-frame F* prediction and
            reference (NaN = none).
        eligible: optional (N,) bool eligible F* frames.
        fz: optional (N,) measured force: eligible = pre-contact frames.
        contact_threshold: contact threshold (N) used with ``fz``.

    Returns:
        A :class:`~zerotouch.metrics.MetricsResult` (same numbers as
        :class:`~zerotouch.metrics.MetricsAccumulator` fed in chunks).
    """
    acc = MetricsAccumulator(deformation_scale=deformation_scale, contact_threshold=contact_threshold)
    acc.update(
        episode_index,
        wrench_pred=wrench_pred,
        wrench_target=wrench_target,
        mask=mask,
        deformation_pred=deformation_pred,
        deformation_target=deformation_target,
        fstar_pred=fstar_pred,
        fstar_reference=fstar_reference,
        eligible=eligible,
        fz=fz,
    )
    return acc.compute()


@dataclass(frozen=True)
class GoalReport:
    """What :func:`offline_goals` returns.

    Attributes:
        rows: one dict per (group, metric): ``group``, ``metric`` (``"Fz"`` or
            ``"fstar"``), ``episodes``, ``mae``, ``low``, ``high`` (bootstrap
            interval), ``scale`` (mean magnitude), ``relative`` (= mae / scale),
            ``relative_low``, ``relative_high``, ``goal`` and ``met``
            (``relative <= goal``).
        table: the rows as a :class:`Table` (``kind="goals"``).
    """

    rows: list[dict[str, Any]]
    table: Table


def offline_goals(
    episode_index: Any,
    *,
    wrench_pred: Any,
    wrench_target: Any,
    fstar_pred: Any,
    fstar_reference: Any,
    eligible: Any,
    groups: Any = None,
    goal: float = 0.10,
    contact_threshold: float = 0.2,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
    digits: int = 3,
) -> GoalReport:
    """The relative offline goals, overall and per group, with bootstrap intervals.

    - ``Fz``: episode-level ``Fz`` MAE over the contact frames
      (``|Fz| > contact_threshold``), relative to the mean ``|Fz|`` of those frames;
    - ``fstar``: F* episode MAE (:func:`evaluate_split` on the eligible frames),
      relative to the mean ``|F*|`` of the episodes' references.

    Args:
        episode_index: (N,) int64 episode id per frame.
        wrench_pred, wrench_target: (N, 6) wrench prediction and target.
        fstar_pred, fstar_reference: (N,) per-frame F* prediction and reference
            (NaN = none).
        eligible: (N,) bool frames whose F* prediction counts (pre-contact).
        groups: optional (N,) group label per frame (e.g. the episode's test
            ``condition``); every group gets its rows after the ``all`` rows.
        goal: the relative goal (0.10 = 10 %).
        contact_threshold: contact threshold in N.
        n_resamples, confidence, seed: bootstrap settings (episode resampling).
        digits: decimals shown in the table.

    Returns:
        A :class:`GoalReport`.
    """
    import numpy as np

    _check_ci_args(n_resamples, confidence)
    ep = np.asarray(episode_index)
    wp, wt = np.asarray(wrench_pred), np.asarray(wrench_target)
    fp, fr, el = np.asarray(fstar_pred), np.asarray(fstar_reference), np.asarray(eligible, dtype=bool)
    n = ep.shape[0]
    for name, a, shape in (("wrench_pred", wp, (n, 6)), ("wrench_target", wt, (n, 6)), ("fstar_pred", fp, (n,)),
                           ("fstar_reference", fr, (n,)), ("eligible", el, (n,))):
        if a.shape != shape:
            raise InvalidInputError(f"{name}: expected shape {shape}, found {a.shape}")
    grp = np.full(n, "all", dtype=object) if groups is None else np.asarray(groups, dtype=object)
    if grp.shape != (n,):
        raise InvalidInputError(f"groups: expected shape {(n,)}, found {grp.shape}")
    names = ["all"] + sorted({str(g) for g in grp}) if groups is not None else ["all"]
    rows: list[dict[str, Any]] = []
    for g in names:
        m = np.ones(n, bool) if g == "all" else grp.astype(str) == g
        contact = m & (np.abs(wt[:, 2]) > contact_threshold)
        fz_res = evaluate_split(ep[m], wrench_pred=wp[m], wrench_target=wt[m], mask=contact[m])
        fs_res = evaluate_split(ep[m], fstar_pred=fp[m], fstar_reference=fr[m], eligible=el[m])
        ref_ep: dict[int, float] = {}
        for e, f in zip(ep[m & np.isfinite(fr)], fr[m & np.isfinite(fr)]):
            ref_ep.setdefault(int(e), abs(float(f)))
        for metric, res, key, scale in (
            ("Fz", fz_res, "Fz", float(np.mean(np.abs(wt[contact, 2]))) if contact.any() else math.nan),
            ("fstar", fs_res, "fstar_mae", float(np.mean(list(ref_ep.values()))) if ref_ep else math.nan),
        ):
            agg = res.aggregates()
            mae = float(agg.get(key, math.nan))
            lo, hi = (math.nan, math.nan)
            if key in agg:
                lo, hi = bootstrap_ci(res.per_episode(key), n_resamples=n_resamples, confidence=confidence, seed=seed)
            rel = mae / scale if scale and math.isfinite(scale) else math.nan
            rows.append({
                "group": g, "metric": metric, "episodes": int(res.n_episodes), "mae": mae, "low": float(lo), "high": float(hi),
                "scale": scale, "relative": rel, "relative_low": float(lo) / scale if scale else math.nan,
                "relative_high": float(hi) / scale if scale else math.nan, "goal": goal, "met": bool(rel <= goal),
            })
    metric_md = {"Fz": ("Fz MAE, contact frames [N]", r"$F_z$ MAE, contact frames [N]"),
                 "fstar": ("F* episode MAE [N]", r"$F^\star$ episode MAE [N]")}
    labels = [[(r["group"], _tex(r["group"])), metric_md[r["metric"]], (str(r["episodes"]), str(r["episodes"])),
               ("yes" if r["met"] else "**no**", "yes" if r["met"] else r"\textbf{no}")] for r in rows]
    cells = [[_Cell(r["mae"], (r["low"], r["high"]), digits=digits), _Cell(r["scale"], digits=digits),
              _Cell(100 * r["relative"], (100 * r["relative_low"], 100 * r["relative_high"]), digits=1)] for r in rows]
    cols = ["Split", "Metric", "Episodes", f"<= {100 * goal:g} %", "MAE [95 % CI]", "Mean |.|", "Relative [%]"]
    table = Table(
        kind="goals", labels=labels, cells=cells, columns=cols,
        latex_header=[" & ".join(rf"\textbf{{{_tex(c)}}}" for c in cols) + r" \\"],
        rules=tuple(i for i in range(2, len(rows), 2)), frame_columns=["MAE", "Mean |.|", "Relative [%]"],
        index_names=["Split", "Metric", "Episodes", "Met"], attrs={"goal": goal},
    )
    return GoalReport(rows=rows, table=table)


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def _tex(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text)


@dataclass(frozen=True)
class _Cell:
    value: float | None
    ci: tuple[float, float] | None = None
    bold: bool = False
    digits: int = 3

    def text(self) -> str:
        if self.value is None:
            return "--"
        if math.isnan(self.value):
            return "n/a"
        s = f"{self.value:.{self.digits}f}"
        if self.ci is not None and not math.isnan(self.ci[0]):
            s += f" [{self.ci[0]:.{self.digits}f}, {self.ci[1]:.{self.digits}f}]"
        return s

    def markdown(self) -> str:
        return f"**{self.text()}**" if self.bold else self.text()

    def latex(self) -> str:
        return rf"\textbf{{{self.text()}}}" if self.bold else self.text()


@dataclass(frozen=True)
class Table:
    """A rendered evaluation table.

    Attributes:
        kind: ``"offline"`` (Table I) or ``"ablation"`` (Table II).
        labels: per row, the leading text columns (markdown text, latex text).
        cells: per row, the numeric cells.
        columns: markdown header of all columns.
        latex_header: the LaTeX header lines (between ``\\toprule`` and ``\\midrule``).
        subheader: an optional first markdown body row (episode counts).
        rules: row indices before which a ``\\midrule`` is drawn.
        frame_columns: pandas column names of the numeric cells.
        index_names: pandas index level names of the label columns.
        attrs: extra information copied to ``DataFrame.attrs``.
    """

    kind: str
    labels: list[list[tuple[str, str]]]
    cells: list[list[_Cell]]
    columns: list[str]
    latex_header: list[str]
    subheader: list[str] | None = None
    rules: tuple[int, ...] = ()
    frame_columns: list[str] = field(default_factory=list)
    index_names: list[str] = field(default_factory=list)
    attrs: dict[str, Any] = field(default_factory=dict)

    def to_markdown(self) -> str:
        """The table as GitHub-flavoured Markdown.

        Returns:
            The Markdown text (one line per row).
        """
        n_labels = len(self.labels[0]) if self.labels else len(self.index_names)
        lines = [
            "| " + " | ".join(self.columns) + " |",
            "|" + "|".join([":---"] * n_labels + ["---:"] * (len(self.columns) - n_labels)) + "|",
        ]
        if self.subheader is not None:
            lines.append("| " + " | ".join(self.subheader) + " |")
        for labels, cells in zip(self.labels, self.cells, strict=True):
            row = [md for md, _ in labels] + [c.markdown() for c in cells]
            lines.append("| " + " | ".join(row) + " |")
        return "\n".join(lines) + "\n"

    def to_latex(self, *, caption: str | None = None, label: str | None = None) -> str:
        """The table as a booktabs ``tabular`` (like the paper's tables).

        Args:
            caption: optional caption; with ``caption`` or ``label`` the tabular
                is wrapped in a ``table`` environment.
            label: optional ``\\label`` key.

        Returns:
            The LaTeX text (needs ``\\usepackage{booktabs}``).
        """
        n_labels = len(self.labels[0]) if self.labels else len(self.index_names)
        spec = "l" * n_labels + "c" * (len(self.columns) - n_labels)
        lines = [rf"\begin{{tabular}}{{{spec}}}", r"\toprule", *self.latex_header, r"\midrule"]
        for i, (labels, cells) in enumerate(zip(self.labels, self.cells, strict=True)):
            if i in self.rules:
                lines.append(r"\midrule")
            row = [tex for _, tex in labels] + [c.latex() for c in cells]
            lines.append(" & ".join(row) + r" \\")
        lines += [r"\bottomrule", r"\end{tabular}"]
        if caption is None and label is None:
            return "\n".join(lines) + "\n"
        head = [r"\begin{table}[t]", r"\centering"]
        if caption is not None:
            head.append(rf"\caption{{{caption}}}")
        if label is not None:
            head.append(rf"\label{{{label}}}")
        return "\n".join([*head, *lines, r"\end{table}"]) + "\n"

    def to_pandas(self) -> pd.DataFrame:
        """The numbers as a DataFrame (needs pandas).

        Returns:
            Index: the label columns; columns: one float column per numeric
            column, plus ``<column> low`` / ``<column> high`` where intervals
            were computed. ``attrs`` holds e.g. the episode counts.
        """
        import pandas as pd

        has_ci = any(c.ci is not None for row in self.cells for c in row)
        records = []
        for cells in self.cells:
            rec: dict[str, float] = {}
            for name, c in zip(self.frame_columns, cells, strict=True):
                rec[name] = math.nan if c.value is None else c.value
                if has_ci:
                    lo, hi = c.ci if c.ci is not None else (math.nan, math.nan)
                    rec[f"{name} low"], rec[f"{name} high"] = lo, hi
            records.append(rec)
        keys = [tuple(md for md, _ in labels) for labels in self.labels]
        index = (
            pd.Index([k[0] for k in keys], name=self.index_names[0])
            if len(self.index_names) == 1
            else pd.MultiIndex.from_tuples(keys, names=self.index_names)
        )
        df = pd.DataFrame(records, index=index)
        df.attrs.update(self.attrs)
        return df

    def __str__(self) -> str:
        return self.to_markdown()


_OFFLINE_ROWS: tuple[tuple[str, str, str, str, str], ...] = (
    ("Fx", "$F_x$", "MAE [N]", "MAE [N]", "Fx"),
    ("Fy", "$F_y$", "MAE [N]", "MAE [N]", "Fy"),
    ("Fz", "$F_z$", "MAE [N]", "MAE [N]", "Fz"),
    ("Mx", "$M_x$", "MAE [N m]", r"MAE [N\,m]", "Mx"),
    ("My", "$M_y$", "MAE [N m]", r"MAE [N\,m]", "My"),
    ("Mz", "$M_z$", "MAE [N m]", r"MAE [N\,m]", "Mz"),
    ("Deformation", "Deformation", "MAE [normalized]", "MAE [normalized]", "deformation"),
    ("F*", r"$F^\star$", "Episode MAE [N]", "Episode MAE [N]", "fstar_mae"),
    ("F*", r"$F^\star$", "Signed error [N]", "Signed error [N]", "fstar_signed"),
)


def _check_ci_args(n_resamples: int, confidence: float) -> None:
    bootstrap_ci([0.0], n_resamples=n_resamples, confidence=confidence)


def offline_table(
    results_by_split: Mapping[str, MetricsResult],
    *,
    ci: bool = False,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
    digits: int = 3,
) -> Table:
    """Table I of the paper: every output's episode-level error per split.

    Rows whose metric is missing from every split are left out; a metric missing
    from one split shows ``--``.

    Args:
        results_by_split: split name (e.g. ``"Train"``, ``"Val"``, ``"Test"``) ->
            :class:`~zerotouch.metrics.MetricsResult`, in column order.
        ci: also show the episode-level bootstrap interval of each cell.
        n_resamples: bootstrap resamples (with ``ci``).
        confidence: interval coverage (with ``ci``).
        seed: bootstrap seed (with ``ci``).
        digits: decimals shown.

    Returns:
        A :class:`Table`; ``to_pandas().attrs["episodes"]`` maps split -> episode count.
    """
    if not results_by_split:
        raise InvalidInputError("results_by_split: expected at least one split, found none")
    for name, r in results_by_split.items():
        if not isinstance(r, MetricsResult):
            raise InvalidInputError(
                f"results_by_split[{name!r}]: expected a MetricsResult, found {type(r).__name__}"
            )
    if ci:
        _check_ci_args(n_resamples, confidence)
    splits = list(results_by_split)
    aggs = {s: r.aggregates() for s, r in results_by_split.items()}
    labels: list[list[tuple[str, str]]] = []
    cells: list[list[_Cell]] = []
    rules: list[int] = []
    last_group = None
    for md_out, tex_out, md_metric, tex_metric, key in _OFFLINE_ROWS:
        if not any(key in a for a in aggs.values()):
            continue
        group = "wrench" if key in WRENCH_COMPONENTS else key.split("_")[0]
        if last_group is not None and group != last_group:
            rules.append(len(labels))
        last_group = group
        row: list[_Cell] = []
        for s in splits:
            if key not in aggs[s]:
                row.append(_Cell(None, digits=digits))
                continue
            interval = None
            if ci:
                interval = bootstrap_ci(
                    results_by_split[s].per_episode(key),
                    n_resamples=n_resamples,
                    confidence=confidence,
                    seed=seed,
                )
            row.append(_Cell(aggs[s][key], interval, digits=digits))
        labels.append([(md_out, tex_out), (md_metric, tex_metric)])
        cells.append(row)
    counts = {s: results_by_split[s].n_episodes for s in splits}
    header = " & ".join([r"\textbf{Output}", r"\textbf{Metric}", *(rf"\textbf{{{_tex(s)}}}" for s in splits)])
    count_row = " & ".join(["", "", *(rf"\textbf{{{counts[s]}}}" for s in splits)])
    return Table(
        kind="offline",
        labels=labels,
        cells=cells,
        columns=["Output", "Metric", *splits],
        latex_header=[header + r" \\", count_row + r" \\"],
        subheader=["", "Episodes", *(str(counts[s]) for s in splits)],
        rules=tuple(rules),
        frame_columns=splits,
        index_names=["Output", "Metric"],
        attrs={"episodes": counts},
    )


AblationEntry = float | MetricsResult


def _fz_value(entry: AblationEntry, what: str, component: str) -> float:
    if isinstance(entry, MetricsResult):
        if entry.wrench_mae is None:
            raise InvalidInputError(f"{what}: expected a result with wrench metrics, found none")
        return entry.wrench_mae[component]
    try:
        return float(entry)
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"{what}: expected a float or a MetricsResult, found {type(entry).__name__}"
        ) from None


def ablation_table(
    rows: Mapping[str, tuple[AblationEntry, AblationEntry]]
    | Sequence[tuple[str, AblationEntry, AblationEntry]],
    *,
    component: str = "Fz",
    bold_best: bool = True,
    ci: bool = False,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
    digits: int = 3,
) -> Table:
    """Table II of the paper: the architecture ablation on one wrench component.

    ``ΔVal % = reduction_percent(first row's Val, this row's Val)``, so the first
    row is the baseline (0.0).

    Args:
        rows: model name -> (train, val), or a sequence of (name, train, val); each
            entry a float MAE or a :class:`~zerotouch.metrics.MetricsResult`.
        component: the wrench component (default ``"Fz"``).
        bold_best: bold the lowest Train and Val errors and the largest reduction.
        ci: show bootstrap intervals for entries given as results.
        n_resamples: bootstrap resamples (with ``ci``).
        confidence: interval coverage (with ``ci``).
        seed: bootstrap seed (with ``ci``).
        digits: decimals of the errors (Δ is shown with one decimal).

    Returns:
        A :class:`Table`.
    """
    if component not in WRENCH_COMPONENTS:
        raise InvalidInputError(
            f"component: expected one of {list(WRENCH_COMPONENTS)}, found {component!r}"
        )
    items: list[tuple[str, AblationEntry, AblationEntry]] = (
        [(name, tv[0], tv[1]) for name, tv in rows.items()]
        if isinstance(rows, Mapping)
        else [(str(r[0]), r[1], r[2]) for r in rows]
    )
    if not items:
        raise InvalidInputError("rows: expected at least one model, found none")
    if ci:
        _check_ci_args(n_resamples, confidence)
    train = [_fz_value(t, f"rows[{n!r}] train", component) for n, t, _ in items]
    val = [_fz_value(v, f"rows[{n!r}] val", component) for n, _, v in items]
    delta = [reduction_percent(val[0], v) for v in val]

    def interval(entry: AblationEntry) -> tuple[float, float] | None:
        if not ci or not isinstance(entry, MetricsResult) or entry.wrench is None:
            return None
        return bootstrap_ci(
            entry.wrench.values[component],
            n_resamples=n_resamples,
            confidence=confidence,
            seed=seed,
        )

    def best(values: list[float], pick: Any) -> float | None:
        finite = [v for v in values if not math.isnan(v)]
        return pick(finite) if bold_best and len(values) > 1 and finite else None

    best_train, best_val, best_delta = best(train, min), best(val, min), best(delta, max)
    labels, cells = [], []
    for (name, t_entry, v_entry), t, v, d in zip(items, train, val, delta, strict=True):
        labels.append([(str(name), _tex(str(name)))])
        cells.append(
            [
                _Cell(t, interval(t_entry), t == best_train, digits),
                _Cell(v, interval(v_entry), v == best_val, digits),
                _Cell(d, None, d == best_delta, 1),
            ]
        )
    sub = {"Fx": "F_x", "Fy": "F_y", "Fz": "F_z", "Mx": "M_x", "My": "M_y", "Mz": "M_z"}[component]
    unit = "N" if component.startswith("F") else r"N\,m"
    md_unit = "N" if component.startswith("F") else "N m"
    return Table(
        kind="ablation",
        labels=labels,
        cells=cells,
        columns=[
            "Model",
            f"Train {component} MAE [{md_unit}]",
            f"Val {component} MAE [{md_unit}]",
            "ΔVal [%]",
        ],
        latex_header=[
            r"\textbf{Model} & \textbf{Train} & \textbf{Val} & \textbf{$\Delta$ Val} \\",
            rf"& \multicolumn{{2}}{{c}}{{\textbf{{${sub}$ MAE ({unit})}}}} & \textbf{{(\%)}} \\",
        ],
        frame_columns=["Train", "Val", "ΔVal %"],
        index_names=["Model"],
        attrs={"component": component},
    )


# --- Markdown of the end-to-end demo (zerotouch demo) -------------------------------------

__all__ += ["demo_report_markdown"]


def _fmt_number(value: object) -> str:
    """Counts as integers, other floats with 3 decimals."""
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def _replay_table(rows: list[dict[str, Any]]) -> str:
    lines = ["| Episode | Condition | Final state | F̂* [N] | F* [N] | Stop frame | Predicted / reference crossing | Force error [N] |",
             "|---:|---|---|---:|---:|---:|---|---:|"]
    for r in rows:
        lines.append(f"| {r['episode']} | {r['condition']} | {r['state']} ({r['reason']}) | {r['target']:.2f} | {r['fstar']:.2f} | "
                     f"{r['stop_frame']} | {r['predicted_frame']} / {r['reference_frame']} | {r['force_error']:.2f} |")
    return "\n".join(lines) + "\n\n"


def _closed_loop_table(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return "(skipped)\n"
    from zerotouch.metrics import wilson_interval

    lines = ["| Condition | Method | Success | Wilson 95% |", "|---|---|---|---|"]
    keys = sorted({(r["condition"], r["method"]) for r in rows}, key=lambda k: (k[0], k[1]))
    for cond, method in keys:
        sel = [r for r in rows if r["condition"] == cond and r["method"] == method]
        k, n = sum(r["success"] for r in sel), len(sel)
        lo, hi = wilson_interval(k, n)
        lines.append(f"| {cond} | {method} | {k}/{n} | [{lo:.2f}, {hi:.2f}] |")
    return "\n".join(lines) + "\n"


def demo_report_markdown(m: dict[str, Any], closed_rows: list[dict[str, Any]]) -> str:
    """The Markdown report of the end-to-end demo (``report.md`` of ``zerotouch demo``).

    Args:
        m: the demo's metrics dict (:func:`zerotouch.pipeline.run_pipeline_demo`).
        closed_rows: its closed-loop trials (``m["closed_loop"]``).

    Returns:
        Markdown text.
    """
    c = m["crossing"]
    fig = m["figures"]
    parts = [
        "# ZeroTouch end-to-end demo (simulated visuo-tactile data)\n",
        f"Dataset: {m['dataset']['frames']} frames; episodes {m['dataset']['episodes']} "
        f"(LeRobot v3.0 at `{m['dataset']['root']}`). F* labels: {m['fstar_labels']['eligible']} of "
        f"{m['fstar_labels']['episodes']} episodes eligible.\n",
        "Visual tokens come from the bundled model's DINOv2-architecture encoder (patch 8, trained on "
        "simulated wrist renders jointly with the full decoder; `scripts/train_bundled_model.py`), run in "
        "Rust by `zerotouch.VisualEncoder`; the decoders are the bundled ones. All inference below, the "
        "closed loop included, runs in the Rust core from the rendered pixels.\n",
        "## Offline evaluation (full model)\n",
        m["tables"]["offline"],
        *(["\n## Offline goals on the test split, overall and per shift (full model)\n",
           "Goal: each error at most 10 % of the split's mean magnitude; 95 % episode-bootstrap intervals.\n",
           m["tables"]["goals"]] if "goals" in m["tables"] else []),
        "\n## Ablation (Fz MAE, N)\n",
        m["tables"]["ablation"],
        "\n## Controller replay and force crossing (test episodes)\n",
        "The termination controller replayed on the recorded test episodes (the decoder's F̂z and F̂*), "
        "and the predicted versus sensor-reference force crossing (frames; force error = recorded Fz at "
        "the predicted crossing minus F*).\n",
        _replay_table(m["replay"]),
        "\n".join(f"- {k}: {_fmt_number(v)}" for k, v in c.items() if not k.endswith("_ci")) + "\n",
        "\n## Closed loop in MuJoCo (lift 5 cm, hold)\n",
        _closed_loop_table(closed_rows),
        "\n## Figures\n",
        "\n".join(f"![{k}](figures/{v})" for k, v in fig.items()) + "\n",
        "\n## Timings (s)\n",
        "\n".join(f"- {k}: {v}" for k, v in m["seconds"].items()) + "\n",
    ]
    return "\n".join(parts)
