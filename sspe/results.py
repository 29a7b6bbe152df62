"""Result files, the paper's published numbers, and the paper's tables (Section 3.3, Tables 1 and 2).

Result file schema ``"sspe-results/1"`` (JSON, one file per trained model x evaluation set, or per
study), validated by :func:`validate_results` on write and on load:

* ``schema``: ``"sspe-results/1"``; ``kind``: ``"evaluation"`` or ``"study"``.
* ``config``: dict, the full training/evaluation config (its ``preset`` key, when present, labels the
  scale in the tables); ``provenance``: dict from :func:`sspe.provenance.provenance` plus
  ``wall_time_s`` (number >= 0).
* evaluation files: ``variant`` (the trained model, e.g. ``"SSPE-ours"``), ``object`` (name),
  ``obj_id`` (int), ``dataset`` (``"synthetic-cpu"``, ``"lm"``, ``"lmo"``, ...), ``split`` (e.g.
  ``"test_lmo"``), ``seed`` (int) and ``methods``: ``{name: {"summary": ..., "per_image": [...]}}``.
  The learned pose head is keyed by the variant's name; ``"PVNet"`` is RANSAC voting + PnP on the
  same network's vectors.

  - ``summary``: ``add_recall`` (%, ADD or ADD-S at 0.1 d as ``metric`` says), ``proj2d_recall``
    (% at 5 px, or None), ``metric`` (``"ADD"`` | ``"ADD-S"``), ``n_images``, ``n_invalid``,
    ``mean_rot_err_deg``, ``mean_trans_err_mm`` (over valid images, or None), ``time_per_image_s``
    (or None); optional ``diameter_mm``, ``diameter_source``, ``add_threshold``,
    ``proj2d_threshold_px``. Recalls count invalid images as failures.
  - ``per_image``: one record per test instance: ``scene_id``, ``im_id``, ``gt_id`` (int),
    ``visib_fract``, ``add_error_mm`` (the ADD or ADD-S error used), ``proj2d_px``, ``rot_err_deg``,
    ``trans_err_mm`` (numbers, None where invalid: JSON has no inf or NaN) and ``valid`` (bool).
    ``len(per_image) == n_images`` and ``n_invalid`` counts the records with ``valid`` false.

* study files: ``study`` (str) and ``payload`` (dict); ``variant``, ``object``, ``obj_id``,
  ``dataset``, ``split``, ``seed`` optional (checked when present). The feature-clustering study
  (``study == "feature_clustering"``) has ``payload["silhouette"] = {variant: silhouette score}``
  (SSPE-r local features vs SSPE-ours pairwise features, grouped by keypoint).

Tables: a row is a "setting" (dataset, split, preset) x object; our cells are :class:`Estimate`
(mean, sample std and t-interval over seeds) beside the paper's published numbers (:data:`PAPER`).
"""

from __future__ import annotations

import json
import math
import os
from collections import defaultdict
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from html import escape
from pathlib import Path
from typing import Any

from scipy import stats

from sspe.provenance import atomic_write_json, read_json

SCHEMA = "sspe-results/1"
KINDS = ("evaluation", "study")

# --------------------------------------------------------------------------- the paper's numbers
_OBJ8 = ("ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher")
_OBJ5 = ("can", "driller", "duck", "glue", "holepuncher")
SYMMETRIC = ("eggbox", "glue")  # ADD-S, the tables' * superscript


def _cols(names, objects, *columns):
    return {n: dict(zip(objects, col)) for n, col in zip(names, columns)}


