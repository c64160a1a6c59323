"""Tests of :mod:`evjax.cli.common`: the one-kernel choice and the compile cache, shared by the commands.

The one-kernel loops are chosen by themselves from the number of
vehicle-steps a command asks for, on CPUs only; the compile cache's folder
comes from the option, the environment or the XDG default, in that order,
and a second run in a fresh process is served from it with the same
results (subprocesses, each with its own JAX).
"""

import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from evjax import cli
from evjax.cli.common import one_kernel_wanted, use_compile_cache
from evjax.cli.parser import _build_parser


@pytest.mark.parametrize(
    "argv, wanted",
    [
        (["simulate", "--maneuver", "random", "--batch", "30000"], True),  # 3e8 vehicle-steps
        (["simulate", "--maneuver", "random", "--batch", "10000"], False),  # 1e8
        (["simulate", "--maneuver", "random", "--batch", "10000", "--duration", "20"], True),
        (["simulate", "--maneuver", "random", "--batch", "10000", "--dt", "0.002", "--duration", "20"],
         False),
        (["simulate", "--maneuver", "random", "--batch", "30000", "--no-one-kernel-loops"], False),
        (["simulate", "--maneuver", "random", "--batch", "3", "--one-kernel-loops"], True),
        (["simulate", "--maneuver", "step_steer"], False),
        (["tune"], False),
        (["tune", "--one-kernel-loops"], True),
    ],
)
def test_one_kernel_loops_by_itself_for_big_batches(argv, wanted, capsys, monkeypatch):
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")  # the automatic choice is for CPUs
    args = _build_parser().parse_args(argv)
    assert one_kernel_wanted(args) is wanted
    said = "one-kernel loops on" in capsys.readouterr().err
    assert said == (wanted and "--one-kernel-loops" not in argv)  # the automatic choice is announced


def test_one_kernel_loops_not_by_itself_where_an_accelerator_may_run(monkeypatch):
    big = ["simulate", "--maneuver", "random", "--batch", "30000"]
    monkeypatch.setenv("JAX_PLATFORMS", "cuda")
    assert one_kernel_wanted(_build_parser().parse_args(big)) is False
    assert one_kernel_wanted(_build_parser().parse_args(big + ["--one-kernel-loops"])) is True
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    assert one_kernel_wanted(_build_parser().parse_args(big)) is True


def test_compile_cache_folder_by_option_environment_and_default(tmp_path):
    home = str(tmp_path / "xdg")
    assert cli.compile_cache_dir(None, {"XDG_CACHE_HOME": home}) == str(tmp_path / "xdg" / "evjax" / "xla")
    assert cli.compile_cache_dir(None, {}) == str(pathlib.Path.home() / ".cache" / "evjax" / "xla")
    for off in ("off", " OFF ", "0", "no", "false", "None", ""):
        assert cli.compile_cache_dir(None, {cli.COMPILE_CACHE_ENV: off, "XDG_CACHE_HOME": home}) is None, off
        assert cli.compile_cache_dir(off, {cli.COMPILE_CACHE_ENV: str(tmp_path)}) is None, off
    env = {cli.COMPILE_CACHE_ENV: str(tmp_path / "env"), "XDG_CACHE_HOME": home}
    assert cli.compile_cache_dir(None, env) == str(tmp_path / "env")
    assert cli.compile_cache_dir(str(tmp_path / "opt"), env) == str(tmp_path / "opt")  # the option wins
    assert cli.compile_cache_dir("rel/dir", {}) == str(pathlib.Path.cwd() / "rel" / "dir")


def _cli_subprocess(args, env_extra, cwd):
    unset = ("EVJAX_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR")
    env = {k: v for k, v in os.environ.items() if k not in unset}
    env.update(env_extra, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "evjax", *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def test_compile_cache_second_run_is_served_from_it_with_the_same_results(tmp_path):
    cache = tmp_path / "cache"
    run = ["simulate", "--maneuver", "step_steer", "--duration", "0.3"]
    # JAX_LOG_COMPILES makes JAX report each persistent-cache hit on stderr.
    log = {"JAX_LOG_COMPILES": "1"}
    first = _cli_subprocess(["--compile-cache", str(cache), *run, "--out", "a"], log, tmp_path)
    assert first.returncode == 0, first.stderr
    assert "Persistent compilation cache hit" not in first.stderr
    assert any(cache.iterdir()), "the first run cached nothing"
    second = _cli_subprocess(run + ["--out", "b"], {cli.COMPILE_CACHE_ENV: str(cache), **log}, tmp_path)
    assert second.returncode == 0, second.stderr
    assert "Persistent compilation cache hit" in second.stderr
    a, b = np.load(tmp_path / "a" / "trajectory.npz"), np.load(tmp_path / "b" / "trajectory.npz")
    assert sorted(a.files) == sorted(b.files)
    for key in a.files:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_compile_cache_leaves_a_configured_jax_cache_alone(tmp_path):
    # This process's cache is set (tests/conftest.py), as JAX_COMPILATION_CACHE_DIR
    # or a calling program would set it: evjax neither replaces it nor makes its folder.
    import jax

    before = jax.config.jax_compilation_cache_dir
    assert before
    assert use_compile_cache(str(tmp_path / "ours")) is None
    assert jax.config.jax_compilation_cache_dir == before and not (tmp_path / "ours").exists()


def test_compile_cache_off_or_unusable_runs_without_one(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    run = ["maneuvers"]
    bad = _cli_subprocess(["--compile-cache", str(blocker / "sub"), *run], {}, tmp_path)
    assert bad.returncode == 0, bad.stderr
    assert "compile cache off: cannot use" in bad.stderr and str(blocker / "sub") in bad.stderr
    xdg = tmp_path / "xdg"
    off = _cli_subprocess(run, {cli.COMPILE_CACHE_ENV: "off", "XDG_CACHE_HOME": str(xdg)}, tmp_path)
    assert off.returncode == 0 and off.stderr == "", off.stderr
    assert not xdg.exists()
    default = _cli_subprocess(run, {"XDG_CACHE_HOME": str(xdg)}, tmp_path)
    assert default.returncode == 0, default.stderr
    assert (xdg / "evjax" / "xla").is_dir()
