"""Tests of :mod:`evjax.vehicle_file`: the TOML vehicle file, its round trip and its refusals.

References: the default parameters themselves (a written file reads back
equal, leaf for leaf, in float32 and float64), the linear bicycle model's
steady-state yaw-rate gain (a file that changes only the mass changes the
simulated gain as r / delta = v / (L (1 + K v^2)), K = m (lR / Cf - lF /
Cr) / L^2, predicts), and the rules of the format (each refusal names the
file and the key).
"""

import sys

import jax
import numpy as np
import pytest

import evjax
from evjax import maneuvers
from evjax.estimation.mbds import mbds_params
from evjax.vehicle_file import (
    VehicleFileError,
    format_vehicle_file,
    load_vehicle_file,
    params_from_dict,
    params_to_dict,
    read_vehicle_file,
    with_tire_model,
    write_vehicle_file,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def _assert_same(a, b):
    assert type(a.tire) is type(b.tire)
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        assert x.dtype == y.dtype and np.array_equal(np.asarray(x), np.asarray(y)), (x, y)


@pytest.mark.parametrize("tire", ["dugoff", "magic"])
def test_written_file_reads_back_equal(tire):
    p = evjax.default_params(tire)
    _assert_same(params_from_dict(tomllib.loads(format_vehicle_file(p))), p)
    mbds = mbds_params()
    _assert_same(params_from_dict(tomllib.loads(format_vehicle_file(mbds, preset="mbds"))), mbds)


def test_written_file_reads_back_equal_in_float64(x64, tmp_path):
    p = evjax.default_params("magic")
    path = write_vehicle_file(tmp_path / "car.toml", p)
    _assert_same(read_vehicle_file(path), p)


def test_a_preset_supplies_what_the_file_leaves_out(tmp_path):
    path = tmp_path / "car.toml"
    path.write_text('format = 1\npreset = "mbds"\n[vehicle]\nm = 1100.0\n')
    p, ref = read_vehicle_file(path), mbds_params()
    assert float(p.vehicle.m) == 1100.0
    _assert_same(p._replace(vehicle=p.vehicle._replace(m=ref.vehicle.m)), ref)
    path.write_text('format = 1\n[tire]\nmodel = "magic"\ncy = [60000.0, 70000.0]\n')
    p = read_vehicle_file(path)
    assert isinstance(p.tire, evjax.MagicFormulaTire)
    np.testing.assert_array_equal(np.asarray(p.tire.cy), [60000.0, 70000.0])
    np.testing.assert_array_equal(np.asarray(p.tire.cx), np.asarray(evjax.default_params().tire.cx))


def test_mass_changes_the_yaw_rate_gain_as_the_bicycle_model_predicts(tmp_path):
    """Steady cornering at 20 m/s with a 0.01 rad step steer: the gain ratio of a 2000 kg
    car to the 1562 kg default is (1 + K1 v^2) / (1 + K2 v^2) (0.94 here), within 1 %."""
    base = evjax.default_params()
    text = format_vehicle_file(base).replace("m = 1562.0", "m = 2000.0")
    heavy = read_vehicle_file(write_path(tmp_path, text))
    assert float(heavy.vehicle.m) == 2000.0
    man = maneuvers.step_steer(speed=20.0, amplitude=0.01, duration=4.0)

    def gain(p):
        traj = evjax.simulate(p, man)
        last = lambda x: float(np.mean(np.asarray(x)[-500:]))  # noqa: E731 (the last 0.5 s)
        return last(traj.yaw_rate) / 0.01, last(traj.vx)

    def k(p):
        v, t = p.vehicle, p.tire
        length = float(v.lf + v.lr)
        cf, cr = 2.0 * float(t.cy[0]), 2.0 * float(t.cy[1])
        return float(v.m) * (float(v.lr) / cf - float(v.lf) / cr) / length**2

    (g1, v1), (g2, v2) = gain(base), gain(heavy)
    predicted = (1.0 + k(base) * v1**2) / (1.0 + k(heavy) * v2**2) * (v2 / v1)
    assert abs(predicted - 1.0) > 0.05  # the mass matters here
    assert g2 / g1 == pytest.approx(predicted, rel=0.01), (g1, g2, predicted)


def write_path(tmp_path, text):
    path = tmp_path / "car.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('preset = "default"\n', r"format: missing"),
        ("format = 2\n", r"format: 2 is not a format"),
        ('format = 1\npreset = "sports"\n', r"preset: unknown preset 'sports'"),
        ("format = 1\nmass = 3\n", r"mass: unknown key"),
        ("format = 1\n[vehicle]\nmass = 1500.0\n", r"vehicle.mass: unknown key"),
        ('format = 1\n[vehicle]\nm = "heavy"\n', r"vehicle.m: expected a number, got str"),
        ("format = 1\n[vehicle]\nm = true\n", r"vehicle.m: expected a number, got bool"),
        ("format = 1\n[vehicle]\nm = -3.0\n", r"vehicle.m: must be > 0, got -3.0"),
        ("format = 1\n[tire]\ncy = 50000.0\n", r"tire.cy: expected a list of two numbers"),
        ('format = 1\n[tire]\nmodel = "pacejka"\n', r"tire.model: unknown model 'pacejka'"),
        ('format = 1\n[tire]\nmodel = "dugoff"\nc_y = 1.3\n', r"tire.c_y: a coefficient of the 'magic'"),
        ("format = 1\n[motor]\nlq = 1e-4\n", r"motor.lq: must be >= motor.ld"),
        ("format = 1\n[vehicle\n", r"not a TOML file"),
        ("format = 1\nroad = 0.9\n", r"road: expected a table"),
        ("format = 1\n[road]\nfriction = 0.9\n", r"road.friction: unknown key"),
        ("format = 1\n[road]\nmu = 0.0\n", r"road.mu: 0 - is outside \(0, 3\]"),
        ("format = 1\n[road]\nmu = 4.5\n", r"road.mu: 4.5 - is outside"),
        ('format = 1\n[road]\nmu = "dry"\n', r"road.mu: expected a number, got str"),
    ],
)
def test_bad_files_are_refused_naming_the_file_and_the_key(tmp_path, text, message):
    path = write_path(tmp_path, text)
    with pytest.raises(VehicleFileError, match=message) as info:
        read_vehicle_file(path)
    assert str(info.value).startswith(str(path))


def test_the_road_table_round_trips_and_is_optional(tmp_path):
    p = mbds_params()
    mu = np.float32(1.7654321)  # a fitted float32 value: written as its shortest decimal, read back exactly
    path = write_vehicle_file(tmp_path / "car.toml", p, preset="mbds", road={"mu": mu},
                              comments={"road.mu": "fitted"})
    car = load_vehicle_file(path)
    _assert_same(car.params, p)
    assert car.preset == "mbds" and np.float32(car.road["mu"]) == mu
    assert "fitted" in open(path).read()
    assert load_vehicle_file(write_vehicle_file(tmp_path / "plain.toml", p)).road == {}


def test_tire_model_conversion_keeps_the_stiffnesses():
    p = mbds_params()
    magic = with_tire_model(p, "magic")
    assert isinstance(magic.tire, evjax.MagicFormulaTire)
    for field in ("cx", "cy", "eps_r"):
        a, b = getattr(magic.tire, field), getattr(p.tire, field)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    _assert_same(with_tire_model(magic, "dugoff"), p)
    assert params_to_dict(magic)["tire"]["model"] == "magic"
    assert params_to_dict(p)["vehicle"]["m"] == pytest.approx(982.0)
