"""Checks of user-given settings, shared by the algorithms: each returns the value or raises a ``ValueError`` that names it."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

__all__ = [
    "check_action_space",
    "check_arch",
    "check_bool",
    "check_choice",
    "check_coefficient",
    "check_fraction",
    "check_positive",
    "check_positive_int",
    "check_supported",
]


def check_coefficient(name: str, value: Any) -> float:
    """:return: ``value`` as a float, if it is finite and ``>= 0``; raise a ``ValueError`` naming ``name`` otherwise"""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite float >= 0 (0 disables it), got {value!r}")
    return float(value)


def check_positive(name: str, value: Any, accepted: str = "a finite float > 0") -> float:
    """:return: ``value`` as a float, if it is finite and ``> 0``; raise a ``ValueError`` naming ``name`` otherwise"""
    if isinstance(value, bool) or not isinstance(value, int | float) or not (value > 0 and math.isfinite(value)):
        raise ValueError(f"{name} must be {accepted}, got {value!r}")
    return float(value)


def check_fraction(name: str, value: Any) -> float:
    """:return: ``value`` as a float, if it is in ``[0, 1]``; raise a ``ValueError`` naming ``name`` otherwise"""
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
        raise ValueError(f"{name} must be a float in [0, 1], got {value!r}")
    return float(value)


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    """:return: ``value``, if it is one of ``choices``; raise a ``ValueError`` naming ``name`` otherwise"""
    if value not in choices:
        raise ValueError(f"Unknown {name} {value!r}: expected one of {list(choices)}")
    return value


def check_bool(name: str, value: Any) -> bool:
    """:return: ``value``, if it is a bool; raise a ``ValueError`` naming ``name`` otherwise"""
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be a bool, got {value!r}")
    return bool(value)


def check_action_space(action_space: spaces.Space, algorithm: str) -> spaces.Box:
    """:return: ``action_space`` if it is a ``Box``; raise a ``ValueError`` that names it (and ``algorithm``) otherwise"""
    if not isinstance(action_space, spaces.Box):
        raise ValueError(f"{algorithm} supports Box (continuous) action spaces only, got {action_space}")
    return action_space


def check_positive_int(name: str, value: Any) -> int:
    """:return: ``value``, if it is an int ``> 0``; raise a ``ValueError`` naming ``name`` otherwise"""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
        raise ValueError(f"{name} must be an int > 0, got {value!r}")
    return int(value)


def check_arch(name: str, value: Any, allow_empty: bool = True) -> list[int]:
    """
    :param allow_empty: Whether no layer at all is accepted
    :return: ``value`` as a list, if it is a list of layer widths (ints > 0); raise a ``ValueError`` naming ``name``
        otherwise
    """
    if not isinstance(value, list | tuple) or not all(isinstance(w, int) and not isinstance(w, bool) and w > 0 for w in value):
        raise ValueError(f"{name} must be a list of positive ints (layer widths), got {value!r}")
    if not allow_empty and len(value) == 0:
        raise ValueError(f"{name} must have at least one layer, got {value!r}")
    return list(value)


def check_supported(algorithm: str, given: Mapping[str, Any], unsupported: Mapping[str, tuple[Any, str]]) -> None:
    """
    Refuse the arguments an algorithm does not take: raise a ``ValueError`` naming ``algorithm``, the argument, its
    value and the reason for the first of ``given`` that ``unsupported`` lists, unless it has the one value accepted.

    :param algorithm: The algorithm's name, for the message
    :param given: The arguments given (name: value)
    :param unsupported: For each argument the algorithm does not take, the only value it accepts (``None``: none)
        and why, e.g. ``{"tau": (None, "CrossQ has no target networks")}``
    """
    for name, value in given.items():
        if name not in unsupported:
            continue
        accepted, reason = unsupported[name]
        if accepted is None or value != accepted:
            allowed = "" if accepted is None else f" (only {name}={accepted!r} is accepted)"
            raise ValueError(f"{algorithm} does not support {name}={value!r}{allowed}: {reason}")
