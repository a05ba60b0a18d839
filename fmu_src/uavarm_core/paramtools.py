"""Helpers that turn nested parameter dataclasses into flat, dotted FMU names.

Every parameter of the kit lives in a dataclass field whose metadata carries its unit and
description. Nesting gives the structured FMI name: ``PlantParams.body.I.xx`` becomes
``body.I.xx``. FMU variables, the modelDescription units and the README tables are all
generated from these fields, so a default is written down exactly once.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Iterator


class ParameterError(ValueError):
    """A parameter value that makes no physical sense; the message names the parameter."""


def param(default: Any, unit: str, description: str, **extra: Any) -> Any:
    """Declare a dataclass field with its unit and description.

    Parameters
    ----------
    default : float, int or str
        Default value.
    unit : str
        SI unit as written in the modelDescription (``"m"``, ``"kg.m2"``, ``"1"`` for none).
    description : str
        One line for the modelDescription and the README tables.
    """
    meta = {"unit": unit, "description": description, **extra}
    return field(default=default, metadata=meta)


def group(factory: Any) -> Any:
    """Declare a nested parameter group (a dataclass instance with its own defaults)."""
    return field(default_factory=factory)


def vector(name: str, keys: tuple[str, ...], defaults: tuple[float, ...], unit: str, what: str,
           module: str) -> type:
    """A small parameter dataclass of scalar components, e.g. ``x, y, z`` of one vector.

    Parameters
    ----------
    name : str
        The class name.
    keys, defaults : tuple
        The component names and their default values.
    unit, what : str
        The unit and the description of every component (``"<what>, <key> component"`` when
        there is more than one).
    module : str
        The defining module's ``__name__``: the class is given that module path so that
        parameter trees can be pickled (a sweep sends them to worker processes).
    """
    fields = [(k, float, param(float(d), unit, f"{what}, {k} component" if len(keys) > 1 else what))
              for k, d in zip(keys, defaults)]
    # A docstring of its own: otherwise the dataclass builds one from its signature.
    cls = dataclasses.make_dataclass(name, fields, namespace={"__doc__": f"{what} ({', '.join(keys)})."})
    cls.__module__ = module
    cls.__qualname__ = name
    return cls


@dataclass(frozen=True)
class ParamInfo:
    """One flattened parameter: dotted name, value, unit, description and Python type."""

    name: str
    value: Any
    unit: str
    description: str
    type: type


def iter_params(obj: Any, prefix: str = "") -> Iterator[ParamInfo]:
    """Yield every leaf parameter of a nested parameter dataclass, in declaration order."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            yield from iter_params(value, prefix=name + ".")
        else:
            yield ParamInfo(
                name=name,
                value=value,
                unit=f.metadata.get("unit", "1"),
                description=f.metadata.get("description", ""),
                type=type(value),
            )


def get_param(obj: Any, name: str) -> Any:
    """Read a parameter by its dotted name."""
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


def set_param(obj: Any, name: str, value: Any) -> None:
    """Write a parameter by its dotted name (on a mutable dataclass tree).

    Raises
    ------
    KeyError
        If ``name`` is not a parameter of ``obj``.
    """
    parts = name.split(".")
    owner = obj
    for part in parts[:-1]:
        if not hasattr(owner, part) or not dataclasses.is_dataclass(getattr(owner, part)):
            raise KeyError(f"unknown parameter {name!r}")
        owner = getattr(owner, part)
    if not hasattr(owner, parts[-1]) or dataclasses.is_dataclass(getattr(owner, parts[-1])):
        raise KeyError(f"unknown parameter {name!r}")
    old = getattr(owner, parts[-1])
    if isinstance(old, bool) or not isinstance(old, (int, float)):
        setattr(owner, parts[-1], value)
    elif isinstance(old, int):
        setattr(owner, parts[-1], int(value))
    else:
        setattr(owner, parts[-1], float(value))
