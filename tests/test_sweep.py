"""Tests of :mod:`evjax.sweep`: the specs, the names, the members, the draws, one run with road friction.

References: ``numpy.linspace`` and ``itertools.product`` for the grid, the
base car's leaves for what a member leaves alone, the asked distributions
for 200 draws (loose statistical bounds, no simulation), and single runs of
:func:`evjax.simulate` on manoeuvres whose friction is set by hand.
"""

import dataclasses
import itertools

import jax.numpy as jnp
import numpy as np
import pytest

from evjax import SimConfig, default_params, simulate, sweep
from evjax.maneuvers import build
from tests._members import assert_member_equals


@pytest.fixture(scope="module")
def car():
    return default_params()


# ----------------------------------------------------------------------------
# Specs and names


def test_parse_sweep_range_and_list():
    s = sweep.parse_sweep("cy=40e3:70e3:16")
    assert s.name == "cy" and s.values == tuple(np.linspace(40e3, 70e3, 16))
    assert s.values[0] == 40e3 and s.values[-1] == 70e3
    assert sweep.parse_sweep("mu = 0.3, 0.5,1").values == (0.3, 0.5, 1.0)
    assert sweep.parse_sweep("m=1500:1500:1").values == (1500.0,)


@pytest.mark.parametrize(
    "text, words",
    [
        ("m", ["NAME=VALUE"]),
        ("=1,2", ["NAME=VALUE"]),
        ("m=1:2", ["LO:HI:N"]),
        ("m=1:2:3:4", ["LO:HI:N"]),
        ("m=1:2:0", ["N", ">= 1"]),
        ("m=1:2:-1", ["N", ">= 1"]),
        ("m=1:2:1.5", ["N", "integer"]),
        ("m=1:2:1", ["N = 1"]),
        ("m=a:2:3", ["LO", "number"]),
        ("m=1,nan", ["finite"]),
        ("m=1,,2", ["number"]),
    ],
)
def test_parse_sweep_refuses(text, words):
    with pytest.raises(sweep.SweepError) as info:
        sweep.parse_sweep(text)
    assert all(w in str(info.value) for w in words), str(info.value)
    assert info.value.spec == text


def test_parse_vary():
    assert sweep.parse_vary("m=5%")[:4] == ("m", "relative", 0.05, None)
    assert sweep.parse_vary("h=0.05")[:4] == ("h", "sd", 0.05, None)
    assert sweep.parse_vary("mu=0.5:1.0")[:4] == ("mu", "uniform", 0.5, 1.0)
    for bad in ("m=0%", "h=-0.1", "h=0", "mu=1:0.5", "mu=1:1", "m=1:2:3", "m=x%"):
        with pytest.raises(sweep.SweepError):
            sweep.parse_vary(bad)


def test_resolve_names(car):
    r = sweep.resolve
    assert r("m", car)[1:4] == ("vehicle", "m", None) and r("m", car).unit == "kg"
    assert r("vehicle.m", car)[1:4] == ("vehicle", "m", None)
    assert r("kp", car)[1:4] == ("driver", "kp", None)
    assert r("cy", car)[1:4] == ("tire", "cy", None) and r("cy", car).unit == "N/rad"
    assert r("cy_front", car)[1:4] == ("tire", "cy", 0)
    assert r("tire.cx_rear", car)[1:4] == ("tire", "cx", 1) and r("cx_rear", car).unit == "N"
    assert r("drive.n_max", car)[1:4] == ("drive", "n_max", None)
    assert r("motor.n_max", car)[1:4] == ("motor", "n_max", None)
    assert r("mu", car)[1:3] == ("road", "mu")
    with pytest.raises(sweep.SweepError, match="drive.n_max or motor.n_max"):
        r("n_max", car)
    with pytest.raises(sweep.SweepError, match="unknown parameter.*cy_front.*mu_scale"):
        r("mass", car)
    with pytest.raises(sweep.SweepError, match="unknown"):
        r("vehicle.cy", car)
    # The Magic Formula tire's shape factors are names of a Magic Formula car only.
    magic = default_params("magic")
    assert r("c_y", magic)[1:3] == ("tire", "c_y")
    with pytest.raises(sweep.SweepError, match="unknown"):
        r("c_y", car)


# ----------------------------------------------------------------------------
# Grids


