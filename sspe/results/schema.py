"""The result-file schema ``"sspe-results/2"``: typed results, validation, atomic writing and loading.

The fields are described in :mod:`sspe.results`; :func:`validate_results` checks them on write
(:func:`write_results`) and on load (:func:`load_results`, :func:`load_results_dir`), which return
typed results: :class:`Evaluation` (methods of :class:`Method`, each a :class:`Summary` and
:class:`ImageRecord` rows) or :class:`StudyResult`, both with :class:`Provenance`. Each has
``from_json`` and ``to_json``, and ``to_json(from_json(d)) == d`` for every valid payload: keys the
schema does not name (a study's timing breakdown, say) are kept in ``extra``.

Version 2 keys RANSAC voting + PnP as :data:`VOTING` (``"voting"``); version 1 keyed it
``"PVNet"``, the name of the variant and of the network too. :func:`upgrade` reads a version-1
payload as version 2 (nothing else changed), so files written before the change load as they are.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from sspe.provenance import atomic_write_json, read_json

__all__ = ["SCHEMA", "KINDS", "VOTING", "upgrade", "validate_results", "write_results", "load_results",
           "load_results_dir", "Summary", "ImageRecord", "Method", "Provenance", "Evaluation", "StudyResult",
           "Result", "from_json", "as_results"]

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
#: The JSON kind of each field annotation of the typed results below (``X | None`` adds None).
_ANNOTATIONS = {"float": _NUM, "int": _INT, "str": _STR, "bool": _BOOL, "dict": _DICT, "tuple": _LIST, "list": _LIST,
                "Summary": _DICT, "Provenance": _DICT}


@functools.cache
def _spec(cls: type, optional: bool) -> dict[str, str]:
    """{key: kind} of the required (``optional=False``) or optional keys of typed result ``cls``,
    read from its fields: the schema is written once, as the dataclasses."""
    out = {}
    for f in dataclasses.fields(cls):
        is_optional = f.default is None or f.default_factory is not dataclasses.MISSING
        if f.name == "extra" or is_optional != optional:
            continue
        kind = _ANNOTATIONS[f.type.removesuffix(" | None")]
        out[f.name] = _OPT_NUM if kind == _NUM and f.type.endswith("| None") and not optional else kind
    return out


def _check(obj: Mapping, cls: type, where: str, src: str) -> None:
    _check_keys(obj, _spec(cls, False), where, src)
    _check_keys(obj, _spec(cls, True), where, src, required=False)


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
    _check(payload, Evaluation if payload["kind"] == "evaluation" else StudyResult, "", source)
    _check(payload["provenance"], Provenance, "provenance", source)
    if payload["provenance"]["wall_time_s"] < 0:
        raise ValueError(f"{source}: bad key 'provenance.wall_time_s': expected >= 0")
    if payload["kind"] == "study":
        return payload
    if not payload["methods"]:
        raise ValueError(f"{source}: bad key 'methods': expected at least one method")
    for name, method in payload["methods"].items():
        where = f"methods.{name}"
        if not isinstance(method, dict):
            raise ValueError(f"{source}: bad key {where!r}: expected dict, got {method!r}")
        _check(method, Method, where, source)
        summary, records = method["summary"], method["per_image"]
        _check(summary, Summary, f"{where}.summary", source)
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
            _check(record, ImageRecord, f"{where}.per_image[{i}]", source)
        if len(records) != summary["n_images"]:
            raise ValueError(f"{source}: bad key '{where}.summary.n_images': {summary['n_images']} but "
                             f"per_image has {len(records)} records")
        n_invalid = sum(not r["valid"] for r in records)
        if n_invalid != summary["n_invalid"]:
            raise ValueError(f"{source}: bad key '{where}.summary.n_invalid': {summary['n_invalid']} but "
                             f"{n_invalid} per_image records are not valid")
    return payload


# --------------------------------------------------------------------------- typed results
class _Record:
    """``from_json`` / ``to_json`` for a frozen dataclass of a JSON object. An optional field (a
    default of None, or a default factory) is not written at its default; ``extra`` keeps the keys
    no field names; a field named in ``_nested`` is built with its class, one of them or, as its
    annotation says, a ``dict`` or a ``tuple`` (a JSON list) of them."""

    _nested: ClassVar[dict] = {}

    @classmethod
    def _fields(cls) -> tuple:
        return tuple(f for f in dataclasses.fields(cls) if f.name != "extra")

    @classmethod
    def from_json(cls, data: Mapping):
        fields = {f.name: f for f in cls._fields()}
        values = {k: cls._convert(fields[k], data[k], "from_json") for k in fields if k in data}
        return cls(**values, extra={k: v for k, v in data.items() if k not in fields})

    @classmethod
    def _convert(cls, f: dataclasses.Field, value, way: str):
        kind = cls._nested.get(f.name)
        if kind is None:
            return value
        one = kind.from_json if way == "from_json" else kind.to_json
        if f.type == "dict":
            return {key: one(v) for key, v in value.items()}
        if f.type == "tuple":
            return (tuple if way == "from_json" else list)(one(v) for v in value)
        return one(value)

    def to_json(self) -> dict:
        out = {}
        for f in self._fields():
            value = getattr(self, f.name)
            if f.default_factory is not dataclasses.MISSING and value == f.default_factory():
                continue
            if f.default is None and value is None:
                continue
            out[f.name] = self._convert(f, value, "to_json")
        return {**out, **self.extra}


@dataclass(frozen=True)
class Summary(_Record):
    """One method's summary: recalls in % (invalid images count as failures), errors over the valid
    images (None when none is valid), seconds per image (None when not measured)."""

    add_recall: float
    proj2d_recall: float | None
    metric: str
    n_images: int
    n_invalid: int
    mean_rot_err_deg: float | None
    mean_trans_err_mm: float | None
    time_per_image_s: float | None
    diameter_mm: float | None = None
    diameter_source: str | None = None
    add_threshold: float | None = None
    proj2d_threshold_px: float | None = None
    ar_mssd: float | None = None
    ar_mspd: float | None = None
    ar_mssd_mspd: float | None = None
    ar_vsd: float | None = None
    ar_bop: float | None = None
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ImageRecord(_Record):
    """One test instance: its ids, the ADD(-S) error used (mm), the 2D projection error (px), the
    rotation (deg) and translation (mm) errors, the translation's parts along and across the viewing
    ray (mm; files written before they were recorded have neither); None where the pose is not valid.
    Files written since the BOP measures were added also hold ``mssd_mm``, ``mspd_px``
    (:mod:`sspe.metrics.bop`), the estimate ``R_est`` (9 numbers, row-major) and ``t_est_mm`` (3),
    and ``score`` (the estimate's confidence); older files have none of them. ``vsd`` (one VSD error
    per tau of ``VSD_TAUS``) where the split has depth images and VSD was computed."""

    scene_id: int
    im_id: int
    gt_id: int
    visib_fract: float | None
    add_error_mm: float | None
    proj2d_px: float | None
    rot_err_deg: float | None
    trans_err_mm: float | None
    valid: bool
    depth_err_mm: float | None = None
    lateral_err_mm: float | None = None
    mssd_mm: float | None = None
    mspd_px: float | None = None
    R_est: list | None = None
    t_est_mm: list | None = None
    score: float | None = None
    vsd: list | None = None
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Method(_Record):
    """One method's result: the summary and one record per test instance."""

    summary: Summary
    per_image: tuple
    extra: dict = field(default_factory=dict)
    _nested: ClassVar[dict] = {"summary": Summary, "per_image": ImageRecord}


