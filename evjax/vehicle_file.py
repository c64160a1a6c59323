"""Vehicle files: every leaf of :class:`~evjax.params.Params` in a human-editable TOML file.

TOML, because Python reads it with the standard library from 3.11
(``tomllib``; ``tomli`` before), its tables map one to one onto the groups
of ``Params``, and a comment can carry each value's unit. A file::

    format = 1
    preset = "default"          # supplies whatever the file leaves out

    [vehicle]
    m = 1562.0                  # kg
    ...
    [tire]
    model = "dugoff"            # or "magic"
    cy = [51918.0, 51918.0]     # N/rad, per tire (front, rear)
    ...
    [drive]   [driver]   [motor]
    [road]                      # optional: the road of the logs the car was fitted on
    mu = 1.4                    # -

Every value is in SI units and named as in the code (MODEL.md section 2's
table for the default car). Reading refuses, naming the file and the key:
an unknown key, a wrong type, a value outside its physical range
(:func:`evjax.params.validate_params`), a tire model given another model's
coefficients, a missing or newer ``format``.

The optional ``[road]`` table is not part of ``Params``: it is the road
friction of the logs a car was fitted on (``evjax fit`` writes it), which
the estimators assume on a log and a fit starts from. A simulated
manoeuvre sets its own road.
"""

from __future__ import annotations

import math
import os
import sys
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from evjax.params import DriveParams, DriverParams, Params, VehicleParams, default_params, validate_params
from evjax.powertrain.pmsm import MotorParams
from evjax.tire import DugoffTire, MagicFormulaTire, default_magic_formula

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: The format version this module writes and the newest it reads.
FORMAT_VERSION = 1

#: The tire models by the name a file gives, and their types.
TIRE_MODELS = {"dugoff": DugoffTire, "magic": MagicFormulaTire}

#: SI unit of every leaf, for the comments of :func:`format_vehicle_file`.
UNITS = {
    "vehicle": dict(
        m="kg", jz="kg m^2", jw="kg m^2 (one wheel with its rotor, at the wheel)", lf="m", lr="m", h="m",
        area="m^2", rho="kg/m^3", cd="-", crr="-", radius="m", bf="m", br="m", g="m/s^2", eps_v="m/s",
        tau_lt="s",
    ),
    "tire": dict(
        cx="N per unit slip, per tire (front, rear)", cy="N/rad, per tire (front, rear)", eps_r="s/m",
        c_x="-", e_x="-", c_y="-", e_y="-",
    ),
    "drive": dict(gear="-", tm_max="N m (motor)", p_max="W (per wheel)", tau_m="s", n_max="rad/s (motor)"),
    "driver": dict(lookahead="m", max_steer="rad", kp="1/s", ki="1/s^2", a_max="m/s^2", a_min="m/s^2"),
    "motor": dict(
        p="-", rs="ohm", ld="H", lq="H", psi_f="Wb", j_rotor="kg m^2", i_nom="A", i_max="A", n_max="rad/s",
        vdc="V", flux_band="- (of the flux reference)", torque_band="N m", voltage_margin="-",
        trim_rate="1/s", trim_limit="N m",
    ),
}

#: The keys of the optional ``[road]`` table: ``(lowest, highest, unit, meaning)``;
#: friction above 3 is beyond any tire on any road.
ROAD_KEYS = {"mu": (0.0, 3.0, "-", "road friction of the logs the car was fitted on")}

_GROUPS = {"vehicle": VehicleParams, "drive": DriveParams, "driver": DriverParams, "motor": MotorParams}
_PER_AXLE = ("cx", "cy")


class VehicleFileError(ValueError):
    """A vehicle file that cannot be used; the message names the file and the key."""


class VehicleFile(NamedTuple):
    """A vehicle file's contents: the car, its ``[road]`` table (``{}`` where the file
    has none) and the ``preset`` it names."""

    params: Params
    road: dict
    preset: str


def _mbds(dtype):
    from evjax.estimation.mbds import mbds_params  # the logged car of the bundled real log

    return mbds_params(dtype=dtype)


#: The presets a file may name: the paper's car (MODEL.md section 2) and
#: the car of the bundled real log (:mod:`evjax.estimation.mbds`).
PRESETS = {"default": lambda dtype: default_params("dugoff", dtype=dtype), "mbds": _mbds}


def preset_params(name: str, *, tire: str | None = None, dtype=None) -> Params:
    """The parameters of a preset, with its tire turned into ``tire`` where given.

    A Dugoff preset becomes a Magic Formula tire with the same stiffnesses
    and friction dependence and the default shape factors, and back.
    """
    if name not in PRESETS:
        raise VehicleFileError(f"preset: unknown preset {name!r}; expected one of {', '.join(PRESETS)}")
    params = PRESETS[name](jnp.asarray(0.0).dtype if dtype is None else dtype)
    return params if tire is None else with_tire_model(params, tire)