def test_grid_is_the_product_first_slowest_and_sets_the_named_axle(car):
    specs = [sweep.parse_sweep("m=1400,1500,1600"), sweep.parse_sweep("cy_rear=40e3:60e3:2")]
    sets = sweep.grid_sets(car, specs)
    assert sets.shape == (3, 2) and sets.size == 6
    assert sets.names == ("m", "cy_rear") and sets.units == ("kg", "N/rad")
    want = np.array(list(itertools.product((1400.0, 1500.0, 1600.0), (40e3, 60e3))))
    np.testing.assert_array_equal(sets.values, want)
    p = sets.params
    np.testing.assert_array_equal(p.vehicle.m, want[:, 0])
    np.testing.assert_array_equal(p.tire.cy[:, 1], want[:, 1])
    np.testing.assert_array_equal(p.tire.cy[:, 0], np.full(6, float(car.tire.cy[0])))  # front untouched
    # Every other leaf is the base car's, in every member.
    for b in range(6):
        member = sets.member(b)
        assert member.tire.cy.shape == (2,)
        np.testing.assert_array_equal(member.vehicle.jz, car.vehicle.jz)
        np.testing.assert_array_equal(member.tire.cx, car.tire.cx)
        np.testing.assert_array_equal(member.motor.psi_f, car.motor.psi_f)
    assert sets.mu is None and sets.mu_scale is None


def test_both_axle_name_sets_both(car):
    sets = sweep.grid_sets(car, [sweep.parse_sweep("cx=30e3,40e3")])
    np.testing.assert_array_equal(sets.params.tire.cx, [[30e3, 30e3], [40e3, 40e3]])


@pytest.mark.parametrize(
    "texts, words",
    [
        (["m=1,2", "m=3,4"], ["given twice"]),
        (["m=1,2", "vehicle.m=3,4"], ["sets what m already sets"]),
        (["cy=1e4,2e4", "cy_front=3e4"], ["sets what cy already sets"]),
        (["mu=0.5", "mu_scale=0.5"], ["sets what mu already sets"]),
        (["m=1500,-1"], ["member 1", "m = -1 kg", "vehicle.m: must be > 0"]),
        (["h=0.5", "cy_front=5e4,0"], ["member 1", "cy_front = 0", "tire.cy"]),
        (["mu=0.9,-0.2"], ["member 1", "mu = -0.2", ">= 0"]),
    ],
)
def test_grid_refuses(car, texts, words):
    specs = [sweep.parse_sweep(t) for t in texts]
    with pytest.raises(sweep.SweepError) as info:
        sweep.grid_sets(car, specs)
    assert all(w in str(info.value) for w in words), str(info.value)


def test_mu_is_refused_where_the_friction_varies_and_mu_scale_scales_it(car):
    man = build("mu_step", duration=6.0, dt=0.01)
    with pytest.raises(sweep.SweepError, match="mu_scale") as info:
        sweep.grid_sets(car, [sweep.parse_sweep("mu=0.5,0.9")], maneuver=man)
    assert info.value.spec == "mu=0.5,0.9"
    sets = sweep.grid_sets(car, [sweep.parse_sweep("mu_scale=0.5,1.2")], maneuver=man)
    mans = sweep.member_maneuvers(man, sets, [1, 0])
    np.testing.assert_allclose(mans.mu[0], 1.2 * np.asarray(man.mu), rtol=1e-6)
    np.testing.assert_allclose(mans.mu[1], 0.5 * np.asarray(man.mu), rtol=1e-6)
    np.testing.assert_array_equal(mans.steer[0], man.steer)


# ----------------------------------------------------------------------------
# Monte Carlo


def _mc(car, texts, n, seed=0, **kw):
    return sweep.monte_carlo_sets(car, [sweep.parse_vary(t) for t in texts], n, seed, **kw)


def test_monte_carlo_is_seeded_and_member_i_does_not_depend_on_n(car):
    texts = ["m=5%", "h=0.05", "cy=45e3:55e3"]
    a, b = _mc(car, texts, 200, seed=3), _mc(car, texts, 200, seed=3)
    np.testing.assert_array_equal(a.values, b.values)
    np.testing.assert_array_equal(_mc(car, texts, 10, seed=3).values, a.values[:10])
    assert not np.any(_mc(car, texts, 200, seed=4).values == a.values)
    assert a.shape is None and a.seed == 3