#: Numbers published in the paper (ADD(-S) at 0.1 d, %), copied verbatim. Do not modify.
PAPER: dict[str, Any] = {
    "source": "Gupta et al., End-to-End Differentiable 6DoF Object Pose Estimation with Local and "
              "Global Constraints: Table 1 (Part I Occlusion LINEMOD, Part II LINEMOD), Table 2",
    "metric": "ADD0.1d recall in %, ADD-S for eggbox and glue",
    "table1": {
        "occluded": {
            "values": _cols(("PVNet", "DPVR", "SSPE", "SSPE-r", "SSPE-ours"), _OBJ8,
                            (15.8, 63.3, 16.7, 65.7, 25.2, 50.2, 49.6, 39.7),
                            (19.2, 69.8, 21.1, 71.6, 34.3, 47.3, 39.7, 45.3),
                            (19.2, 65.1, 18.9, 69.0, 25.3, 52.0, 51.4, 45.6),
                            (20.8, 78.4, 18.2, 73.8, 33.1, 46.0, 49.2, 53.5),
                            (18.8, 79.3, 17.5, 76.4, 34.4, 44.6, 53.2, 54.7)),
            "average": {"PVNet": 40.8, "DPVR": 43.5, "SSPE": 43.3, "SSPE-r": 46.6, "SSPE-ours": 47.4},
        },
        "linemod": {
            "values": _cols(("PVNet", "DPVR", "SSPE-r", "SSPE-ours"), _OBJ8,
                            (43.6, 95.5, 79.3, 96.4, 52.6, 99.2, 95.7, 81.9),
                            (69.1, 98.5, 83.1, 99.0, 63.5, 100.0, 98.0, 88.2),
                            (66.7, 95.8, 84.1, 98.4, 60.4, 99.7, 90.4, 85.3),
                            (52.5, 99.2, 88.5, 98.8, 68.7, 100.0, 98.5, 88.1)),
            "average": {"PVNet": 80.5, "DPVR": 87.4, "SSPE-r": 85.1, "SSPE-ours": 86.8},
        },
        "notes": ["No method with pose refinement is compared.",
                  "SSPE-r is the authors' reimplementation of SSPE (its training code is not public)."],
    },
    "table2": {
        "values": _cols(("SSPE-m", "SSPE-r", "SSPE-rp", "SSPE-lc", "SSPE-ours"), _OBJ5,
                        (71.9, 62.4, 28.8, 51.3, 44.7), (78.4, 73.8, 33.1, 49.2, 53.5),
                        (79.5, 75.5, 32.3, 53.6, 51.1), (77.6, 76.1, 32.3, 55.9, 52.7),
                        (79.3, 76.4, 34.4, 53.2, 54.7)),
        "average": {"SSPE-m": 51.8, "SSPE-r": 57.6, "SSPE-rp": 58.4, "SSPE-lc": 58.9, "SSPE-ours": 59.6},
        "dataset": "Occlusion LINEMOD",
    },
    "claims": {
        "lmo_gain_over_previous_best_percent": 9,  # relative: 47.4 / 43.5 (DPVR) - 1 = 8.97 %
        "lmo_previous_best": "DPVR",
        "masking_gain_points": 5.8,  # Table 2: SSPE-r - SSPE-m average, 30-90 % vs 10-30 % erasing
        "lmo_objects_best_of_8": 5,
        "lm_objects_best_of_8": 5,  # counting eggbox's tie with DPVR at 100.0
    },
    # Every published average is the mean of its column's per-object numbers rounded to one
    # decimal (largest gap 0.0375: Part I DPVR 43.5375 -> 43.5, SSPE-ours 47.3625 -> 47.4).
    "rounding_tolerance": 0.05,
}


# --------------------------------------------------------------------------- schema and files
_NUM, _OPT_NUM, _INT, _STR = "number", "number or None", "int", "str"
_BOOL, _DICT, _LIST = "bool", "dict", "list"
_TYPES = {_STR: str, _BOOL: bool, _DICT: dict, _LIST: list}
_SUMMARY = {"add_recall": _NUM, "proj2d_recall": _OPT_NUM, "metric": _STR, "n_images": _INT,
            "n_invalid": _INT, "mean_rot_err_deg": _OPT_NUM, "mean_trans_err_mm": _OPT_NUM,
            "time_per_image_s": _OPT_NUM}
_SUMMARY_OPT = {"diameter_mm": _NUM, "diameter_source": _STR, "add_threshold": _NUM,
                "proj2d_threshold_px": _NUM}
_RECORD = {"scene_id": _INT, "im_id": _INT, "gt_id": _INT, "visib_fract": _OPT_NUM,
           "add_error_mm": _OPT_NUM, "proj2d_px": _OPT_NUM, "rot_err_deg": _OPT_NUM,
           "trans_err_mm": _OPT_NUM, "valid": _BOOL}
_IDENT = {"variant": _STR, "object": _STR, "obj_id": _INT, "dataset": _STR, "split": _STR, "seed": _INT}


def _ok(value, kind: str) -> bool:
    if kind in (_NUM, _OPT_NUM):
        if value is None:
            return kind == _OPT_NUM
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if kind == _INT:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, _TYPES[kind])


