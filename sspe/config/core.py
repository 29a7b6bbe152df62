"""A run's :class:`Config` (the variant, the preset and the four sections), its JSON round trip,
overrides (``--set section.field=value``, typed against the field) and :func:`make_config`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
from dataclasses import dataclass, field
from typing import Any

from sspe.scale.training import PRESETS
from sspe.config.sections import AugmentConfig, LossConfig, ModelConfig, TrainConfig
from sspe.config.variants import VARIANTS, apply_variant

__all__ = ["Config", "flat_config", "parse_override", "apply_overrides", "make_config", "preset", "variant"]

_SECTIONS = {"model": ModelConfig, "loss": LossConfig, "augment": AugmentConfig, "train": TrainConfig}


def _kinds(annotation: Any) -> list[str]:
    """``"int | None"`` -> ``["int", "None"]`` (the fields' annotations are strings here)."""
    return [k.strip() for k in str(annotation).split("|")]


_EXPECTED = {"bool": "true or false", "int": "an int", "float": "a finite number", "str": "a str",
             "tuple": "a list", "None": "null"}


def _coerce_one(kind: str, value: Any, default: Any) -> tuple[bool, Any]:
    """(whether ``value`` is of ``kind``, the value converted); bools are not numbers here."""
    is_bool = isinstance(value, bool) or type(value).__name__ == "bool_"  # numpy's bool too
    if kind == "None":
        return value is None, None
    if kind == "bool":
        return is_bool, bool(value) if is_bool else value
    if kind == "int":
        ok = isinstance(value, numbers.Integral) and not is_bool
        return ok, int(value) if ok else value
    if kind == "float":
        ok = isinstance(value, numbers.Real) and not is_bool and math.isfinite(float(value))
        return ok, float(value) if ok else value
    if kind == "str":
        return isinstance(value, str), value
    if kind == "tuple":
        if not isinstance(value, (list, tuple)):
            return False, value
        # elements: of the default's element type where the default has one (ints, or numbers)
        element = {type(v) for v in default} if isinstance(default, tuple) and default else set()
        if element == {int}:
            ok = all(_coerce_one("int", v, None)[0] for v in value)
            return ok, tuple(int(v) for v in value) if ok else value
        if element <= {int, float} and float in element:
            ok = all(_coerce_one("float", v, None)[0] for v in value)
            return ok, tuple(float(v) for v in value) if ok else value
        return True, tuple(value)
    return True, value  # an annotation this parser does not know: left to __post_init__


def _coerce(where: str, annotation: Any, value: Any, default: Any) -> Any:
    """``value`` as the field's declared type (ints become floats for float fields, lists tuples).

    Raises:
        ValueError: naming the field, the expected type and the value.
    """
    kinds = _kinds(annotation)
    for kind in kinds:
        ok, converted = _coerce_one(kind, value, default)
        if ok:
            return converted
    if isinstance(default, tuple) and default and isinstance(value, (list, tuple)):
        what = "ints" if all(type(v) is int for v in default) else "finite numbers"
        expected = f"a list of {what}"
    else:
        expected = " or ".join(_EXPECTED.get(k, k) for k in kinds)
    raise ValueError(f"expected {where} {expected}, got {value!r}")


def _section_from_dict(cls: type, values: dict, where: str):
    """Build a section dataclass from a JSON-like dict, each value parsed against its field's type
    (``bool``, ``int``, finite ``float``, ``str``, ``tuple``, ``... | None``)."""
    if not isinstance(values, dict):
        raise ValueError(f"expected a dict for {where}, got {type(values).__name__}")
    defaults = cls()
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"unknown field(s) {unknown} in {where}; valid fields: {list(fields)}")
    kwargs = {key: _coerce(f"{where}.{key}", fields[key].type, value, getattr(defaults, key))
              for key, value in values.items()}
    return dataclasses.replace(defaults, **kwargs)


def parse_overrides(items: list[str], allowed: tuple[str, ...] | None = None) -> dict:
    """``["train.lr=0.01", "train.input_size=[96, 96]"]`` -> ``{"train.lr": 0.01, "train.input_size":
    (96, 96)}``, each value parsed against its field's type (:func:`sspe.config.parse_override`).

    ``allowed``: the only keys that may be set (the test-time settings of an exported model, say);
    None allows every field.

    Raises:
        ValueError: an item that is not ``KEY=VALUE``, a key outside ``allowed``, or a bad value.
    """
    out = {}
    for item in items:
        key, eq, raw = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ValueError(f"expected --set KEY=VALUE (e.g. train.batch_size=16), got {item!r}")
        if allowed is not None and key not in allowed:
            raise ValueError(f"--set {key}: only the test-time settings {list(allowed)} may change")
        out[key] = parse_override(key, raw)
    return out


