"""Manoeuvre files: a manoeuvre of the library with its arguments, in TOML.

A manoeuvre file names a registered manoeuvre (:data:`MANEUVERS`, listed
by ``evjax maneuvers``) and the keyword arguments of its builder, in SI
units, as the builder's docstring states them::

    format = 1
    maneuver = "step_steer"   # a name from `evjax maneuvers`
    [args]                    # keyword arguments of evjax.maneuvers.step_steer
    speed = 25.0
    ay = 5.0

``random`` takes ``seed`` (and ``duration``). The time step is not an
argument of the file (it is the simulation's discretisation: ``dt`` of
:func:`read_maneuver_file`, ``--dt`` of the command line), nor is the
dtype; ``duration`` may be, and a ``duration`` given to
:func:`read_maneuver_file` (``--duration``) overrides it, as it overrides a
manoeuvre's own default.

Reading refuses, naming the file and the key: unknown keys, a missing or
other ``format``, an unknown manoeuvre name, arguments the builder does not
take (the message lists those it does, from its signature), values of the
wrong type (a number where the default is a number, integers where it is
an integer; TOML integers are taken as floats for float arguments), and
the builder's own ``ValueError`` s. A file that builds is a manoeuvre equal
to ``evjax.maneuvers.<name>(**args)``.
"""

from __future__ import annotations

import inspect
import os
import sys
from typing import NamedTuple

import numpy as np

from evjax.maneuvers.registry import MANEUVERS
from evjax.maneuvers.signals import Maneuver, validate_maneuver

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: The format version this module reads.
FORMAT_VERSION = 1
_KEYS = ("format", "maneuver", "args")
# Builder arguments a file does not set: the grid's step and the dtype.
_NOT_ARGS = {
    "dt": "the time step is the simulation's (dt, --dt), not the manoeuvre's",
    "dtype": "not a file setting",
}


class ManeuverFileError(ValueError):
    """A manoeuvre file that cannot be used; the message names the file and the key."""


class ManeuverSpec(NamedTuple):
    """A manoeuvre file as read: the registered name and the builder's arguments."""

    name: str
    args: dict


def maneuver_arguments(name: str) -> dict[str, object]:
    """The keyword arguments a file may give manoeuvre ``name``, with their defaults.

    Raises:
      ValueError: an unknown name (the message lists the valid ones).
    """
    if name not in MANEUVERS:
        raise ValueError(f"unknown manoeuvre {name!r}; valid names: {', '.join(MANEUVERS)}")
    sig = inspect.signature(MANEUVERS[name][0])
    return {p.name: p.default for p in sig.parameters.values() if p.name not in _NOT_ARGS}


def _check_value(where: str, key: str, value, default):
    """``value`` as the builder takes it, or a ManeuverFileError naming ``key``."""
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        want = "true or false"
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        want = "an integer"
    elif default is None or isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        want = "a number"
    else:  # pragma: no cover - every builder's defaults are numbers or None
        return value
    raise ManeuverFileError(f"{where}key 'args.{key}': expected {want}, got {value!r}")


def read_maneuver_spec(path) -> ManeuverSpec:
    """Read and check a manoeuvre file (see the module docstring) without building it.

    Raises:
      ManeuverFileError: naming the file and the key of the first problem.
      FileNotFoundError: no such file.
    """
    path = os.fspath(path)
    where = f"{path}: "
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such manoeuvre file")
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ManeuverFileError(f"{where}not valid TOML ({exc})") from None
    unknown = [k for k in data if k not in _KEYS]
    if unknown:
        raise ManeuverFileError(
            f"{where}key {unknown[0]!r}: unknown; a manoeuvre file has {', '.join(_KEYS)}"
        )
    if "format" not in data:
        raise ManeuverFileError(f"{where}key 'format': missing (format = {FORMAT_VERSION})")
    if data["format"] != FORMAT_VERSION or isinstance(data["format"], bool):
        raise ManeuverFileError(
            f"{where}key 'format': {data['format']!r}; this evjax reads format = {FORMAT_VERSION}"
        )
    name = data.get("maneuver")
    if not isinstance(name, str):
        raise ManeuverFileError(
            f"{where}key 'maneuver': "
            + ("missing" if name is None else f"expected a name, got {name!r}")
            + f"; one of {', '.join(MANEUVERS)}"
        )
    if name not in MANEUVERS:
        raise ManeuverFileError(
            f"{where}key 'maneuver': unknown manoeuvre {name!r}; one of {', '.join(MANEUVERS)}"
        )
    raw = data.get("args", {})
    if not isinstance(raw, dict):
        raise ManeuverFileError(f"{where}key 'args': expected a table of arguments, got {raw!r}")
    allowed = maneuver_arguments(name)
    args = {}
    for key, value in raw.items():
        if key not in allowed:
            why = f" ({_NOT_ARGS[key]})" if key in _NOT_ARGS else ""
            raise ManeuverFileError(
                f"{where}key 'args.{key}': not an argument of {name}{why}; its arguments are "
                f"{', '.join(allowed)}"
            )
        args[key] = _check_value(where, key, value, allowed[key])
    return ManeuverSpec(name, args)


def build_spec(spec: ManeuverSpec, *, dt: float, duration: float | None = None, dtype=None, source: str = ""):
    """Build the manoeuvre of ``spec`` on the grid of step ``dt`` [s].

    ``duration`` [s], where given, overrides the spec's. Errors of the
    builder, and a manoeuvre that does not validate (NaN, out of range),
    are ManeuverFileErrors that name ``source`` and the arguments.
    """
    where = f"{source}: " if source else ""
    args = dict(spec.args)
    if duration is not None:
        args["duration"] = duration
    try:
        # A degenerate argument (rise = 0) gives NaN or inf through numpy's
        # division, with a warning; the validation below names it instead.
        with np.errstate(divide="ignore", invalid="ignore"):
            man = MANEUVERS[spec.name][0](**args, dt=dt, dtype=dtype)
        validate_maneuver(man, batched=False)
    except ValueError as exc:
        given = ", ".join(f"{k}={v!r}" for k, v in args.items()) or "no arguments"
        raise ManeuverFileError(f"{where}key 'args': {spec.name}({given}): {exc}") from None
    return man


def read_maneuver_file(path, *, dt: float, duration: float | None = None, dtype=None) -> Maneuver:
    """Read a manoeuvre file and build its manoeuvre.

    Args:
      path: the TOML file (see the module docstring).
      dt: the time step [s].
      duration: length [s]; default the file's ``duration``, else the
        manoeuvre's own.
      dtype: floating dtype; default JAX's default float.

    Returns:
      The :class:`Maneuver`, equal to ``evjax.maneuvers.<name>(**args)``.

    Raises:
      ManeuverFileError: naming the file and the key of the problem.
      FileNotFoundError: no such file.
    """
    spec = read_maneuver_spec(path)
    return build_spec(spec, dt=dt, duration=duration, dtype=dtype, source=os.fspath(path))
