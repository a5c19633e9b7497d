"""Parameter sets as text: TOML files in and out (with their ``[meta]`` provenance
table), the ``--set section.key=VALUE`` assignments, the shipped presets and
:func:`default_preset`.

A file is read over a base set (missing entries from it), each value checked against the
physical range of a lab rig (:func:`~.param_checks.check_physical`) and then by the model
(:class:`~.params.Params`); every error names the file, the parameter or ``meta.<field>``,
the value and what was expected.  :func:`to_toml` writes a set back with units as
comments and marks "(fitted, +/- s)" / "(a guess)".
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, Iterable, Mapping

from ..errors import ParameterError
from .param_checks import check_physical, suggest, unknown_parameter
from .params import SCHEMA_VERSIONS, SECTIONS, Params, Provenance, all_names, field_of

#: The ``[meta]`` table, schema 1: field -> (TOML type, meaning).  Only ``schema`` is
#: required; an unknown field is an error (a new field is a new schema version).
META_SCHEMA: dict[str, tuple[str, str]] = {
    "schema": ("integer", f"version of this table's layout (supported: {', '.join(map(str, SCHEMA_VERSIONS))})"),
    "source": ("string", "free text: what produced the set (e.g. the fit and how it ended)"),
    "date": ("string or TOML date/date-time", "when the set was produced, ISO 8601 (e.g. 2026-12-15)"),
    "package_version": ("string", "pendulum_twin.__version__ of the code that produced it"),
    "recordings": ("array of strings", "file names of the recordings the values were fitted to"),
    "fitted": ("array of strings", ("names determined from the data: section.key, or a combination of "
                                    "COMBINATIONS (pendulum.equivalent_length sets length and inertia)")),
    "sigma": ("table of name = number", ("1-sigma uncertainty of fitted names (keys quoted: \"cart.mass\" = 0.057; "
                                        "nan: not determined)")),
}


def meta_from_table(table: Any, where: str = "") -> Provenance:
    """A ``[meta]`` table as parsed by tomllib -> Provenance; errors name ``where`` and the field."""
    if not isinstance(table, Mapping):
        raise ParameterError(f"{where}meta = {table!r}: expected a table ([meta])")
    unknown = [k for k in table if k not in META_SCHEMA]
    if unknown:
        raise ParameterError(f"{where}meta.{unknown[0]}: unknown field{suggest(unknown[0], META_SCHEMA)} "
                             f"(schema {SCHEMA_VERSIONS[-1]} has {', '.join(META_SCHEMA)})")
    if "schema" not in table:
        raise ParameterError(f"{where}meta.schema: missing; the [meta] table must give its schema version "
                             f"(supported: {', '.join(map(str, SCHEMA_VERSIONS))})")
    kwargs = dict(table)
    obj = object.__new__(Provenance)
    for f in dataclasses.fields(Provenance):
        object.__setattr__(obj, f.name, kwargs.get(f.name, f.default))
    obj._check(where)
    return obj


def meta_to_toml(meta: Provenance) -> str:
    """The ``[meta]`` table (and ``[meta.sigma]``) of ``meta``; :func:`meta_from_table` reads it back."""
    lines = ["[meta]", f"schema = {meta.schema}", f"source = {_toml_str(meta.source)}",
             f"date = {_toml_str(meta.date)}", f"package_version = {_toml_str(meta.package_version)}",
             "recordings = " + _toml_list(meta.recordings), "fitted = " + _toml_list(meta.fitted)]
    if meta.sigma:
        lines += ["", "[meta.sigma]  # 1 sigma of the fitted names"]
        lines += [f"{_toml_str(n)} = {v!r}" for n, v in meta.sigma]
    return "\n".join(lines) + "\n"


def _toml_str(text: str) -> str:
    """A TOML basic string."""
    esc = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}
    return '"' + "".join(esc.get(c) or (f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F else c)
                         for c in text) + '"'


def _toml_list(items: Iterable[str]) -> str:
    items = list(items)
    if len(items) <= 2:
        return "[" + ", ".join(map(_toml_str, items)) + "]"
    return "[\n" + "".join(f"    {_toml_str(i)},\n" for i in items) + "]"


def mark(params: Params, name: str, fitted: Iterable[str] = ()) -> str:
    """What ``to_toml`` writes after a value's comment: "(fitted, +/- s)" for a value
    ``meta`` lists as fitted (with its 1-sigma, or that of the combination that set
    it), "(fitted)" for one in ``fitted`` alone, "(a guess)" for :meth:`~.params.Params.is_guess`."""
    through = params.meta.fitted_through(name) if params.meta is not None else None
    if through is not None:
        sd = params.meta.sigma_of(through)
        pm = ("" if sd is None else ", sigma not determined" if math.isnan(sd) else f", +/- {sd:.2g}")
        if through == name:
            return f" (fitted{pm})"
        value = params.equivalent_length if through == "pendulum.equivalent_length" else math.nan
        return f" (fitted through {through} = {value:.6g}{pm})"
    if name in fitted:
        return " (fitted)"
    return " (a guess)" if params.is_guess(name) else ""


def to_toml(params: Params, header: str = "", fitted: tuple[str, ...] = ()) -> str:
    """The whole set as TOML with units as comments, and ``meta`` as a ``[meta]`` table
    (before the parameters) if set; round-trips through :func:`pendulum_twin.sim.param_file.load_params`.

    fitted: ``section.key`` names determined from data (beside ``meta.fitted``),
    marked "(fitted)"; see :func:`mark` for the marks.
    """
    fitted = tuple(fitted)
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    if params.meta is not None:
        lines += ([""] if lines else []) + meta_to_toml(params.meta).splitlines()
    for s, cls in SECTIONS.items():
        lines.append(f"\n[{s}]" if lines else f"[{s}]")
        for f in dataclasses.fields(cls):
            value = getattr(getattr(params, s), f.name)
            note = mark(params, f"{s}.{f.name}", fitted)
            lines.append(f"{f.name} = {value!r}  # {f.metadata['unit']}: {f.metadata['doc']}{note}")
    return "\n".join(lines) + "\n"


def save(params: Params, path: str | Path, header: str = "", fitted: tuple[str, ...] = ()) -> None:
    """Write :func:`to_toml` to ``path`` (the commands write through
    ``pendulum_twin.outputs.atomic_write``)."""
    Path(path).write_text(to_toml(params, header, fitted))


def from_mapping(data: Mapping[str, Any], base: Params | None = None, where: str = "") -> Params:
    """Params from nested ``{section: {key: value}}`` (e.g. parsed TOML) over ``base``.

    A ``meta`` table becomes the result's :class:`Provenance`; without one the result
    keeps ``base.meta`` (minus the fitted names the data change)."""
    flat: dict[str, Any] = {}
    meta = None
    for section, table in data.items():
        if section == "meta":
            meta = meta_from_table(table, where)
            continue
        if not isinstance(table, Mapping):
            raise unknown_parameter(section, all_names(), where)
        for key, value in table.items():
            Params._split(f"{section}.{key}", where)
            if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                check_physical(f"{section}.{key}", value, field_of(f"{section}.{key}").metadata["unit"], where)
            flat[f"{section}.{key}"] = value
    base = base or Params()
    try:
        out = base.replace(flat)
    except ParameterError as exc:
        raise ParameterError(f"{where}{exc}") from None
    return out.with_meta(meta) if meta is not None else out


def parse_toml(text: str, where: str) -> dict:
    """The tables of a parameter file's TOML text (``where``: the file, for the message).

    Reading the file is the caller's: a user's file through the checked reader
    (:func:`pendulum_twin.sim.param_file.load_params`), a shipped preset directly."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{where}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ParameterError(f"{where}: not valid TOML: nested too deeply") from None


