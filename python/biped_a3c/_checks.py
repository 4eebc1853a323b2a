"""Argument checks shared by the single and the vector environment."""

from __future__ import annotations

import json

import numpy as np

RESET_OPTIONS = ("theta_dot0",)


def as_actions(action, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as a C-contiguous float64 array of ``shape``, or a
    ``ValueError`` that says what was wrong (NaN and infinity are refused
    by the simulator, naming the entry)."""
    try:
        a = np.ascontiguousarray(action, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(
            f"the action must be numbers of shape {shape} in [-1, 1], got {action!r}"
        ) from e
    if a.shape != shape:
        raise ValueError(f"the action must have shape {shape}, got shape {a.shape}")
    return a


def theta_dot0_of(options) -> float | None:
    """The reset's ``options``: ``{"theta_dot0": θ̇₀ in rad/s}`` or nothing."""
    if options is None:
        return None
    if not isinstance(options, dict):
        raise ValueError(f"reset options must be a dict, got {options!r}")
    unknown = sorted(set(options) - set(RESET_OPTIONS))
    if unknown:
        raise ValueError(
            f"unknown reset option(s) {unknown}: the only option is 'theta_dot0'"
        )
    if "theta_dot0" not in options:
        return None
    try:
        return float(options["theta_dot0"])
    except (TypeError, ValueError) as e:
        raise ValueError(
            f"reset option theta_dot0 must be a number, got {options['theta_dot0']!r}"
        ) from e


def walker_seed(np_random: np.random.Generator) -> int:
    """The Rust episode generator's seed, drawn from Gymnasium's generator."""
    return int(np_random.integers(0, 2**63))


def check_render_mode(render_mode, modes) -> None:
    """``render_mode`` is ``None`` or one of ``modes``."""
    if render_mode not in (None, *modes):
        raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")


#: The ``[walker]`` keys that are also arguments of their own, with their
#: defaults.
WALKER_ARGUMENTS = {"hip": "servo", "velocity_noise": 0.0, "push_noise": 0.0}


def native_args(
    hip, variant, max_steps, velocity_noise, push_noise, reset_theta_dot, walker=None
) -> tuple:
    """The native walkers' constructor arguments, each converted, or a
    ``ValueError`` naming the option (the ranges are checked in Rust).
    ``walker`` is a dict of any ``[walker]`` keys of a run's config (the
    Rust config's names and types: ``{"hip_accel": 150.0, "vk": {"lo": 0.0,
    "hi": 1.5}}``); ``hip``, ``velocity_noise`` and ``push_noise`` may be
    given either way, not both."""

    def conv(name, f, v):
        try:
            return f(v)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name} must be {f.__name__}, got {v!r}") from e

    if walker is None:
        walker = {}
    if not isinstance(walker, dict):
        raise ValueError(f"walker must be a dict of [walker] keys, got {walker!r}")
    walker = dict(walker)
    given = {"hip": hip, "velocity_noise": velocity_noise, "push_noise": push_noise}
    for name, v in given.items():
        if v is not None and name in walker:
            raise ValueError(f"{name} is given twice: as an argument and in walker")
        given[name] = walker.pop(name, WALKER_ARGUMENTS[name] if v is None else v)
    try:
        keys = json.dumps(walker, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"walker must hold numbers, strings and dicts of them: {e}") from e
    try:
        lo, hi = reset_theta_dot
    except (TypeError, ValueError) as e:
        raise ValueError(f"reset_theta_dot must be (lo, hi), got {reset_theta_dot!r}") from e
    return (
        conv("hip", str, given["hip"]),
        conv("variant", str, variant),
        conv("max_steps", int, max_steps),
        conv("velocity_noise", float, given["velocity_noise"]),
        conv("push_noise", float, given["push_noise"]),
        (conv("reset_theta_dot", float, lo), conv("reset_theta_dot", float, hi)),
        keys,
    )