def parse_override(key: str, text: str) -> Any:
    """The value of ``--set KEY=TEXT``, parsed against the type of the field ``KEY`` names.

    ``TEXT`` is JSON (``true``, ``16``, ``1e-3``, ``[96, 96]``, ``null``); for a ``str`` field it may
    also be the bare text (``loss.mining=random``). NaN and infinities are refused.

    >>> parse_override("train.lr", "1e-3"), parse_override("loss.mining", "random")
    (0.001, 'random')
    >>> parse_override("train.batch_size", "true")
    Traceback (most recent call last):
    ...
    ValueError: --set train.batch_size=true: expected train.batch_size an int, got True

    Raises:
        ValueError: an unknown section or field, or a value of another type, naming both.
    """
    section, dot, name = key.partition(".")
    if not dot or section not in _SECTIONS:
        raise ValueError(f"unknown override {key!r}; expected 'section.field' with a section of {list(_SECTIONS)}")
    fields = {f.name: f for f in dataclasses.fields(_SECTIONS[section])}
    if name not in fields:
        raise ValueError(f"unknown field(s) {[name]} in {section}; valid fields: {list(fields)}")
    kinds = _kinds(fields[name].type)
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text
    if "str" in kinds and not isinstance(value, str) and not (value is None and "None" in kinds):
        value = text  # a str field takes the text as it is (split=123 is the split "123")
    try:
        return _coerce(key, fields[name].type, value, getattr(_SECTIONS[section](), name))
    except ValueError as err:
        raise ValueError(f"--set {key}={text}: {err}") from None


@dataclass(frozen=True)
class Config:
    """One run: the variant and preset it came from, and the four sections."""

    variant: str = "SSPE-ours"
    preset: str = "paper"
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        """JSON-able nested dict (tuples become lists); inverse of :meth:`from_dict`."""

        def plain(value):
            if isinstance(value, (tuple, list)):
                return [plain(v) for v in value]
            return value

        out: dict[str, Any] = {"variant": self.variant, "preset": self.preset}
        for name in _SECTIONS:
            section = getattr(self, name)
            out[name] = {f.name: plain(getattr(section, f.name)) for f in dataclasses.fields(section)}
        return out

    @classmethod
    def from_dict(cls, values: dict) -> "Config":
        """Rebuild a config written by :meth:`to_dict` (a checkpoint's or a result file's)."""
        if not isinstance(values, dict):
            raise ValueError(f"expected a dict, got {type(values).__name__}")
        allowed = ["variant", "preset", *_SECTIONS]
        unknown = sorted(set(values) - set(allowed))
        if unknown:
            raise ValueError(f"unknown key(s) {unknown} in config dict; valid keys: {allowed}")
        sections = {name: _section_from_dict(sec, values.get(name, {}), name) for name, sec in _SECTIONS.items()}
        return cls(variant=values.get("variant", "SSPE-ours"), preset=values.get("preset", "paper"), **sections)


def flat_config(config: dict) -> dict:
    """``{"train.lr": 0.001, ...}``: the fields of a :meth:`Config.to_dict` (or of section overrides
    such as those of :data:`sspe.config.HEADS`), keyed as ``--set`` names them."""
    return {f"{section}.{key}": value for section, values in config.items() if isinstance(values, dict)
            for key, value in values.items()}


def variant(name: str) -> Config:
    """The paper-scale config of a variant of Table 2 (``preset="paper"``)."""
    return make_config(name, preset="paper")


def preset(name: str) -> Config:
    """The SSPE-ours config at scale ``name`` (a key of :data:`PRESETS`: ``"tiny"``, ``"cpu"``, ...)."""
    return make_config("SSPE-ours", preset=name)


def apply_overrides(config: Config, overrides: dict[str, Any]) -> Config:
    """Apply ``{"train.batch_size": 4}`` style and ``{"train": {...}}`` style overrides."""
    per_section: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        if key in _SECTIONS and isinstance(value, dict):
            per_section.setdefault(key, {}).update(value)
            continue
        section, dot, name = key.partition(".")
        if not dot or section not in _SECTIONS:
            raise ValueError(
                f"unknown override {key!r}; expected 'section.field' or a dict for one of {list(_SECTIONS)}"
            )
        per_section.setdefault(section, {})[name] = value
    changes = {}
    for section, values in per_section.items():
        current = dataclasses.asdict(getattr(config, section))
        names = list(current)
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise ValueError(f"unknown field(s) {unknown} in {section}; valid fields: {names}")
        changes[section] = _section_from_dict(_SECTIONS[section], {**current, **values}, section)
    return dataclasses.replace(config, **changes)


def make_config(variant: str, preset: str = "tiny", **overrides: Any) -> Config:
    """Config of a variant at a preset scale, with optional overrides.

    Args:
        variant: a row of :data:`VARIANTS` (``"SSPE-ours"``, ``"PVNet"``, ...).
        preset: a key of :data:`PRESETS` (``"tiny"``, ``"cpu"``, ``"cpu-e2e"``, ``"paper"``).
        **overrides: dotted keys (``**{"train.batch_size": 4}``) or one dict per section
            (``train={"batch_size": 4}``), applied after the preset and the variant.

    Returns:
        The frozen :class:`Config`.
    """
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid presets: {list(PRESETS)}")
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; valid variants: {list(VARIANTS)}")
    base = apply_overrides(Config(variant=variant, preset=preset), PRESETS[preset])
    return apply_overrides(apply_variant(base, variant), overrides)
