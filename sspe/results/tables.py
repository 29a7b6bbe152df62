"""Statistics and the book's tables: :class:`Estimate` (mean, std, t-interval over seeds),
:class:`Table`, and the paper's Tables 1 and 2, ours beside the paper's numbers (the claims are
:mod:`sspe.results.verdicts`).

A row is a "setting" (dataset, split, preset) x object; our cells are :class:`Estimate` beside the
paper's published numbers (:data:`sspe.results.paper.PAPER`).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from html import escape
from typing import Any

from scipy import stats

from sspe.results.paper import OBJECTS_TABLE1, OBJECTS_TABLE2, PAPER, SYMMETRIC
from sspe.results.schema import VOTING, Result, as_results

__all__ = ["Estimate", "Table", "is_occluded", "evaluation_window", "preset_label", "table1", "table2"]

# --------------------------------------------------------------------------- statistics and tables
@dataclass(frozen=True)
class Estimate:
    """Mean over ``n`` values, sample standard deviation and a two-sided t-interval (None if n < 2)."""

    mean: float
    std: float | None
    n: int
    ci_low: float | None = None
    ci_high: float | None = None
    level: float = 0.95
    digits: int = 1

    @classmethod
    def of(cls, values: Iterable[float], level: float = 0.95, digits: int = 1) -> Estimate:
        v = [float(x) for x in values]
        if not v:
            raise ValueError("expected at least one value")
        n, mean = len(v), sum(v) / len(v)
        if n < 2:
            return cls(mean, None, n, None, None, level, digits)
        std = math.sqrt(sum((x - mean) ** 2 for x in v) / (n - 1))
        half = stats.t.ppf(0.5 + level / 2, n - 1) * std / math.sqrt(n)  # t-interval of the mean
        return cls(mean, std, n, mean - half, mean + half, level, digits)

    def format(self, ci: bool = True) -> str:
        d = self.digits
        text = f"{self.mean:.{d}f}" if self.std is None else f"{self.mean:.{d}f} ± {self.std:.{d}f}"
        if ci and self.ci_low is not None:
            text += f" [{self.ci_low:.{d}f}, {self.ci_high:.{d}f}]"
        return text


@dataclass
class Table:
    """A small table for the book: ``rows[i][0]`` labels row i; cells are str, number, Estimate or None."""

    title: str
    columns: list[str]
    rows: list[list[Any]]
    notes: list[str] = field(default_factory=list)
    show_ci: bool = False
    digits: int = 1

    def cell_text(self, cell: Any) -> str:
        if cell is None:
            return "–"
        if isinstance(cell, Estimate):
            return cell.format(self.show_ci)
        if isinstance(cell, float):
            return f"{cell:.{self.digits}f}"
        return str(cell)

    def row(self, label: str) -> dict[str, Any]:
        """The row whose first cell is ``label``, as {column: cell}."""
        for r in self.rows:
            if r[0] == label:
                return dict(zip(self.columns, r))
        raise KeyError(f"no row {label!r}; rows: {[r[0] for r in self.rows]}")

    def to_markdown(self) -> str:
        lines = [f"**{self.title}**", "", "| " + " | ".join(self.columns) + " |",
                 "|" + "|".join(["---"] * len(self.columns)) + "|"]
        for r in self.rows:
            lines.append("| " + " | ".join(self.cell_text(c).replace("|", "\\|") for c in r) + " |")
        return "\n".join(lines + [""] + [f"- {n}" for n in self.notes])

    def cell_html(self, cell: Any) -> str:
        """One ``<td>``. Plain numbers (class ``num``) stay on one line; an estimate (class ``est``)
        may break before its ``± std`` and its interval (class ``ci``) when the column is short of
        room; text (class ``text``) wraps at spaces and after a ``/``."""
        if isinstance(cell, Estimate):
            d = cell.digits
            parts = [f"{cell.mean:.{d}f}"] + ([] if cell.std is None else [f"± {cell.std:.{d}f}"])
            body = " ".join(f'<span class="nb">{escape(p)}</span>' for p in parts)
            if self.show_ci and cell.ci_low is not None:
                body += f' <span class="nb ci">[{cell.ci_low:.{d}f}, {cell.ci_high:.{d}f}]</span>'
            return f'<td class="est">{body}</td>'
        if isinstance(cell, str):
            return f'<td class="text">{_breakable(cell)}</td>'
        return f'<td class="num">{escape(self.cell_text(cell))}</td>'

    def to_html(self) -> str:
        head = "".join(f"<th>{_breakable(c)}</th>" for c in self.columns)
        body = "".join("<tr>" + "".join(self.cell_html(c) for c in r) + "</tr>" for r in self.rows)
        notes = "".join(f"<li>{escape(n)}</li>" for n in self.notes)
        return (f'<table class="sspe-table"><caption>{escape(self.title)}</caption>'
                f"<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>" + (f"<ul>{notes}</ul>" if notes else ""))

    def _repr_html_(self) -> str:
        return self.to_html()


def _breakable(text: str) -> str:
    """``text`` escaped for HTML, with a line-break opportunity after each ``/``, ``,``, ``+`` and ``=``
    (settings such as ``synthetic-cpu-simulated/test_lmo/cpu`` and option rows such as
    ``SSPE-r/translation=keypoints+keypoint_inputs`` have no space to wrap at)."""
    out = escape(text)
    for mark in ("/", ",", "+", "="):
        out = out.replace(mark, f"{mark}<wbr>")
    return out


def is_occluded(dataset: str, split: str) -> bool:
    """Whether (dataset, split) is an Occlusion-LINEMOD-like set: dataset ``lmo`` or a split naming it."""
    return dataset.lower() == "lmo" or "lmo" in split.lower() or "occlu" in split.lower()


def evaluation_window(r: Result) -> str:
    """An evaluation's second-pass window (:data:`sspe.evaluate.WINDOWS`): ``"pred"``, the test
    pipeline (also for files written before the field existed), or ``"gt"``, the oracle window."""
    evaluation = getattr(r, "evaluation", None)
    return evaluation.get("window", "pred") if isinstance(evaluation, Mapping) else "pred"


def preset_label(r: Result) -> str:
    """The scale part of a result's setting: its config's ``preset``, followed in brackets by the study
    scale's ``experiment.label`` when the file has one (a study run at a non-default size, e.g.
    ``"cpu [8000 steps]"``) and by ``oracle window`` for an evaluation whose second-pass window was
    cut around the true mask (``evaluation.window == "gt"``), so that each forms its own setting."""
    label = r.experiment.get("label")
    parts = [p for p in (label, "oracle window" if evaluation_window(r) == "gt" else None) if p]
    preset = str(r.config.get("preset", "?"))
    return f"{preset} [{'; '.join(parts)}]" if parts else preset


def _setting(r: Result) -> tuple[str, str, str]:
    return r.dataset, r.split, preset_label(r)


def _values(results: list[Result], part: str | None) -> dict:
    """{setting: {(variant, method): {object: {seed: add_recall}}}} of the evaluation files, but for
    the rows of the option studies (files with ``experiment.option``: Study D, the head-design and
    the triplet studies), which their own tables summarise and whose row names two studies may share."""
    out: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(dict)))
    for r in results:
        if r.kind != "evaluation" or "option" in r.experiment:
            continue
        occ = is_occluded(r.dataset, r.split)
        if part is not None and occ != (part == "occluded"):
            continue
        for method, m in r.methods.items():
            cell = out[_setting(r)][(r.variant, method)][r.object]
            if r.seed in cell:
                raise ValueError(f"two results for {'/'.join(_setting(r))} {r.variant}/{method} "
                                 f"{r.object} seed {r.seed}; keep one file per model and set")
            cell[r.seed] = m.summary.add_recall
    return out


def _source(cols: Mapping, name: str) -> tuple[str, str] | None:
    """Which (variant, method) supplies our column ``name``: the paper's "PVNet" is voting + PnP
    (:data:`VOTING`), of a dedicated PVNet model where there is one, else on SSPE-ours' fields."""
    if name == "PVNet":
        for key in (("PVNet", VOTING), ("SSPE-ours", VOTING)):
            if key in cols:
                return key
        return next((k for k in sorted(cols) if k[1] == VOTING), None)
    return (name, name) if (name, name) in cols else None