def with_tire_model(params: Params, model: str) -> Params:
    """``params`` with its tire of the model ``model`` (``"dugoff"`` or ``"magic"``).

    The stiffnesses cx, cy and the friction's speed dependence eps_r carry
    over; a Magic Formula tire made from a Dugoff one gets the default
    shape factors. A tire already of that model is returned as it is.
    """
    if model not in TIRE_MODELS:
        names = ", ".join(TIRE_MODELS)
        raise VehicleFileError(f"tire.model: unknown model {model!r}; expected one of {names}")
    t = params.tire
    if isinstance(t, TIRE_MODELS[model]):
        return params
    if model == "magic":
        new = default_magic_formula(dtype=t.cy.dtype)._replace(cx=t.cx, cy=t.cy, eps_r=t.eps_r)
    else:
        new = DugoffTire(cx=t.cx, cy=t.cy, eps_r=t.eps_r)
    return params._replace(tire=new)


def params_to_dict(params: Params) -> dict:
    """Every leaf as plain numbers, ``{group: {key: value}}`` (the tire with its ``model``):
    the values a command used, for its ``run.json``."""
    out = {}
    for group in ("vehicle", "tire", "drive", "driver", "motor"):
        obj = getattr(params, group)
        if obj is None:
            continue
        values = {key: np.asarray(getattr(obj, key)).tolist() for key in type(obj)._fields}
        out[group] = ({"model": tire_model_name(obj)} | values) if group == "tire" else values
    return out


def tire_model_name(tire) -> str:
    """The file's name of a tire's model (``"dugoff"`` or ``"magic"``)."""
    return next(name for name, cls in TIRE_MODELS.items() if isinstance(tire, cls))


def _number(value, where: str):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise VehicleFileError(f"{where}: expected a number, got {type(value).__name__} {value!r}")
    if not math.isfinite(value):
        raise VehicleFileError(f"{where}: must be finite, got {value!r}")
    return float(value)


def _leaf(value, where: str, per_axle: bool):
    if per_axle:
        if not (isinstance(value, list) and len(value) == 2):
            raise VehicleFileError(f"{where}: expected a list of two numbers (front, rear), got {value!r}")
        return [_number(v, f"{where}[{i}]") for i, v in enumerate(value)]
    return _number(value, where)


def params_from_dict(data: dict, *, source: str = "", dtype=None) -> Params:
    """Parameters from a vehicle file's contents (see the module docstring).

    Raises:
      VehicleFileError: naming ``source`` and the key.
    """
    where = (lambda key: f"{source}: {key}") if source else (lambda key: key)  # noqa: E731
    if not isinstance(data, dict):
        raise VehicleFileError(where("the file must hold a table of keys"))
    known = {"format", "preset", "tire", "road", *_GROUPS}
    for key in data:
        if key not in known:
            raise VehicleFileError(where(f"{key}: unknown key; expected {', '.join(sorted(known))}"))
    road_from_dict(data, source=source)
    if "format" not in data:
        raise VehicleFileError(where(f"format: missing; this evjax writes format = {FORMAT_VERSION}"))
    version = data["format"]
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
        raise VehicleFileError(where(f"format: {version!r} is not a format this evjax reads (1 to "
                                     f"{FORMAT_VERSION})"))
    preset = data.get("preset", "default")
    if not isinstance(preset, str) or preset not in PRESETS:
        names = ", ".join(PRESETS)
        raise VehicleFileError(where(f"preset: unknown preset {preset!r}; expected one of {names}"))
    tire_table = data.get("tire", {})
    if not isinstance(tire_table, dict):
        raise VehicleFileError(where("tire: expected a table"))
    model = tire_table.get("model")
    if model is not None and model not in TIRE_MODELS:
        raise VehicleFileError(where(f"tire.model: unknown model {model!r}; expected one of "
                                     f"{', '.join(TIRE_MODELS)}"))
    params = preset_params(preset, tire=model, dtype=dtype)
    model = tire_model_name(params.tire)
    dt = params.vehicle.m.dtype
    groups = dict(vehicle=params.vehicle, drive=params.drive, driver=params.driver, motor=params.motor,
                  tire=params.tire)
    for group, obj in groups.items():
        table = data.get(group, {})
        if not isinstance(table, dict):
            raise VehicleFileError(where(f"{group}: expected a table, got {type(table).__name__}"))
        fields = type(obj)._fields
        changes = {}
        for key, value in table.items():
            if group == "tire" and key == "model":
                continue
            if key not in fields:
                others = [n for n, cls in TIRE_MODELS.items() if n != model and key in cls._fields]
                if group == "tire" and others:
                    raise VehicleFileError(where(f"tire.{key}: a coefficient of the {others[0]!r} model, but "
                                                 f"tire.model is {model!r}"))
                names = ", ".join(fields)
                raise VehicleFileError(where(f"{group}.{key}: unknown key; expected one of {names}"))
            per_axle = group == "tire" and key in _PER_AXLE
            changes[key] = jnp.asarray(_leaf(value, where(f"{group}.{key}"), per_axle), dt)
        groups[group] = obj._replace(**changes)
    params = Params(vehicle=groups["vehicle"], tire=groups["tire"], drive=groups["drive"],
                    driver=groups["driver"], motor=groups["motor"])
    try:
        validate_params(params)
    except ValueError as exc:
        raise VehicleFileError(where(str(exc))) from None
    return params