def _check_keys(obj: Mapping, spec: Mapping[str, str], where: str, src: str, required: bool = True) -> None:
    for key, kind in spec.items():
        path = f"{where}.{key}" if where else key
        if key not in obj:
            if required:
                raise ValueError(f"{src}: missing key {path!r}")
            continue
        if not _ok(obj[key], kind):
            raise ValueError(f"{src}: bad key {path!r}: expected {kind}, got {obj[key]!r}")


def validate_results(payload: Any, source: str = "results") -> dict:
    """Check a results payload against the schema; return it unchanged or raise ValueError.

    Args:
        payload: the parsed JSON object.
        source: names the file (or object) in error messages.
    """
    if not isinstance(payload, dict):
        raise ValueError(f"{source}: expected a JSON object, got {type(payload).__name__}")
    if payload.get("schema") != SCHEMA:
        raise ValueError(f"{source}: bad key 'schema': expected {SCHEMA!r}, got {payload.get('schema')!r}")
    if payload.get("kind") not in KINDS:
        raise ValueError(f"{source}: bad key 'kind': expected one of {KINDS}, got {payload.get('kind')!r}")
    _check_keys(payload, {"config": _DICT, "provenance": _DICT}, "", source)
    _check_keys(payload["provenance"], {"command": _STR, "date": _STR, "wall_time_s": _NUM},
                "provenance", source)
    if payload["provenance"]["wall_time_s"] < 0:
        raise ValueError(f"{source}: bad key 'provenance.wall_time_s': expected >= 0")
    if payload["kind"] == "study":
        _check_keys(payload, {"study": _STR, "payload": _DICT}, "", source)
        _check_keys(payload, _IDENT, "", source, required=False)
        return payload
    _check_keys(payload, _IDENT | {"methods": _DICT}, "", source)
    if not payload["methods"]:
        raise ValueError(f"{source}: bad key 'methods': expected at least one method")
    for name, method in payload["methods"].items():
        where = f"methods.{name}"
        if not isinstance(method, dict):
            raise ValueError(f"{source}: bad key {where!r}: expected dict, got {method!r}")
        _check_keys(method, {"summary": _DICT, "per_image": _LIST}, where, source)
        summary, records = method["summary"], method["per_image"]
        _check_keys(summary, _SUMMARY, f"{where}.summary", source)
        _check_keys(summary, _SUMMARY_OPT, f"{where}.summary", source, required=False)
        if summary["metric"] not in ("ADD", "ADD-S"):
            raise ValueError(f"{source}: bad key '{where}.summary.metric': expected 'ADD' or 'ADD-S', "
                             f"got {summary['metric']!r}")
        for key in ("add_recall", "proj2d_recall"):
            if summary[key] is not None and not 0 <= summary[key] <= 100:
                raise ValueError(f"{source}: bad key '{where}.summary.{key}': expected a percentage "
                                 f"in [0, 100], got {summary[key]}")
        for i, record in enumerate(records):
            if not isinstance(record, dict):
                raise ValueError(f"{source}: bad key '{where}.per_image[{i}]': expected dict")
            _check_keys(record, _RECORD, f"{where}.per_image[{i}]", source)
        if len(records) != summary["n_images"]:
            raise ValueError(f"{source}: bad key '{where}.summary.n_images': {summary['n_images']} but "
                             f"per_image has {len(records)} records")
        n_invalid = sum(not r["valid"] for r in records)
        if n_invalid != summary["n_invalid"]:
            raise ValueError(f"{source}: bad key '{where}.summary.n_invalid': {summary['n_invalid']} but "
                             f"{n_invalid} per_image records are not valid")
    return payload


def write_results(path: str | os.PathLike, payload: Mapping) -> Path:
    """Validate ``payload`` and write it atomically to ``path`` (JSON). Returns the path."""
    data = json.loads(json.dumps(payload, default=_plain))  # numpy scalars -> plain JSON types
    validate_results(data, str(path))
    return atomic_write_json(path, data)


def _plain(obj):
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")


def load_results(path: str | os.PathLike) -> dict:
    """Read and validate one results file; ValueError names the file and the bad key."""
    payload = read_json(path, f"results file {path} does not exist")
    return validate_results(payload, str(path))