@dataclass(frozen=True)
class Provenance(_Record):
    """Where a file came from (:func:`sspe.provenance.provenance`) and how long it took."""

    command: str
    date: str
    wall_time_s: float
    git: dict | None = None
    versions: dict | None = None
    hardware: dict | None = None
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Evaluation(_Record):
    """A trained model (``variant``) on one object's test ``split``: ``methods`` keyed by the
    learned head's name (the variant's) and :data:`VOTING`; ``experiment`` holds what the study that
    wrote it records (empty when none did); ``evaluation`` the test-time settings when recorded
    (``window``: :data:`sspe.evaluate.WINDOWS`)."""

    variant: str
    object: str
    obj_id: int
    dataset: str
    split: str
    seed: int
    config: dict
    methods: dict
    provenance: Provenance
    experiment: dict = field(default_factory=dict)
    evaluation: dict | None = None
    extra: dict = field(default_factory=dict)
    kind: ClassVar[str] = "evaluation"
    _nested: ClassVar[dict] = {"methods": Method, "provenance": Provenance}

    def to_json(self) -> dict:
        return {"schema": SCHEMA, "kind": self.kind, **super().to_json()}


@dataclass(frozen=True)
class StudyResult(_Record):
    """A study's own result (``payload``, the study's keys), optionally for one model and object."""

    study: str
    payload: dict
    config: dict
    provenance: Provenance
    variant: str | None = None
    object: str | None = None
    obj_id: int | None = None
    dataset: str | None = None
    split: str | None = None
    seed: int | None = None
    experiment: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    kind: ClassVar[str] = "study"
    _nested: ClassVar[dict] = {"provenance": Provenance}

    def to_json(self) -> dict:
        return {"schema": SCHEMA, "kind": self.kind, **super().to_json()}


