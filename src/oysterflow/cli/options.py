"""Command-line options generated from the settings dataclasses.

A setting has one name from the workflow config through the option to the
dataclass field: field ``poisson_trim`` of :class:`oysterflow.clean.Cleaning`
(config key ``cleaning: poisson_trim``) is the option ``--poisson-trim``. The
option takes its type and choices from the field's annotation (a ``Literal``
gives the choices), its default from the field and its help from the first
sentence of the field's entry in the class's ``Attributes`` section. Fields
named in the class's ``INTERNAL`` are not options (nor config keys).
The options of the workflow config's top-level keys (``layer``,
``id_field``, ``points_crs``) are here too, so that every command spells
them the same way.

Examples
--------
>>> import argparse
>>> from oysterflow.lift import Lifting
>>> parser = argparse.ArgumentParser()
>>> add_settings(parser, Lifting, "the lift")
>>> settings(parser.parse_args(["--step", "0.02"]), Lifting)
Lifting(step=0.02, corridor=0.01, jump=0.01, window=5, min_points=10, rim=0.002)
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing

from oysterflow.errors import OysterflowError

LONG = 100  # characters of help beyond which a sentence is cut at its first colon


def flag(name: str) -> str:
    """The option of a setting: ``poisson_trim`` -> ``--poisson-trim``."""
    return "--" + name.replace("_", "-")


def setting_fields(cls) -> list[dataclasses.Field]:
    """The fields of a settings dataclass that are options (not ``INTERNAL``)."""
    internal = set(getattr(cls, "INTERNAL", ()))
    return [f for f in dataclasses.fields(cls) if f.name not in internal and f.init]


def field_help(cls) -> dict[str, str]:
    """Field name -> the first sentence of its entry under ``Attributes`` in the
    numpy-style docstring of ``cls`` (entries such as ``a, b : float`` name
    several fields)."""
    doc = (cls.__doc__ or "").expandtabs()
    section = re.search(r"^\s*Attributes\n\s*-+\n(.*?)(?:\n\s*\n\s*[A-Z]\w+\n\s*-+\n|\Z)",
                        doc, re.S | re.M)
    helps: dict[str, str] = {}
    if section is None:
        return helps
    names, text = [], []
    for line in section.group(1).splitlines() + [""]:
        entry = re.match(r"^ {0,4}(\w+(?:, \w+)*) :", line)
        if entry or not line.strip():
            helps.update(dict.fromkeys(names, _first_sentence(" ".join(text))))
            if entry:
                names, text = entry.group(1).split(", "), []
            elif names and text:
                names, text = [], []
        elif names:
            text.append(line.strip())
    return helps


def _first_sentence(text: str) -> str:
    """The first sentence of a docstring entry, without its markup; a long one
    up to its first colon or semicolon."""
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", text.strip()).replace("``", "")
    sentence = re.split(r"(?<=\.)\s+(?=[A-Z(])", text)[0].rstrip(".")
    if len(sentence) > LONG:
        sentence = re.split(r"[;:]\s", sentence)[0]
    return sentence[:1].lower() + sentence[1:] if sentence[1:2].islower() else sentence


def _kind(annotation):
    """(type, choices) of a field's annotation: int, float, str, a Literal, or
    one of them or None."""
    args = typing.get_args(annotation)
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        (annotation,) = [a for a in args if a is not type(None)]
        return _kind(annotation)
    if typing.get_origin(annotation) is typing.Literal:
        return type(args[0]), args
    if annotation in (int, float, str):
        return annotation, None
    raise TypeError(f"no option for a setting of type {annotation!r}")


def add_settings(parser, cls, title: str, *, defaults=None, unset: bool = False) -> None:
    """Add the fields of the settings dataclass ``cls`` to ``parser`` as options,
    in an argument group named ``title``.

    Parameters
    ----------
    defaults : instance of ``cls``, optional
        Whose values are the defaults (for fields without one of their own).
    unset : bool
        Options default to None (the help still names the default), so that
        another source (e.g. a YAML file) can fill in what is not given.
    """
    group = parser.add_argument_group(title)
    hints = typing.get_type_hints(cls)
    helps = field_help(cls)
    for f in setting_fields(cls):
        kind, choices = _kind(hints[f.name])
        default = getattr(defaults, f.name) if defaults is not None else f.default
        if default is dataclasses.MISSING:
            default = None
        shown = "" if default is None else f" (default: {default})"
        group.add_argument(flag(f.name), dest=f.name, type=kind, choices=choices,
                           default=None if unset else default,
                           help=(helps.get(f.name, "") + shown).replace("%", "%%"))


def settings(args, cls):
    """``cls`` from the options :func:`add_settings` added; None values are left
    to the dataclass's defaults. A refused value is an
    :class:`~oysterflow.errors.OysterflowError`."""
    given = {f.name: getattr(args, f.name) for f in setting_fields(cls)}
    given = {k: v for k, v in given.items() if v is not None}
    try:
        return cls(**given)
    except ValueError as exc:
        raise OysterflowError(str(exc)) from None


def add_outline_options(parser, of: str = "the outline file") -> None:
    """``--layer`` and ``--id-field`` (config keys ``layer``, ``id_field``)."""
    parser.add_argument("--layer", default=None, help=f"layer of {of} (default: the first)")
    parser.add_argument("--id-field", default=None,
                        help=f"id field of {of} (default: shell_id, id or fid)")


def add_points_crs(parser) -> None:
    """``--points-crs`` (config key ``points_crs``, docs/pointcloud.md)."""
    from oysterflow.pointcloud.crs import CRS_MODES

    parser.add_argument("--points-crs", choices=CRS_MODES, default="check",
                        help="how the cloud's CRS must relate to the outlines': check = a "
                        "mismatch is an error, transform = reproject the points, ignore = "
                        "trust the coordinates (default: %(default)s)")


def add_tile_arguments(parser, points: bool = True):
    """The tile and its inputs (``oysterflow tile``, ``clip`` and ``lift``); ``points``:
    its points too."""
    parser.add_argument("tile", help="tile id (a value of the index's 'tile' column)")
    parser.add_argument("--tiles", required=True, help="tile index from `oysterflow tiles`")
    parser.add_argument("--outlines", required=True, help="the outline file the index was made of")
    add_outline_options(parser)
    if points:
        parser.add_argument("--points", nargs="+", required=True,
                            help="the tile's points: the .cells parts of the point store "
                            "(`oysterflow partition`), a .xyz file from `oysterflow tile-points`, "
                            "or LAS/LAZ/COPC files (COPC is read by the tile's halo bounds)")
        add_points_crs(parser)