def test_monte_carlo_draws_have_the_asked_spread(car):
    """200 draws: the sample mean within 4 standard errors of the asked one,
    the sample SD within 25 % (its standard error is about 5 % of the SD),
    uniform draws inside [LO, HI) reaching near both ends, and no
    correlation between parameters beyond 4 / sqrt(n)."""
    n = 200
    sets = _mc(car, ["m=5%", "h=0.05", "cy=45e3:55e3"], n, seed=1)
    m, h, cy = sets.values.T
    for x, mean, sd in ((m, 1562.0, 0.05 * 1562.0), (h, 0.5, 0.05)):
        assert abs(x.mean() - mean) < 4 * sd / np.sqrt(n)
        assert 0.75 < x.std(ddof=1) / sd < 1.25
    assert cy.min() >= 45e3 and cy.max() < 55e3
    assert cy.min() < 45e3 + 500 and cy.max() > 55e3 - 500
    assert abs(cy.mean() - 50e3) < 4 * (10e3 / np.sqrt(12)) / np.sqrt(n)
    corr = np.corrcoef(sets.values.T)
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 4 / np.sqrt(n))
    # The values are the leaves (cy on both axles), rounded to float32.
    np.testing.assert_array_equal(sets.params.vehicle.m, m.astype(np.float32))
    np.testing.assert_array_equal(sets.params.tire.cy, np.stack([cy, cy], 1).astype(np.float32))


def test_monte_carlo_refuses_a_draw_outside_the_physical_range(car):
    with pytest.raises(sweep.SweepError) as info:
        _mc(car, ["m=1%", "h=0.3"], 200)
    text = str(info.value)
    assert info.value.spec == "h=0.3"
    assert "member" in text and "h = -" in text and "smaller spread" in text, text


def test_monte_carlo_mu_about_the_manoeuvre_and_axles_that_differ(car):
    man = build("step_steer", duration=1.0, dt=0.01)
    sets = _mc(car, ["mu=0.1"], 50, maneuver=man)
    assert abs(sets.mu.mean() - 0.9) < 4 * 0.1 / np.sqrt(50)
    with pytest.raises(sweep.SweepError, match="needs the manoeuvre"):
        _mc(car, ["mu=0.1"], 5)
    uneven = car._replace(tire=car.tire._replace(cy=jnp.asarray([5e4, 6e4])))
    with pytest.raises(sweep.SweepError, match="cy_front and cy_rear"):
        _mc(uneven, ["cy=5%"], 5)
    assert _mc(uneven, ["cy_rear=5%"], 5).size == 5


# ----------------------------------------------------------------------------
# Running


def test_run_sweep_of_mu_in_padded_chunks_equals_single_runs(car):
    """Three friction values in chunks of two (the last padded and trimmed) on
    a 1 s step steer to 4 m/s^2: mu = 0.3 caps ay below mu g = 2.9 m/s^2
    while the others pass it, so a friction applied to the wrong member
    shows. The reference sets the manoeuvre's friction by hand."""
    man = build("step_steer", duration=1.0)
    sets = sweep.grid_sets(car, [sweep.parse_sweep("mu=0.3,0.6,1.0")], maneuver=man)
    config = SimConfig(output_stride=10)
    seen = []
    res = sweep.run_sweep(car, man, sets, config, chunk=2, progress=lambda *a: seen.append(a[:2]))
    assert res.chunks == 2 and res.chunk == 2 and seen == [(2, 3), (3, 3)]
    assert res.trajectory["vx"].shape == (3, 100) and res.summary["peak_abs_ay"].shape == (3,)
    peaks, last_rise = [], []
    for i, mu in enumerate((0.3, 0.6, 1.0)):
        single = simulate(car, dataclasses.replace(man, mu=jnp.full_like(man.mu, mu)), config)
        assert_member_equals(res.trajectory, i, single, f"mu = {mu}")
        ay = np.abs(np.asarray(single.ay))
        peaks.append(ay.max())
        last_rise.append(ay[-1] - ay[-2])
    # The summary's peaks are over every step, the samples' over every 10th:
    # at least those, and, ay still rising at the end, at most one more
    # sample interval's rise above them (the 10 ms after the last sample).
    summary_peaks = res.summary["peak_abs_ay"]
    assert np.all(summary_peaks >= np.array(peaks) * (1 - 1e-5)), (summary_peaks, peaks)
    assert np.all(summary_peaks <= np.array(peaks) + 1.5 * np.abs(last_rise) + 1e-4), (summary_peaks, peaks)
    assert peaks[0] < 0.3 * 9.81 < peaks[1] < peaks[2]  # friction limits the low-friction member
