"""Node parameters declared from one dataclass: name, type, default, description, range, choices, read-only.

A node's parameters are the fields of a frozen dataclass whose defaults are built with :func:`param`, so
the type, default, description and accepted values of every parameter are written once and the node's
``__init__`` holds only glue. This module is ROS-free (the dataclass can be read, documented and tested
without rclpy); :func:`bhr_driver.node_utils.declare_parameters` turns it into declared ROS parameters.

Example::

    @dataclass(frozen=True)
    class EgomotionParams:
        estimator: str = param("ransac", "Global motion fit", choices=ESTIMATORS)
        max_corners: int = param(200, "Most features tracked at once", value_range=(4, 10000))
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["ARRAY_TYPES", "ParamInfo", "ParamSpec", "StartupError", "check_value", "param", "param_specs"]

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
    """What a parameter accepts, beyond its type and default."""

    description: str
    value_range: tuple[float, float] | None = None
    choices: tuple[Any, ...] | None = None
    read_only: bool = False
    dynamic_typing: bool = False
    array_type: str | None = None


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
    read_only: bool = False,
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
    read_only : bool
        Refuse ``ros2 param set`` after start-up.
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
        read_only=read_only,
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
