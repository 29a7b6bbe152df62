"""The result-file schema ``"sspe-results/2"``: validation, atomic writing and loading.

The fields are described in :mod:`sspe.results`; :func:`validate_results` checks them on write
(:func:`write_results`) and on load (:func:`load_results`, :func:`load_results_dir`).

Version 2 keys RANSAC voting + PnP as :data:`VOTING` (``"voting"``); version 1 keyed it
``"PVNet"``, the name of the variant and of the network too. :func:`upgrade` reads a version-1
payload as version 2 (nothing else changed), so files written before the change load as they are.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sspe.provenance import atomic_write_json, read_json

__all__ = ["SCHEMA", "KINDS", "VOTING", "upgrade", "validate_results", "write_results", "load_results",
           "load_results_dir"]

SCHEMA = "sspe-results/2"
KINDS = ("evaluation", "study")
#: The method key of RANSAC voting + PnP on the same network's (or simulator's) vectors.
VOTING = "voting"
#: The schema before :data:`VOTING` (its voting method was keyed ``"PVNet"``).
SCHEMA_1 = "sspe-results/1"


def upgrade(payload: Any) -> Any:
    """A version-1 payload as version 2: the method ``"PVNet"`` renamed :data:`VOTING` (a new
    dict; the values are shared). Anything else is returned as it is, for validation to judge."""
    if not isinstance(payload, dict) or payload.get("schema") != SCHEMA_1:
        return payload
    out = dict(payload, schema=SCHEMA)
    methods = payload.get("methods")
    if isinstance(methods, dict) and "PVNet" in methods:
        if VOTING in methods:
            raise ValueError(f"a {SCHEMA_1} payload with both 'PVNet' and {VOTING!r} methods")
        out["methods"] = {VOTING if name == "PVNet" else name: m for name, m in methods.items()}
    return out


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
        hint = " (load_results reads it as the current version)" if payload.get("schema") == SCHEMA_1 else ""
        raise ValueError(f"{source}: bad key 'schema': expected {SCHEMA!r}, got {payload.get('schema')!r}{hint}")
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
    """Read and validate one results file (a version-1 file read as version 2, :func:`upgrade`);
    ValueError names the file and the bad key."""
    payload = read_json(path, f"results file {path} does not exist")
    try:
        payload = upgrade(payload)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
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


