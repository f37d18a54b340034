"""Node parameters declared from one dataclass: name, type, default, description, range, choices, live or read-only.

A node's parameters are the fields of a frozen dataclass whose defaults are built with :func:`param`, so
the type, default, description and accepted values of every parameter are written once and the node's
``__init__`` holds only glue. A parameter is read-only (fixed at start-up) unless its field says
``live=True``: then the node applies a ``ros2 param set`` at once. :func:`updated` checks such a set
request with the same rules as at start-up and returns the node's new dataclass instance;
:func:`usage` is the ``--help`` text. This module is ROS-free (the dataclass can be read, documented and
tested without rclpy); :mod:`bhr_driver.node_utils` turns it into declared ROS parameters.

Example::

    @dataclass(frozen=True)
    class EgomotionParams:
        estimator: str = param("ransac", "Global motion fit", choices=ESTIMATORS, live=True)
        max_corners: int = param(200, "Most features tracked at once", value_range=(4, 10000), live=True)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "ARRAY_TYPES",
    "ParamInfo",
    "ParamSpec",
    "ParameterRefusedError",
    "StartupError",
    "check_value",
    "param",
    "param_specs",
    "type_name",
    "updated",
    "usage",
]

#: Element types an array parameter may name when its default is empty (ROS cannot infer it from []).
ARRAY_TYPES = ("integer", "double", "string", "bool")

_KEY = "bhr_param"


class StartupError(RuntimeError):
    """A node cannot start; the message names the parameter or resource and what was expected.

    ROS-free, so the modules behind a node (source selection, the servo chain's start-up) can raise it;
    :func:`bhr_driver.node_utils.run_node` turns it into one line on stderr and exit code 1.
    """


@dataclass(frozen=True)
class ParamInfo:
    """What a parameter accepts, beyond its type and default, and whether a change applies while running."""

    description: str
    value_range: tuple[float, float] | None = None
    choices: tuple[Any, ...] | None = None
    live: bool = False
    dynamic_typing: bool = False
    array_type: str | None = None

    @property
    def read_only(self) -> bool:
        """Fixed at start-up: ``ros2 param set`` is refused."""
        return not self.live


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter: its name, default and :class:`ParamInfo`."""

    name: str
    default: Any
    info: ParamInfo


def param(
    default: Any,
    description: str,
    *,
    value_range: tuple[float, float] | None = None,
    choices: Sequence[Any] | None = None,
    live: bool = False,
    dynamic_typing: bool = False,
    array_type: str | None = None,
) -> Any:
    """A dataclass field that is also a node parameter.

    Parameters
    ----------
    default : bool, int, float, str or list
        The default; its type is the parameter's type (a list default is an array parameter).
    description : str
        One sentence for ``ros2 param describe``; units in brackets.
    value_range : (low, high), optional
        Inclusive numeric range, checked by ROS at declaration and on every set.
    choices : sequence, optional
        The accepted values (a string parameter naming a strategy); anything else is refused with the list.
    live : bool
        The node applies a ``ros2 param set`` at once. Otherwise (the default) the parameter is read-only:
        fixed at start-up, a set is refused. Ports, files, output paths, ids, seeds and a run's design are
        read-only; what a running node can honestly change (a rate, a gate, a threshold) is live.
    dynamic_typing : bool
        The value may change type (a number or a unit name, say).
    array_type : {'integer', 'double', 'string', 'bool'}, optional
        Element type of an array parameter whose default is empty.
    """
    if value_range is not None and not value_range[0] <= value_range[1]:
        raise ValueError(f"param range {value_range}: low must not exceed high")
    if array_type is not None and array_type not in ARRAY_TYPES:
        raise ValueError(f"param array_type {array_type!r}: expected one of {', '.join(ARRAY_TYPES)}")
    if isinstance(default, list) and not default and array_type is None:
        raise ValueError("param: an empty list default needs array_type (ROS cannot infer the element type)")
    info = ParamInfo(
        description=description,
        value_range=None if value_range is None else (value_range[0], value_range[1]),
        choices=None if choices is None else tuple(choices),
        live=live,
        dynamic_typing=dynamic_typing,
        array_type=array_type,
    )
    if isinstance(default, list):
        frozen = list(default)
        return dataclasses.field(default_factory=lambda: list(frozen), metadata={_KEY: info})
    return dataclasses.field(default=default, metadata={_KEY: info})


def param_specs(spec: type) -> list[ParamSpec]:
    """The parameters of a dataclass built with :func:`param`, in declaration order."""
    if not dataclasses.is_dataclass(spec):
        raise TypeError(f"{spec!r} is not a dataclass")
    result = []
    for f in dataclasses.fields(spec):
        info = f.metadata.get(_KEY)
        if info is None:
            raise TypeError(f"{spec.__name__}.{f.name}: not declared with param()")
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        result.append(ParamSpec(f.name, default, info))
    return result


def check_value(spec: ParamSpec, value: Any) -> str | None:
    """Why ``value`` is not acceptable for ``spec`` (beyond its ROS type and range), or None when it is."""
    info = spec.info
    if info.choices is not None and value not in info.choices:
        return f"{value!r} is not one of {', '.join(str(c) for c in info.choices)}"
    if isinstance(value, float) and not math.isfinite(value) and info.value_range is not None:
        return f"{value!r} is not a finite number in [{info.value_range[0]}, {info.value_range[1]}]"
    return None


class ParameterRefusedError(ValueError):
    """A set request a node refuses; the message names the parameter and why (read-only, range, choices, type)."""


_TYPE_NAMES = {bool: "bool", int: "integer", float: "double", str: "string"}


def type_name(spec: ParamSpec) -> str:
    """The parameter's ROS type as ``ros2 param describe`` words it: ``double``, ``string array``, ..."""
    default = spec.default
    if spec.info.dynamic_typing:
        return "any"
    if isinstance(default, list):
        element = spec.info.array_type or _TYPE_NAMES[type(default[0])]
        return f"{element} array"
    return _TYPE_NAMES[type(default)]


def _element_type(spec: ParamSpec) -> type:
    if spec.info.array_type is not None:
        return {"integer": int, "double": float, "string": str, "bool": bool}[spec.info.array_type]
    return type(spec.default[0])


def _typed(spec: ParamSpec, value: Any) -> Any:
    """``value`` as the parameter's type (an int for a double becomes a float), or ParameterRefusedError."""
    if spec.info.dynamic_typing:
        return value

    def one(expected: type, item: Any) -> Any:
        if expected is float and isinstance(item, int) and not isinstance(item, bool):
            return float(item)
        if type(item) is not expected:
            raise ParameterRefusedError(f"parameter {spec.name}: expected {type_name(spec)}, got {item!r}")
        return item

    if isinstance(spec.default, list):
        if not isinstance(value, list | tuple):
            raise ParameterRefusedError(f"parameter {spec.name}: expected {type_name(spec)}, got {value!r}")
        element = _element_type(spec)
        return [one(element, item) for item in value]
    return one(type(spec.default), value)


def _check_range(spec: ParamSpec, value: Any) -> None:
    bounds = spec.info.value_range
    if bounds is None:
        return
    for item in value if isinstance(value, list) else [value]:
        if isinstance(item, int | float) and not isinstance(item, bool) and not bounds[0] <= item <= bounds[1]:
            raise ParameterRefusedError(f"parameter {spec.name}: {item!r} is outside [{bounds[0]}, {bounds[1]}]")


def updated(current: Any, changes: dict[str, Any], *, at_startup: bool = False) -> Any:
    """The dataclass ``current`` with ``changes`` applied, checked as at start-up.

    Each change must name a live field (any field with ``at_startup``: values given before the node starts) and
    carry a value of its type, inside its range and choices (:func:`check_value`); the new instance's own checks
    (``__post_init__``) run too. Raises :class:`ParameterRefusedError` naming the parameter and the reason, so a
    node can answer a set request with it.
    """
    specs = {spec.name: spec for spec in param_specs(type(current))}
    values = {}
    for name, value in changes.items():
        spec = specs.get(name)
        if spec is None:
            raise ParameterRefusedError(f"parameter {name}: not a parameter of this node")
        if spec.info.read_only and not at_startup:
            raise ParameterRefusedError(f"parameter {name} is read-only: it is fixed at start-up (restart the node)")
        value = _typed(spec, value)
        _check_range(spec, value)
        reason = check_value(spec, value)
        if reason is not None:
            raise ParameterRefusedError(f"parameter {name}: {reason}")
        values[name] = value
    try:
        return dataclasses.replace(current, **values)
    except (StartupError, ValueError, TypeError) as exc:
        raise ParameterRefusedError(str(exc)) from exc


def _literal(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f"'{value}'"
    if isinstance(value, list):
        return "[" + ", ".join(_literal(v) for v in value) + "]"
    return repr(value)


def usage(prog: str, description: str, specs: Sequence[ParamSpec], notes: Sequence[str] = ()) -> str:
    """The ``--help`` text of a node executable: usage line, what the node does, every parameter.

    Each parameter shows its type, default, ``(live)`` or ``(read-only)``, its accepted values and its
    description; ``notes`` are extra lines at the end (parameters outside the dataclass, other forms of use).
    """
    lines = [
        f"usage: {prog} [--ros-args -p name:=value ...]",
        "",
        description,
        "",
        f"parameters (defaults in config/{prog}.yaml; live: `ros2 param set` applies at once; "
        "read-only: fixed at start-up):",
    ]
    for spec in specs:
        info = spec.info
        accepted = ""
        if info.choices is not None:
            accepted = f", one of: {', '.join(str(c) for c in info.choices)}"
        elif info.value_range is not None:
            accepted = f", range [{info.value_range[0]}, {info.value_range[1]}]"
        state = "live" if info.live else "read-only"
        lines.append(f"  {spec.name} ({type_name(spec)}, default {_literal(spec.default)}{accepted}) ({state})")
        lines.append(f"      {info.description}")
    lines.extend(notes)
    return "\n".join(lines) + "\n"
