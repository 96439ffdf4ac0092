"""Settings: one dotted name per setting, declared once with its default, unit and meaning.

A setting is a field of a small frozen dataclass (``TaskConstraints`` for ``tc.*``,
``PhongMaterial`` for ``material.*``, ...) declared with :func:`setting`. The command line
(``--set key=value``), config files (TOML), the app and sweeps all read these declarations, so a
setting's name, default and unit exist in exactly one place.

Examples
--------
>>> values = parse_assignments(["tc.standoff_mm=550", "loop.max_iter=4"])
>>> build("tc", values).standoff_mm
550.0
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import importlib
import math
import tomllib
import typing
from pathlib import Path

from core.errors import InputError

# section prefix -> "module:ClassName"; each class is a frozen dataclass of `setting` fields
SECTIONS = {
    "tc": "core.model.constraints:TaskConstraints",
    "sensor": "core.model.sensor:SensorConfig",
    "material": "core.model.reflectance:PhongMaterial",
    "world": "core.model.world:WorldSettings",
    "plan": "core.planning.initial:PlanSettings",
    "loop": "core.feedback.records:LoopSettings",
    "map": "core.evaluation.error_map:MapSettings",
    "robot": "core.robot.arms:RobotSettings",
    "cell": "core.model.cell:CellSettings",
}


def setting(default, unit: str, meaning: str, *, choices: tuple | None = None):
    """Declare one setting as a dataclass field.

    Parameters
    ----------
    default
        The default value (float, int, str or a tuple of numbers, written AxB or AxBxC).
    unit : str
        Unit shown to the user ("mm", "deg", "px", "" for none).
    meaning : str
        One line saying what the setting does.
    choices : tuple, optional
        Allowed values of a text setting.
    """
    return dataclasses.field(
        default=default, metadata={"unit": unit, "meaning": meaning, "choices": choices}
    )


def need(ok: bool, message: str) -> None:
    """Raise :class:`InputError` with ``message`` unless ``ok``: validation in one line.

    The one idiom of a settings record's ``__post_init__`` (TC, sensor, material, plan, loop,
    map, world, robot, cell): each field's condition stated as what must hold. Code that
    meets bad input elsewhere (a file, a mesh, a command line) raises :class:`InputError`
    where it finds it, with ``from`` the library's error when it translates one; so does a
    :class:`~core.model.viewpoint.Viewpoint`, built by the thousand in the planner's searches, since
    ``need`` formats its message whether or not the check fails.
    """
    if not ok:
        raise InputError(message)


def need_finite(obj, section: str) -> None:
    """Every number (and tuple of numbers) of a settings dataclass must be finite."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        for v in value if isinstance(value, tuple) else (value,):
            if isinstance(v, (str, bool)):
                continue
            need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
                 f"{section}.{f.name} must be a finite number (got {value!r})")


@dataclasses.dataclass(frozen=True)
class Declaration:
    """What the user sees of one setting: ``name`` (dotted), default, unit, meaning, type."""

    name: str
    default: object
    unit: str
    meaning: str
    kind: object
    choices: tuple | None


def section_class(section: str) -> type:
    """The dataclass that holds the settings of ``section`` (e.g. ``"tc"``)."""
    module, cls = SECTIONS[section].split(":")
    return getattr(importlib.import_module(module), cls)


def declarations() -> dict[str, Declaration]:
    """Every setting, by dotted name, in declaration order (a copy of the registry, read
    from the section classes once per process)."""
    return dict(_declared())


@functools.cache
def _declared() -> dict[str, Declaration]:
    out = {}
    for section in SECTIONS:
        cls = section_class(section)
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if "meaning" not in f.metadata:
                continue
            name = f"{section}.{f.name}"
            out[name] = Declaration(
                name, f.default, f.metadata["unit"], f.metadata["meaning"], hints[f.name],
                f.metadata["choices"],
            )
    return out


def format_value(value) -> str:
    """A setting's value as the user types it (tuples as ``AxB`` or ``AxBxC``)."""
    if isinstance(value, tuple):
        return "x".join(format_value(v) for v in value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _parse_number(text, kind, name: str):
    try:
        value = kind(text) if not isinstance(text, bool) else None
    except (TypeError, ValueError):
        value = None
    if value is None or (kind is int and isinstance(text, float) and not text.is_integer()):
        raise InputError(f"{name} must be {'a whole number' if kind is int else 'a number'} "
                         f"(got {text!r}); e.g. --set {name}=...")
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"{name} must be a finite number (got {text!r})")
    return value


def coerce(decl: Declaration, value):
    """Convert ``value`` (text from the command line, or a TOML value) to the setting's type.

    Raises
    ------
    InputError
        If the value cannot be read as the setting's type.
    """
    kind = decl.kind
    if typing.get_origin(kind) is tuple:
        items = typing.get_args(kind)
        parts = value if isinstance(value, (list, tuple)) else str(value).lower().replace(
            "×", "x").replace(",", "x").split("x")
        if len(parts) != len(items):
            count = {2: "two", 3: "three"}.get(len(items), str(len(items)))
            raise InputError(f"{decl.name} takes {count} numbers written "
                             f"{'x'.join('ABC'[:len(items)])}, e.g. "
                             f"{decl.name}={format_value(decl.default)} (got {value!r})")
        return tuple(_parse_number(p, t, decl.name) for p, t in zip(parts, items))
    if kind is bool:
        text = str(value).strip().lower()
        if text not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
            raise InputError(f"{decl.name} is true or false (got {value!r})")
        return text in ("true", "1", "yes", "on")
    if kind is str:
        text = str(value)
        if decl.choices and text not in decl.choices:
            raise InputError(f"{decl.name} must be one of {', '.join(decl.choices)} "
                             f"(got {text!r})")
        return text
    return _parse_number(value, kind, decl.name)


