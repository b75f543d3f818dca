"""Model files on disk: presets, loading with overrides (``--set``), and the TOML writer."""

from __future__ import annotations

import copy
import dataclasses
import errno
import importlib.resources
import json
import numbers
import re
import tomllib
from collections.abc import Mapping, Sequence
from importlib.resources.abc import Traversable
from os import PathLike
from pathlib import Path
from typing import Any

from vbi_bayes.config.model import Model
from vbi_bayes.config.rules import _TOML_NAME, _type_name, parse_model
from vbi_bayes.errors import ConfigError

#: The folder of the preset model files (``load_model("paper2021")``): the package data of
#: `vbi_bayes.presets`, wherever the package is installed (a `pathlib.Path` there, as for a
#: source checkout).
PRESET_DIR: Traversable = importlib.resources.files("vbi_bayes.presets")


# --------------------------------------------------------------------------- loading


def available_presets() -> tuple[str, ...]:
    """Names of the preset model files (``vbi_bayes/presets/*.toml``)."""
    return tuple(sorted(p.name[: -len(".toml")] for p in PRESET_DIR.iterdir()
                        if p.name.endswith(".toml") and p.is_file()))  # fmt: skip


def _resolve(path_or_preset: str | PathLike[str]) -> Path | Traversable:
    """A bare name (no separator, no .toml suffix) is a preset; anything else a path."""
    text = str(path_or_preset)
    is_preset = isinstance(path_or_preset, str) and not (
        "/" in text or "\\" in text or text.endswith(".toml") or text in ("", ".", "..")
    )
    if not is_preset:
        return Path(path_or_preset)
    path = PRESET_DIR / f"{text}.toml"
    if not path.is_file():
        presets = ", ".join(available_presets()) or "none"
        raise ConfigError(
            f"{text}: unknown preset (available: {presets}); give a path to a .toml file instead"
        )
    return path


def load_model(path_or_preset: str | PathLike[str], overrides: Sequence[str] = ()) -> Model:
    """Load a model file (a path, or a preset name such as ``"paper2021"``), then apply
    ``SECTION.KEY=VALUE`` overrides and validate."""
    path = _resolve(path_or_preset)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: model file not found") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ConfigError(f"{path}: model file is a loop of symbolic links") from None
        raise ConfigError(f"{path}: cannot read model file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: model file is not UTF-8 text: {exc}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: TOML syntax error: {exc}") from None
    return parse_with_overrides(raw, overrides, source=str(path))


def parse_with_overrides(
    raw: Mapping[str, Any], overrides: Sequence[str], source: str = "<string>"
) -> Model:
    """`parse_model` of ``raw`` with ``SECTION.KEY=VALUE`` overrides applied.

    An error caused by an override names the ``--set`` flag (and the file it was applied to),
    not the file alone.
    """
    if isinstance(overrides, str):
        overrides = (overrides,)
    applied = apply_overrides(raw, overrides)  # its errors name their --set flag already
    try:
        return parse_model(applied, source=source)
    except ConfigError as exc:
        culprit = _override_culprit(exc, overrides)
        if culprit is None and overrides and _parses(raw, source):
            # A rule between keys (EI per element after n_elements changed): the file alone is
            # valid, so the overrides of that section, or all of them, are at fault.
            section = getattr(exc, "section", None)
            mine = [o for o in overrides if str(o).split(".")[0].strip() == section]
            culprit = " --set ".join(map(str, mine or overrides))
        if culprit is None:
            raise
        message = str(exc)
        if message.startswith(f"{source}: "):
            message = message[len(source) + 2 :]
        raise ConfigError(f"--set {culprit} (applied to {source}): {message}") from None


def _parses(raw: Mapping[str, Any], source: str) -> bool:
    try:
        parse_model(raw, source)
    except ConfigError:
        return False
    return True


def _override_culprit(exc: ConfigError, overrides: Sequence[str]) -> str | None:
    """The last override that set a section and key that a ConfigError names, else None."""
    section, keys = getattr(exc, "section", None), getattr(exc, "keys", ())
    for item in reversed(list(overrides)):
        path = [p.strip() for p in str(item).partition("=")[0].split(".")]
        if path[0] == section and (not keys or len(path) > 1 and path[1] in keys):
            return str(item)
    return None


#: A bare (unquoted) string value: printable, no quote, no "=", no table or array bracket, no
#: comment (e.g. road.class=B, inference.priors.EI=uniform:0.5:1.5).
_BARE_VALUE = re.compile(r"[^\s\"'=\[\]{}#]+(?: [^\s\"'=\[\]{}#]+)*")


def _parses_as(text: str, parsed: dict[str, Any]) -> bool:
    try:
        return tomllib.loads("v = " + text) == parsed
    except tomllib.TOMLDecodeError:
        return False