def load_results_dir(directory: str | os.PathLike, kind: str | None = None) -> list[dict]:
    """Load every ``*.json`` under ``directory`` (recursively, sorted; hidden files skipped).

    Args:
        directory: folder of result files.
        kind: keep only ``"evaluation"`` or ``"study"`` files (default all).
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"results folder {directory} does not exist")
    if kind is not None and kind not in KINDS:
        raise ValueError(f"expected kind in {KINDS} or None, got {kind!r}")
    files = sorted(p for p in directory.rglob("*.json")
                   if not any(part.startswith(".") for part in p.relative_to(directory).parts))
    loaded = [load_results(p) for p in files]
    return [r for r in loaded if kind is None or r["kind"] == kind]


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

    def to_html(self) -> str:
        head = "".join(f"<th>{escape(c)}</th>" for c in self.columns)
        body = "".join("<tr>" + "".join(f"<td>{escape(self.cell_text(c))}</td>" for c in r) + "</tr>"
                       for r in self.rows)
        notes = "".join(f"<li>{escape(n)}</li>" for n in self.notes)
        return (f'<table class="sspe-table"><caption>{escape(self.title)}</caption>'
                f"<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>" + (f"<ul>{notes}</ul>" if notes else ""))

    def _repr_html_(self) -> str:
        return self.to_html()


def _as_results(results) -> list[dict]:
    if isinstance(results, (str, os.PathLike)):
        return load_results_dir(results)
    return [validate_results(r, "results") for r in results]


def is_occluded(dataset: str, split: str) -> bool:
    """Whether (dataset, split) is an Occlusion-LINEMOD-like set: dataset ``lmo`` or a split naming it."""
    return dataset.lower() == "lmo" or "lmo" in split.lower() or "occlu" in split.lower()


def preset_label(r: Mapping) -> str:
    """The scale part of a result's setting: its config's ``preset``, followed by the study scale's
    ``experiment.label`` in brackets when the file has one (a study run at a non-default size, e.g.
    ``"cpu [8000 steps]"``), so that results of two sizes form two settings."""
    label = r.get("experiment", {}).get("label") if isinstance(r.get("experiment"), Mapping) else None
    preset = str(r["config"].get("preset", "?"))
    return f"{preset} [{label}]" if label else preset


def _setting(r: Mapping) -> tuple[str, str, str]:
    return r["dataset"], r["split"], preset_label(r)


def _values(results: list[dict], part: str | None) -> dict:
    """{setting: {(variant, method): {object: {seed: add_recall}}}} of the evaluation files, but for
    the rows of the option studies (files with ``experiment.option``: Study D, the head-design and
    the triplet studies), which their own tables summarise and whose row names two studies may share."""
    out: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(dict)))
    for r in results:
        experiment = r.get("experiment")
        if r["kind"] != "evaluation" or (isinstance(experiment, Mapping) and "option" in experiment):
            continue
        occ = is_occluded(r["dataset"], r["split"])
        if part is not None and occ != (part == "occluded"):
            continue
        for method, m in r["methods"].items():
            cell = out[_setting(r)][(r["variant"], method)][r["object"]]
            if r["seed"] in cell:
                raise ValueError(f"two results for {'/'.join(_setting(r))} {r['variant']}/{method} "
                                 f"{r['object']} seed {r['seed']}; keep one file per model and set")
            cell[r["seed"]] = m["summary"]["add_recall"]
    return out


def _source(cols: Mapping, name: str) -> tuple[str, str] | None:
    """Which (variant, method) supplies our column ``name``: PVNet prefers a dedicated PVNet model."""
    if name == "PVNet":
        for key in (("PVNet", "PVNet"), ("SSPE-ours", "PVNet")):
            if key in cols:
                return key
        return next((k for k in sorted(cols) if k[1] == "PVNet"), None)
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


def _comparison_table(paper: Mapping, paper_objects: tuple[str, ...], ours: Mapping,
                      names: tuple[str, ...]) -> tuple[list[str], list[list[Any]], list[str]]:
    """Columns, rows and notes: the paper's columns, then ours per setting x column name."""
    columns = [f"{m} (paper)" for m in paper["values"]]
    sources, notes = [], []
    for setting in sorted(ours):
        dataset, split, preset = setting
        for name in names:
            key = _source(ours[setting], name)
            if key is None:
                continue
            n_seeds = len({s for v in ours[setting][key].values() for s in v})
            via = f" via {key[0]}" if key[0] != name else ""
            columns.append(f"{name}{via} (ours: {dataset}/{split}, preset {preset}, {n_seeds} seeds)")
            sources.append(ours[setting][key])
    objects = list(paper_objects) + sorted({o for s in sources for o in s} - set(paper_objects))
    rows = []
    for obj in objects:
        row = [_label(obj)] + [paper["values"][m].get(obj) for m in paper["values"]]
        row += [Estimate.of(src[obj][s] for s in sorted(src[obj])) if obj in src else None for src in sources]
        rows.append(row)
    avg = ["average"] + [paper["average"][m] for m in paper["values"]]
    whats = {}
    for col, src in zip(columns[len(paper["values"]):], sources):
        est, what = _average(src)
        avg.append(est)
        whats.setdefault(what, []).append(col)
    rows.append(avg)
    for what, cols in whats.items():
        which = "our columns" if len(whats) == 1 else ", ".join(cols)
        notes.append(f"Average of {which}: mean ± std over seeds of the per-seed mean over {what}."
                     if what else f"Average of {which}: no seed has every object.")
    return ["object"] + columns, rows, notes