def _lookup(name: str) -> Declaration:
    decls = declarations()
    if name not in decls:
        near = difflib.get_close_matches(name, decls, n=3)
        hint = f"; did you mean {' or '.join(near)}?" if near else \
            "; `python -m core config` lists every setting"
        raise InputError(f"unknown setting {name!r}{hint}")
    return decls[name]


def parse_assignments(items: typing.Iterable[str]) -> dict[str, object]:
    """Read ``key=value`` strings (the CLI's ``--set``) into typed values by dotted name."""
    values = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set takes key=value, e.g. tc.standoff_mm=600 (got {item!r})")
        decl = _lookup(key.strip())
        values[decl.name] = coerce(decl, text.strip())
    return values


def load_config(path: str | Path) -> dict[str, object]:
    """Read a TOML config file (``[tc]`` tables or dotted keys) into typed values by name."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"config file {path} does not exist") from None
    except IsADirectoryError:
        raise InputError(f"config file {path} is a folder; name a TOML file") from None
    except PermissionError:
        raise InputError(f"config file {path} cannot be read (permission denied)") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"config file {path} is not valid TOML: {exc}") from None

    def flatten(tree, prefix=""):
        for key, val in tree.items():
            if isinstance(val, dict):
                yield from flatten(val, f"{prefix}{key}.")
            else:
                yield f"{prefix}{key}", val

    values = {}
    for name, val in flatten(data):
        decl = _lookup(name)
        values[name] = coerce(decl, val)
    return values


def build(section: str, values: dict[str, object] | None = None):
    """The settings dataclass of ``section`` with ``values`` (dotted names) over the defaults.

    Names of other sections in ``values`` are ignored, so one dict can feed every section.
    Validation happens in the dataclass and raises :class:`InputError`.
    """
    values = values or {}
    prefix = section + "."
    kwargs = {k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)}
    return section_class(section)(**kwargs)


@dataclasses.dataclass(frozen=True, eq=False)
class Settings:
    """Every section's record, built from dotted names and checked at once: what the planner,
    the cell and the reports take below the command line and the app, which read the names
    (``--set``, a TOML file, the widgets) and make one with :meth:`of`.

    Attributes
    ----------
    tc : TaskConstraints
    sensor : SensorConfig
    material : PhongMaterial
    world : WorldSettings
    plan : PlanSettings
    loop : LoopSettings
    map : MapSettings
    robot : RobotSettings
    cell : CellSettings
    given : dict
        The dotted names set over the defaults, as they were given: what a report lists and
        a finished plan is named by.

    Examples
    --------
    >>> chosen = Settings.of(parse_assignments(["tc.standoff_mm=550"]))
    >>> chosen.tc.standoff_mm, chosen.loop == Settings.of().loop
    (550.0, True)
    >>> chosen.but({"loop.max_iter": 2}).given
    {'tc.standoff_mm': 550.0, 'loop.max_iter': 2}
    """

    # the sections' classes (SECTIONS) each import this module's `setting`; the annotations
    # name them without importing them
    tc: TaskConstraints
    sensor: SensorConfig
    material: PhongMaterial
    world: WorldSettings
    plan: PlanSettings
    loop: LoopSettings
    map: MapSettings
    robot: RobotSettings
    cell: CellSettings
    given: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def of(cls, values: typing.Mapping[str, object] | None = None) -> Settings:
        """The records of ``values`` (dotted names, typed) over the defaults; names of no
        section are ignored, as :func:`build` ignores them.

        Raises
        ------
        InputError
            A value some section's record refuses.
        """
        given = dict(values or {})
        return cls(**{section: build(section, given) for section in SECTIONS}, given=given)

    def but(self, values: typing.Mapping[str, object]) -> Settings:
        """These settings with ``values`` (dotted names) set over them."""
        return Settings.of({**self.given, **values})


def as_dict(obj) -> dict[str, object]:
    """The settings of one dataclass instance by dotted name (inverse of :func:`build`)."""
    section = next(s for s in SECTIONS if isinstance(obj, section_class(s)))
    return {f"{section}.{f.name}": getattr(obj, f.name) for f in dataclasses.fields(obj)
            if "meaning" in f.metadata}


def config_markdown() -> str:
    """Every setting as Markdown, a table per section (name, default, unit, meaning) under a
    heading with the section's record: docs/settings.md's tables, ``config --markdown``.

    >>> print(config_markdown().splitlines()[0])
    ## `tc.*`: TaskConstraints
    """
    parts = []
    for section in SECTIONS:
        cls = section_class(section)
        summary = (cls.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")
        rows = [d for d in declarations().values() if d.name.startswith(section + ".")]
        parts.append("\n".join(
            [f"## `{section}.*`: {cls.__name__}", "", summary, "",
             "| setting | default | unit | meaning |", "|---|---|---|---|"]
            + [f"| `{d.name}` | {format_value(d.default)} | {d.unit} | "
               f"{d.meaning.replace('|', chr(92) + '|')} |" for d in rows]))
    return "\n\n".join(parts)


def config_table() -> str:
    """Every setting as an aligned text table: name, default, unit, meaning."""
    rows = [(d.name, format_value(d.default), d.unit, d.meaning) for d in declarations().values()]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = [f"{'setting':<{widths[0]}}  {'default':<{widths[1]}}  {'unit':<{widths[2]}}  meaning"]
    lines += [f"{n:<{widths[0]}}  {v:<{widths[1]}}  {u:<{widths[2]}}  {m}" for n, v, u, m in rows]
    return "\n".join(lines)