def _parse_override_value(text: str, item: str = "") -> Any:
    """Exactly one TOML value (number, bool, list, inline table, quoted string, ...), else
    the text as a bare string. Anything after the value (a newline, a second key, a table
    header, a comment) is a ConfigError naming the ``--set`` flag: one flag sets one key."""
    where = f"--set {item!r}" if item else f"value {text!r}"
    if any(c in text for c in "\n\r\x00") or any(ord(c) < 32 and c != "\t" for c in text):
        raise ConfigError(
            f"{where}: one value expected after '=', found a line break or control character "
            "after it (one --set per key)"
        )
    try:
        parsed = tomllib.loads("v = " + text)
    except tomllib.TOMLDecodeError:
        value = text.strip()
        if not _BARE_VALUE.fullmatch(value):
            raise ConfigError(
                f"{where}: expected one TOML value after '=' (a number, true/false, a quoted "
                f'string, a list or an inline table), got {value!r}; quote a string ("...")'
            ) from None
        return value
    if "#" in text and _parses_as(text.split("#")[0], parsed):
        raise ConfigError(f"{where}: one value expected after '=', found a comment after it")
    if set(parsed) != {"v"}:
        extra = ", ".join(sorted(set(parsed) - {"v"}))
        raise ConfigError(
            f"{where}: one value expected after '=', found more after it ({extra}): one --set "
            "per key"
        )
    return parsed["v"]


def apply_overrides(raw: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """A deep copy of ``raw`` with each ``SECTION.KEY=VALUE`` override applied in order.

    ``KEY`` may itself be dotted (``inference.prior.EI=...``) to reach nested tables.
    """
    result = copy.deepcopy(dict(raw))
    if isinstance(overrides, str):  # a lone string is a common slip: treat it as one override
        overrides = (overrides,)
    for item in overrides:
        name, eq, value = str(item).partition("=")
        path = [p.strip() for p in name.split(".")]
        if not eq or len(path) < 2 or not all(path):
            raise ConfigError(
                f"--set {item!r}: malformed override, expected SECTION.KEY=VALUE (e.g. "
                "road.class=B)"
            )
        table = result
        for depth, part in enumerate(path[:-1]):
            child = table.setdefault(part, {})
            if not isinstance(child, dict):
                where = ".".join(path[: depth + 1])
                raise ConfigError(
                    f"--set {item!r}: malformed override: {where} is a {_type_name(child)}, not a "
                    "table"
                )
            table = child
        table[path[-1]] = _parse_override_value(value, str(item))
    return result


# --------------------------------------------------------------------------- writing


def _section_dict(obj: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.name == "damage":
            if not value:  # an undamaged model writes the TOML it always did
                continue
            value = [dataclasses.asdict(zone) for zone in value]
        if f.name in ("k_rot1", "k_rot2") and value == 0.0:
            continue  # simply supported: the TOML it always was
        if value is None:  # an optional key left out (record_start): TOML has no null
            continue
        if f.name in _SENSOR_FIELDS and value == f.default:
            continue  # no sensor chain: the TOML it always was
        out[_TOML_NAME.get(f.name, f.name)] = list(value) if isinstance(value, tuple) else value
    return out


#: The [measurement] keys of a sensor in physical units, written only when set.
_SENSOR_FIELDS = ("noise_density", "output_rate", "offset", "drift", "quantisation", "noise_stage")


def model_to_dict(model: Model) -> dict[str, Any]:
    """The model as a TOML-shaped dict (``parse_model`` accepts it back)."""
    out: dict[str, Any] = {
        "scenario": _section_dict(model.scenario),
        "vehicle": {"type": model.vehicle.type, **_section_dict(model.vehicle)},
        "bridge": _section_dict(model.bridge),
        "road": _section_dict(model.road),
        "engine": _section_dict(model.engine),
        "measurement": _section_dict(model.measurement),
    }
    if model.inference:
        out["inference"] = copy.deepcopy(model.inference)
    return out


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else json.dumps(key, ensure_ascii=False)


def _toml_value(value: Any, where: str) -> str:
    """One TOML value; floats by repr so that they round-trip exactly."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # JSON escapes are valid TOML escapes
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v, where) for v in value) + "]"
    if isinstance(value, Mapping):  # an inline table (a damage zone)
        items = (f"{_toml_key(k)} = {_toml_value(v, f'{where}.{k}')}" for k, v in value.items())
        return "{" + ", ".join(items) + "}"
    raise ConfigError(f"cannot write {where} to TOML: unsupported {_type_name(value)} {value!r}")


def _emit_table(lines: list[str], name: str, table: Mapping[str, Any]) -> None:
    lines.append(f"[{name}]")
    subtables = []
    for key, value in table.items():
        if isinstance(value, Mapping):
            subtables.append((key, value))
        else:
            lines.append(f"{_toml_key(key)} = {_toml_value(value, f'{name}.{key}')}")
    for key, value in subtables:
        lines.append("")
        _emit_table(lines, f"{name}.{_toml_key(key)}", value)


def model_to_toml(model: Model) -> str:
    """The model as TOML text; ``parse_model(model_to_toml(m))`` equals ``m`` but for source."""
    origin = model.source.replace("\n", " ")
    lines = [f"# vbi_bayes model, written from {origin}"]
    for name, table in model_to_dict(model).items():
        lines.append("")
        _emit_table(lines, _toml_key(name), table)
    return "\n".join(lines) + "\n"