def table1(results) -> list[Table]:
    """Table 1 in the paper's layout: [Part I (occluded), Part II (LINEMOD-like)].

    Paper columns are the published numbers; ours (PVNet via voting, SSPE-r, SSPE-ours) are mean ±
    std over seeds of ADD(-S) recall per setting (dataset/split, preset).

    Args:
        results: result payloads or a folder of result files.
    """
    res = _as_results(results)
    out = []
    for part, title in (("occluded", "Table 1, Part I: Occlusion LINEMOD (ADD(-S) 0.1d, %)"),
                        ("linemod", "Table 1, Part II: LINEMOD (ADD(-S) 0.1d, %)")):
        columns, rows, notes = _comparison_table(PAPER["table1"][part], _OBJ8, _values(res, part),
                                                 ("PVNet", "SSPE-r", "SSPE-ours"))
        out.append(Table(title, columns, rows, notes + PAPER["table1"]["notes"] + [_STAR]))
    return out


def table2(results, part: str | None = "occluded") -> Table:
    """Table 2 (ablation): the paper's five variants beside ours, mean ± std [95 % t-interval].

    Args:
        results: result payloads or a folder of result files.
        part: ``"occluded"`` (the paper's ablation set), ``"linemod"`` or None (all settings).
    """
    if part not in ("occluded", "linemod", None):
        raise ValueError(f"expected part 'occluded', 'linemod' or None, got {part!r}")
    title = "Table 2: ablation (ADD(-S) 0.1d, %)"
    columns, rows, notes = _comparison_table(PAPER["table2"], _OBJ5, _values(_as_results(results), part),
                                             tuple(PAPER["table2"]["values"]))
    return Table(title, columns, rows, notes + [_STAR, "Ours: mean ± sample std over seeds "
                                                "[95 % t-interval of the mean]."], show_ci=True)


# --------------------------------------------------------------------------- claims
_T2 = PAPER["table2"]["average"]
_T1 = PAPER["table1"]
#: (claim, better, worse, part, paper effect in recall points or None)
CLAIMS = (
    ("pairs beat single vectors", "SSPE-lc", "SSPE-rp", "occluded",
     round(_T2["SSPE-lc"] - _T2["SSPE-rp"], 1)),
    ("the triplet term helps", "SSPE-ours", "SSPE-lc", "occluded",
     round(_T2["SSPE-ours"] - _T2["SSPE-lc"], 1)),
    ("stronger masking helps", "SSPE-r", "SSPE-m", "occluded", PAPER["claims"]["masking_gain_points"]),
    ("ours beats SSPE-r on the occluded set", "SSPE-ours", "SSPE-r", "occluded",
     round(_T1["occluded"]["average"]["SSPE-ours"] - _T1["occluded"]["average"]["SSPE-r"], 1)),
    ("ours beats SSPE-r on LINEMOD", "SSPE-ours", "SSPE-r", "linemod",
     round(_T1["linemod"]["average"]["SSPE-ours"] - _T1["linemod"]["average"]["SSPE-r"], 1)),
    ("ours beats two-stage PVNet on the occluded set", "SSPE-ours", "PVNet", "occluded",
     round(_T1["occluded"]["average"]["SSPE-ours"] - _T1["occluded"]["average"]["PVNet"], 1)),
)