def road_from_dict(data: dict, *, source: str = "") -> dict:
    """The ``[road]`` table of a vehicle file's contents, ``{key: float}`` (``{}``
    where there is none); refuses unknown keys and values outside :data:`ROAD_KEYS`."""
    where = (lambda key: f"{source}: {key}") if source else (lambda key: key)  # noqa: E731
    table = data.get("road", {})
    if not isinstance(table, dict):
        raise VehicleFileError(where(f"road: expected a table, got {type(table).__name__}"))
    road = {}
    for key, value in table.items():
        if key not in ROAD_KEYS:
            raise VehicleFileError(where(f"road.{key}: unknown key; expected one of {', '.join(ROAD_KEYS)}"))
        lo, hi, unit, _ = ROAD_KEYS[key]
        value = _number(value, where(f"road.{key}"))
        if not lo < value <= hi:
            raise VehicleFileError(where(f"road.{key}: {value:g} {unit} is outside ({lo:g}, {hi:g}]"))
        road[key] = value
    return road


def load_vehicle_file(path, *, dtype=None) -> VehicleFile:
    """Read and validate a vehicle file: its car, its ``[road]`` table and its preset.

    Raises:
      VehicleFileError: naming the file and the key.
      FileNotFoundError: no such file.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such vehicle file")
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise VehicleFileError(f"{path}: not a TOML file ({exc})") from None
    params = params_from_dict(data, source=path, dtype=dtype)
    road = road_from_dict(data, source=path)
    return VehicleFile(params=params, road=road, preset=data.get("preset", "default"))


def read_vehicle_file(path, *, dtype=None) -> Params:
    """The car of a vehicle file (:func:`load_vehicle_file`'s ``params``)."""
    return load_vehicle_file(path, dtype=dtype).params


def _toml_value(x) -> str:
    """A leaf as TOML: the shortest decimal that reads back to the same value in its dtype."""
    a = np.asarray(x)
    text = [np.format_float_positional(v, unique=True, trim="0") for v in a.reshape(-1)]
    return text[0] if a.ndim == 0 else "[" + ", ".join(text) + "]"


def format_vehicle_file(params: Params, *, preset: str = "default", comments: dict | None = None,
                        header: tuple[str, ...] = (), road: dict | None = None) -> str:
    """The text of a complete vehicle file for ``params``, units as comments.

    Args:
      params: the parameters (every leaf is written).
      preset: the ``preset`` key written (it supplies nothing: every key is given).
      comments: ``{"group.key": text}`` appended to a value's comment (e.g.
        a fitted value's standard error).
      header: comment lines written first (without the ``#``).
      road: the ``[road]`` table, ``{key: value}`` (keys of :data:`ROAD_KEYS`;
        comments as ``"road.key"``); None or empty: none written.
    """
    validate_params(params)
    comments = comments or {}
    lines = [f"# {line}" for line in header]
    lines += [f"format = {FORMAT_VERSION}", f'preset = "{preset}"', ""]
    groups = [("vehicle", params.vehicle), ("tire", params.tire), ("drive", params.drive),
              ("driver", params.driver)]
    if params.motor is not None:
        groups.append(("motor", params.motor))
    for group, obj in groups:
        lines.append(f"[{group}]")
        if group == "tire":
            lines.append(f'model = "{tire_model_name(obj)}"')
        for key in type(obj)._fields:
            note = UNITS[group].get(key, "")
            extra = comments.get(f"{group}.{key}")
            note = f"{note}; {extra}" if extra else note
            lines.append(f"{key} = {_toml_value(getattr(obj, key))}" + (f"  # {note}" if note else ""))
        lines.append("")
    if road:
        road_from_dict({"road": {k: float(v) for k, v in road.items()}})  # the same checks as reading
        lines.append("[road]")
        for key, value in road.items():
            note = f"{ROAD_KEYS[key][2]}, {ROAD_KEYS[key][3]}"
            extra = comments.get(f"road.{key}")
            note = f"{note}; {extra}" if extra else note
            lines.append(f"{key} = {_toml_value(value)}  # {note}")
        lines.append("")
    return "\n".join(lines)


def write_vehicle_file(path, params: Params, **kwargs) -> str:
    """Write :func:`format_vehicle_file` to ``path``; returns the path."""
    path = os.fspath(path)
    with open(path, "w") as fh:
        fh.write(format_vehicle_file(params, **kwargs))
    return path