_STAR = "Objects marked * are scored with ADD-S."


def _label(obj: str) -> str:
    return obj + "*" if obj in SYMMETRIC else obj


def _average(per_obj: Mapping[str, Mapping[int, float]]) -> tuple[Estimate | None, str | None]:
    """Object average per seed over the seeds that have every object; Estimate over those seeds."""
    objects = sorted(per_obj)
    seeds = set.intersection(*(set(per_obj[o]) for o in objects)) if objects else set()
    if not seeds:
        return None, None
    est = Estimate.of([sum(per_obj[o][s] for o in objects) / len(objects) for s in sorted(seeds)])
    return est, f"{len(objects)} objects ({len(seeds)} seeds)"


def _comparison_tables(title: str, paper: Mapping, paper_objects: tuple[str, ...], ours: Mapping,
                       names: tuple[str, ...], notes: list[str], show_ci: bool = False) -> list[Table]:
    """One table per setting of ``ours`` (only the paper's numbers when there is none), one column per
    method (the paper's, then ours that the paper lacks) and, per object, the paper's row
    ``<object> (paper)`` above ours, ``<object> (ours)``; the setting (dataset/split, preset, seeds)
    in the caption. Rows, not columns, pair the two sources, so that the table fits a text column."""
    values = paper["values"]
    methods = [*values, *[n for n in names if n not in values]]
    tables = []
    for setting in sorted(ours) or [None]:
        found = {} if setting is None else {n: _source(ours[setting], n) for n in names}
        src = {n: ours[setting][k] for n, k in found.items() if k is not None}
        extra = [f"{n} (ours): {found[n][1]} on the vectors of the {found[n][0]} models." for n in src
                 if found[n][0] != n]
        objects = list(paper_objects) + sorted({o for per_obj in src.values() for o in per_obj} - set(paper_objects))
        paper_label = " (paper)" if src else ""
        rows = []
        for obj in objects:
            if obj in paper_objects:  # an object the paper did not measure has only our row
                rows.append([_label(obj) + paper_label] + [values[m].get(obj) if m in values else None
                                                           for m in methods])
            if src:
                rows.append([_label(obj) + " (ours)"] + [
                    Estimate.of(src[m][obj][s] for s in sorted(src[m][obj])) if m in src and obj in src[m] else None
                    for m in methods])
        rows.append(["average" + paper_label] + [paper["average"].get(m) for m in methods])
        whats = set()
        if src:
            averages = {m: _average(per_obj) for m, per_obj in src.items()}
            rows.append(["average (ours)"] + [averages[m][0] if m in averages else None for m in methods])
            whats = {what for _, what in averages.values()}
        caption = title
        if setting is not None:
            dataset, split, preset = setting
            n_seeds = max(len({s for v in per_obj.values() for s in v}) for per_obj in src.values())
            caption = f"{title}; ours: {dataset}/{split}, preset {preset}, {n_seeds} seeds"
        avg_notes = [f"Average of ours: mean ± std over seeds of the per-seed mean over {w}." if w else
                     "Average of ours: no seed has every object." for w in sorted(whats, key=str)]
        tables.append(Table(caption, ["object"] + methods, rows, avg_notes + extra + notes, show_ci=show_ci))
    return tables