def verdict(est: Estimate | None) -> str:
    """``reproduced`` if the interval excludes 0 on the positive side (the paper's direction), ``not
    reproduced`` if it excludes 0 on the negative side, ``inconclusive`` otherwise; ``no data``."""
    if est is None:
        return "no data"
    if est.ci_low is None:
        return "inconclusive"
    if est.ci_low > 0:
        return "reproduced"
    if est.ci_high < 0:
        return "not reproduced"
    return "inconclusive"


def _level(a: Mapping, b: Mapping) -> float:
    """Mean of ``a``'s values over the (object, seed) pairs it shares with ``b``."""
    values = [a[o][s] for o in sorted(set(a) & set(b)) for s in sorted(set(a[o]) & set(b[o]))]
    return sum(values) / len(values)


def _paired(a: Mapping, b: Mapping) -> list[float]:
    return [a[o][s] - b[o][s] for o in sorted(set(a) & set(b)) for s in sorted(set(a[o]) & set(b[o]))]


def _silhouettes(results: list[dict]) -> dict:
    """{setting: [silhouette(SSPE-ours) - silhouette(SSPE-r)]} from feature-clustering studies."""
    out: dict = defaultdict(list)
    for r in results:
        if r["kind"] == "study" and r["study"] == "feature_clustering":
            sil = r["payload"].get("silhouette", {})
            if isinstance(sil, dict) and {"SSPE-ours", "SSPE-r"} <= set(sil):
                setting = (r.get("dataset", "?"), r.get("split", "?"), preset_label(r))
                out[setting].append(float(sil["SSPE-ours"]) - float(sil["SSPE-r"]))
    return out


_CLUSTER, _SIL = "pairwise features cluster better", "silhouette SSPE-ours − SSPE-r"


def claims(results) -> Table:
    """Each claim of the paper with our effect size, its 95 % interval and a verdict.

    The effect is the mean paired difference (better - worse) of ADD(-S) recall over objects x seeds
    of one setting, with a t-interval treating the pairs as independent; the clustering claim uses
    the silhouette difference of the feature-clustering studies. One row per claim and setting.

    Args:
        results: result payloads or a folder of result files.
    """
    res = _as_results(results)
    rows = []
    for name, better, worse, part, paper_effect in CLAIMS:
        found = False
        for setting, cols in sorted(_values(res, part).items()):
            a, b = _source(cols, better), _source(cols, worse)
            diffs = _paired(cols[a], cols[b]) if a and b else []
            if diffs:
                found = True
                est = Estimate.of(diffs)
                levels = f"{_level(cols[a], cols[b]):.1f} / {_level(cols[b], cols[a]):.1f}"
                rows.append([name, f"{better} − {worse}", "/".join(setting), paper_effect, est, est.n, levels,
                             verdict(est)])
        if not found:
            rows.append([name, f"{better} − {worse}", part, paper_effect, None, 0, "–", "no data"])
    sil = _silhouettes(res)
    for setting, diffs in sorted(sil.items()):
        est = Estimate.of(diffs, digits=3)
        rows.append([_CLUSTER, _SIL, "/".join(setting), "t-SNE (qualitative)", est, est.n, "–", verdict(est)])
    if not sil:
        rows.append([_CLUSTER, _SIL, "-", "t-SNE (qualitative)", None, 0, "–", "no data"])
    rows.append(["SSPE-ours improves on the previous best (DPVR) on Occlusion LINEMOD",
                 "100 (SSPE-ours / DPVR − 1), %", "-",
                 float(PAPER["claims"]["lmo_gain_over_previous_best_percent"]), None, 0, "–", "no data"])
    notes = ["Effect: mean paired difference over objects x seeds (recall points; silhouette units for "
             "clustering), ± sample std, [95 % t-interval]. 'reproduced' needs the interval above 0.",
             "Levels: the mean recall of each side over the same pairs (better / worse); where both are "
             "near 0 the comparison says little.",
             "Our PVNet is voting + PnP on the same network's vectors, not PVNet's published model.",
             "DPVR is not part of this companion, so its claim has no data."]
    return Table("Claims of the paper", ["claim", "comparison", "setting", "paper effect", "our effect",
                                        "pairs", "levels (%)", "verdict"], rows, notes, show_ci=True)