Result = Evaluation | StudyResult


def from_json(payload: Any, source: str = "results") -> Result:
    """The typed result of a payload (validated first; ValueError names ``source`` and the key)."""
    payload = validate_results(payload, source)
    kind = Evaluation if payload["kind"] == "evaluation" else StudyResult
    return kind.from_json({k: v for k, v in payload.items() if k not in ("schema", "kind")})


def write_results(path: str | os.PathLike, payload: Mapping | Result) -> Path:
    """Validate ``payload`` (a JSON object or a typed result) and write it atomically to ``path``
    (JSON). Returns the path."""
    if isinstance(payload, _Record):
        payload = payload.to_json()
    data = json.loads(json.dumps(payload, default=_plain))  # numpy scalars -> plain JSON types
    validate_results(data, str(path))
    return atomic_write_json(path, data)


def _plain(obj):
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")


def load_results(path: str | os.PathLike) -> Result:
    """Read, validate and type one results file (a version-1 file read as version 2,
    :func:`upgrade`); ValueError names the file and the bad key."""
    payload = read_json(path, f"results file {path} does not exist")
    try:
        payload = upgrade(payload)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return from_json(payload, str(path))


def load_results_dir(directory: str | os.PathLike, kind: str | None = None) -> list[Result]:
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
    return [r for r in loaded if kind is None or r.kind == kind]


def as_results(results, kind: str | None = None) -> list[Result]:
    """Typed results from a folder of result files (:func:`load_results_dir`) or an iterable of
    typed results or result payloads (validated and typed, :func:`from_json`), keeping ``kind``
    (``"evaluation"``, ``"study"``; None: all)."""
    if isinstance(results, (str, os.PathLike)):
        return load_results_dir(results, kind)
    if kind is not None and kind not in KINDS:
        raise ValueError(f"expected kind in {KINDS} or None, got {kind!r}")
    if isinstance(results, Mapping):
        raise TypeError("expected a folder or a list of results, got one result payload")
    out = []
    for i, r in enumerate(results):
        if isinstance(r, Mapping):
            r = from_json(r, f"results[{i}]")
        elif not isinstance(r, (Evaluation, StudyResult)):
            raise TypeError(f"results[{i}]: expected a typed result or a result payload, got {type(r).__name__}")
        out.append(r)
    return [r for r in out if kind is None or r.kind == kind]