def table1(results) -> list[Table]:
    """Table 1 in the paper's layout: Part I (occluded), then Part II (LINEMOD-like), one table per
    setting of ours (only the paper's columns when there are no results).

    The ``(paper)`` rows are the published numbers; the ``(ours)`` rows (PVNet via voting, SSPE-r,
    SSPE-ours) are mean ± std over seeds of ADD(-S) recall per setting (dataset/split, preset).

    Args:
        results: typed results (:func:`sspe.results.load_results_dir`) or a folder of result files.
    """
    res = as_results(results)
    out = []
    for part, title in (("occluded", "Table 1, Part I: Occlusion LINEMOD (ADD(-S) 0.1d, %)"),
                        ("linemod", "Table 1, Part II: LINEMOD (ADD(-S) 0.1d, %)")):
        out += _comparison_tables(title, PAPER["table1"][part], OBJECTS_TABLE1, _values(res, part),
                                  ("PVNet", "SSPE-r", "SSPE-ours"), PAPER["table1"]["notes"] + [_STAR])
    return out


def table2(results, part: str | None = "occluded") -> list[Table]:
    """Table 2 (ablation): the paper's five variants beside ours, mean ± std [95 % t-interval]; one
    table per setting of ours.

    Args:
        results: typed results (:func:`sspe.results.load_results_dir`) or a folder of result files.
        part: ``"occluded"`` (the paper's ablation set), ``"linemod"`` or None (all settings).
    """
    if part not in ("occluded", "linemod", None):
        raise ValueError(f"expected part 'occluded', 'linemod' or None, got {part!r}")
    return _comparison_tables("Table 2: ablation (ADD(-S) 0.1d, %)", PAPER["table2"], OBJECTS_TABLE2,
                              _values(as_results(results), part), tuple(PAPER["table2"]["values"]),
                              [_STAR, "Ours: mean ± sample std over seeds [95 % t-interval of the mean]."],
                              show_ci=True)