def from_toml(text: str, base: Params | None = None, where: str = "") -> tuple[Params, list[str]]:
    """Params from a parameter file's text over ``base`` (the lab1 values if None), and the
    ``section.key`` names the text did not give (taken from ``base``), in file order.

    Its ``[meta]`` table (optional) becomes ``.meta`` (:class:`Provenance`); a bad field
    or an unknown schema version is a :class:`ParameterError` naming ``where`` and the field."""
    data = parse_toml(text, where)
    given = {f"{s}.{k}" for s, t in data.items() if s != "meta" and isinstance(t, Mapping) for k in t}
    params = from_mapping(data, base, where=f"{where}: ")
    return params, [n for n in all_names() if n not in given]


def parse_assignments(items: Iterable[str]) -> dict[str, float]:
    """``["cart.mass=0.6", ...]`` (the ``--set`` option) -> ``{"cart.mass": 0.6}``."""
    out: dict[str, float] = {}
    for item in items:
        name, eq, value = item.partition("=")
        name = name.strip()
        if not eq:
            raise ParameterError(f"assignments: '{item}': expected section.key=VALUE", argument="assignments")
        try:
            Params._split(name, where=f"assignments: '{item}': ")
        except ParameterError as exc:
            raise ParameterError(str(exc), argument="assignments") from None
        try:
            out[name] = float(value)
            if not math.isfinite(out[name]):
                raise ValueError(value)
        except ValueError:
            raise ParameterError(f"assignments: '{item}': value '{value}' is not a finite number",
                                 argument="assignments") from None
    return out


_PRESET_DIR = Path(__file__).resolve().parent.parent / "presets"


def default_preset() -> str:
    """The preset used wherever the user does not choose: ``"rig"`` (the calibrated twin of
    the real rig) if it ships, else ``"lab1"``."""
    return "rig" if "rig" in preset_names() else "lab1"


def preset_names() -> list[str]:
    return ["lab1"] + sorted(p.stem for p in _PRESET_DIR.glob("*.toml"))


def preset(name: str = "lab1") -> Params:
    """A named parameter set.

    ``lab1``: the Lab-1 document's values where it has them (pendulum length 0.35 m, pulley
    radius 0.05 m, the motor constants k = 0.0174 N m/A, R = 8.18 ohm, J = 8.5075e-6 kg m^2,
    B_v = 1.5e-8 N m s/rad, a 12 V supply); documented physical guesses elsewhere (the
    fields marked "a guess" in ``pendulum-twin params``); ``meta`` None. Other presets
    (``rig``, the calibration of the real rig) are TOML files shipped in
    ``pendulum_twin/presets``, with their provenance in ``[meta]``.
    """
    if name == "lab1":
        return Params()
    if not isinstance(name, str) or not name or "/" in name or "\\" in name or name.startswith("."):
        raise ParameterError(f"preset: {name!r}: unknown preset; available: {', '.join(preset_names())}",
                             argument="preset")
    path = _PRESET_DIR / f"{name}.toml"
    if not path.exists():
        raise ParameterError(f"preset: unknown preset '{name}'; available: {', '.join(preset_names())}",
                             argument="preset")
    # a file the package ships: read as it is (a user's file goes through inputs.read_text)
    return from_toml(path.read_text(encoding="utf-8"), Params(), str(path))[0]
