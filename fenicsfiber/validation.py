"""Small checks used by every parameter dataclass: each names the field and the range."""

import math

from fenicsfiber.errors import SceneError


def require_number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise SceneError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def require_positive(name: str, value) -> float:
    value = require_number(name, value)
    if value <= 0.0:
        raise SceneError(f"{name} must be > 0, got {value!r}")
    return value


def require_non_negative(name: str, value) -> float:
    value = require_number(name, value)
    if value < 0.0:
        raise SceneError(f"{name} must be >= 0, got {value!r}")
    return value


def require_poisson(name: str, value) -> float:
    value = require_number(name, value)
    if not -1.0 < value < 0.5:
        raise SceneError(f"{name} must lie in (-1, 0.5), got {value!r}")
    return value


def require_int(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise SceneError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise SceneError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


def require_bool(name: str, value) -> bool:
    if not isinstance(value, bool):
        raise SceneError(f"{name} must be true or false, got {value!r}")
    return value


def require_choice(name: str, value, choices) -> str:
    if value not in choices:
        raise SceneError(f"{name} must be one of {sorted(choices)}, got {value!r}")
    return value
