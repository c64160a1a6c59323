"""The ``evjax`` parser and entry point: one subcommand per module of this package."""


from __future__ import annotations

import argparse
import os
import sys
import warnings

from evjax.cli.common import (
    DEFAULT_BATCH_STRIDE,
    DEFAULT_MEMORY_BUDGET_GIB,
    INT,
    POS_FLOAT,
    POS_INT,
    Parser,
    UsageError,
    add_one_kernel_option,
    compile_cache_dir,
    nonneg_float,
    one_kernel_wanted,
    use_compile_cache,
)
from evjax.cli.demo import cmd_demo
from evjax.cli.estimate import cmd_estimate
from evjax.cli.fit import cmd_fit
from evjax.cli.params import cmd_params
from evjax.cli.simulate import cmd_maneuvers, cmd_simulate
from evjax.cli.tune import cmd_tune
from evjax.powertrain.drives import DRIVE_NAMES


def add_params_option(p) -> None:
    """``--params FILE``: the car, a vehicle file (``evjax params show`` prints one)."""
    p.add_argument(
        "--params", metavar="FILE",
        help="the car: a vehicle file (TOML; 'evjax params show' prints a complete one); "
        "default the bundled default car",
    )


def _build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="evjax", description="Differentiable JAX simulator of a four-in-wheel-motor EV.")
    parser.add_argument(
        "--compile-cache",
        metavar="DIR",
        help="folder of the persistent compile cache, or 'off' (default: $EVJAX_COMPILE_CACHE, "
        "else ~/.cache/evjax/xla; JAX's own JAX_COMPILATION_CACHE_DIR wins). Later runs of the same "
        "programs skip their compilation",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    sim = sub.add_parser(
        "simulate", help="simulate one manoeuvre, a batch of random ones, or a sweep of the car's parameters"
    )
    source = sim.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--maneuver",
        metavar="NAME|FILE",
        help="manoeuvre name (see 'evjax maneuvers'), or a manoeuvre file (.toml: a library manoeuvre "
        "and its arguments)",
    )
    source.add_argument(
        "--inputs",
        metavar="FILE",
        help="replay an inputs file instead: a table of the manoeuvre's signals (.csv or .npz; time, steer, "
        "torque_*, brake_*, mu_*, optional slope, v_ref, speed_control, path_follow, path_X, path_Y, v0)",
    )
    sim.add_argument(
        "--interpolation",
        choices=("linear", "previous"),
        default=None,
        help="with --inputs sampled at a period other than --dt: linear between the samples (default) or "
        "previous (zero-order hold, exact for piecewise-constant inputs)",
    )
    sim.add_argument(
        "--batch", type=POS_INT, metavar="N", help="run N random manoeuvres (needs --maneuver random)"
    )
    sim.add_argument("--seed", type=INT, default=0, metavar="S", help="random seed (default 0)")
    sim.add_argument(
        "--tire", choices=("dugoff", "magic"), default=None,
        help="tire model (default: the --params file's, else dugoff); a file's tire of the other "
        "model keeps its stiffnesses",
    )
    add_params_option(sim)
    sim.add_argument(
        "--drive", choices=DRIVE_NAMES, default="lag",
        help="drive model (default lag; dtc: PMSMs under Direct Torque Control at 25 us, "
        "and a single run also writes motor.npz)",
    )
    sim.add_argument("--integrator", choices=("rk4", "euler"), default="rk4", help="integrator (default rk4)")
    sim.add_argument(
        "--duration",
        type=POS_FLOAT,
        metavar="S",
        help="duration [s] (default: the manoeuvre's own; 10 s for a batch)",
    )
    sim.add_argument("--dt", type=POS_FLOAT, default=1e-3, metavar="S", help="time step [s] (default 0.001)")
    sim.add_argument(
        "--out", metavar="DIR", help="output folder (default evjax_out/<maneuver>, or the file's name)"
    )
    sim.add_argument(
        "--stride",
        type=POS_INT,
        metavar="K",
        help=f"keep every K-th sample (default 1; {DEFAULT_BATCH_STRIDE} for a batch)",
    )
    sim.add_argument(
        "--chunk",
        type=POS_INT,
        default=None,
        metavar="N",
        help="manoeuvres per simulate_batch call (default: as many as --memory-budget allows; "
        "member i of a --seed is the same whatever the chunking)",
    )
    sim.add_argument(
        "--memory-budget",
        type=POS_FLOAT,
        default=DEFAULT_MEMORY_BUDGET_GIB,
        metavar="GIB",
        help=f"memory one chunk may use [GiB] (default {DEFAULT_MEMORY_BUDGET_GIB:g}); trajectories "
        "stream to disk chunk by chunk, so the batch itself may exceed memory",
    )
    sim.add_argument(
        "--summary-only",
        action="store_true",
        help="batch, sweep, Monte Carlo: keep only per-run statistics (summary.csv), no trajectory.npz",
    )
    sim.add_argument(
        "--sweep",
        action="append",
        metavar="NAME=LO:HI:N",
        help="sweep a parameter of the car over N evenly spaced values (both ends included) or a list "
        "NAME=V1,V2,... [SI units]; several form the full grid, one batched run (names: vehicle-file "
        "keys such as m, h, jz, kp or vehicle.m; cx, cy both axles; cx_front, cy_rear, ... one axle; mu "
        "the road friction under every wheel, mu_scale a factor on the manoeuvre's own)",
    )
    sim.add_argument(
        "--monte-carlo",
        type=POS_INT,
        metavar="N",
        help="run N parameter sets drawn from the --vary distributions (seeded by --seed)",
    )
    sim.add_argument(
        "--vary",
        action="append",
        metavar="NAME=SD",
        help="with --monte-carlo: NAME=SD normal about the car's value (SD in SI units), NAME=P%% "
        "normal with a relative SD, NAME=LO:HI uniform; the names of --sweep",
    )
    add_one_kernel_option(sim, auto=True)
    sim.set_defaults(func=cmd_simulate)

    man = sub.add_parser("maneuvers", help="list the manoeuvres")
    man.set_defaults(func=cmd_maneuvers)

    est = sub.add_parser(
        "estimate", help="run the observer and the EKF on a simulated manoeuvre, or on a log (--log)"
    )
    est.add_argument(
        "--maneuver", metavar="NAME", help="manoeuvre to simulate (default paper; see 'evjax maneuvers')"
    )
    est.add_argument(
        "--log", metavar="FILE",
        help="estimate on a log instead of a simulation: a log file (.csv, .npz, .mat; the format of "
        "'evjax fit'), or 'mbds' for the bundled real log; without wheel speeds the lateral observer runs "
        "at the log's vx, with the linear KF as baseline, else the EKF",
    )
    est.add_argument(
        "--seed", type=INT, metavar="S", help="sensor-noise seed (and the random manoeuvre's; default 0)"
    )
    est.add_argument("--noise", type=nonneg_float, metavar="F", help="sensor noise times F (default 1)")
    est.add_argument(
        "--duration", type=POS_FLOAT, metavar="S",
        help="duration [s] (default: the manoeuvre's own, or the log from --start to its end)",
    )
    est.add_argument("--start", type=nonneg_float, metavar="S", help="with --log: skip the first S seconds")
    est.add_argument(
        "--filtered", action="store_true", help="with --log: the logger's filtered ax, ay and yaw rate"
    )
    est.add_argument(
        "--gains", metavar="FILE", help="observer gains (JSON of evjax.estimation.observer.save_gains)"
    )
    est.add_argument(
        "--mu", type=POS_FLOAT, metavar="X",
        help="road friction the observer assumes (default: on a log, the --params file's [road] mu, else "
        "the --gains file's, else the bundled log's 1.2 or the default gains' 0.9)",
    )
    est.add_argument(
        "--no-ekf", dest="ekf", action="store_false",
        help="skip the Kalman-filter baseline (the EKF; the linear KF on a log)",
    )
    est.add_argument(
        "--out", metavar="DIR", help="output folder (default evjax_out/estimate/<maneuver or log>)"
    )
    add_params_option(est)
    est.set_defaults(func=cmd_estimate)

    par = sub.add_parser("params", help="print a complete vehicle file, or check one")
    par_sub = par.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = par_sub.add_parser("show", help="print a complete vehicle file (TOML, units as comments)")
    show.add_argument("--preset", default="default", metavar="NAME",
                      help="the car: default (the paper's) or mbds (the bundled real log's); default default")
    show.add_argument("--tire", choices=("dugoff", "magic"), default=None,
                      help="the tire model (default: the preset's)")
    check = par_sub.add_parser("check", help="validate a vehicle file")
    check.add_argument("file", metavar="FILE", help="the vehicle file (TOML)")
    par.set_defaults(func=cmd_params)

    tune = sub.add_parser(
        "tune", help="tune the observer's gains by gradient descent on random manoeuvres, or on a log (--log)"
    )
    tune.add_argument(
        "--log", metavar="FILE",
        help="tune to a log's own reference instead (its 'sideslip' extra, else its vy): a log file (.csv, "
        ".npz, .mat) or 'mbds' for the bundled real log; L-BFGS; default --free k_vy without wheel speeds",
    )
    tune.add_argument("--start", type=nonneg_float, metavar="S", help="with --log: skip the first S seconds")
    tune.add_argument(
        "--manoeuvres", type=POS_INT, default=None, metavar="N",
        help="random manoeuvres, split 3:1 into training and validation (default 32, at least 2)",
    )
    tune.add_argument(
        "--steps", type=POS_INT, default=100, metavar="K",
        help="largest number of Adam steps (L-BFGS iterations with --log; default 100)",
    )
    tune.add_argument(
        "--duration", type=POS_FLOAT, default=None, metavar="S",
        help="length of each manoeuvre [s] (default 4); with --log, of the log's window (default: its rest)",
    )
    tune.add_argument(
        "--seed", type=INT, default=None, metavar="S", help="seed of manoeuvres and noise (default 0)"
    )
    tune.add_argument(
        "--free", metavar="NAMES",
        help="comma-separated gains to tune "
        "(default k_vx,v_gate,v_gate_rel,a_gate,ax_gate,f_gate,tau_wheel,k_vy)",
    )
    tune.add_argument(
        "--lr", type=POS_FLOAT, default=None, metavar="X", help="peak learning rate (default 0.05)"
    )
    tune.add_argument(
        "--init", metavar="FILE", help="start from these gains (JSON of evjax.estimation.observer.save_gains)"
    )
    tune.add_argument(
        "--paper-duration", type=nonneg_float, default=None, metavar="S",
        help="length of the paper manoeuvre in the tables [s] (default 10; 0 to leave it out)",
    )
    tune.add_argument(
        "--out", metavar="DIR", default=os.path.join("evjax_out", "tune"),
        help="output folder (default evjax_out/tune)",
    )
    add_one_kernel_option(tune)
    add_params_option(tune)
    tune.set_defaults(func=cmd_tune)

    fit = sub.add_parser("fit", help="fit tire and vehicle parameters to logs by gradient descent")
    fit.add_argument(
        "logs", nargs="+", metavar="LOG",
        help="log files (.csv, .npz, .mat; format in the README), or 'example' / 'mbds' for the bundled "
        "example log / real log (mbds: lateral-only, the logged car's parameters)",
    )
    fit.add_argument(
        "--free", default="cx,cy,mu", metavar="NAMES",
        help="comma-separated free parameters: cx, cy (both axles), cx_front, cx_rear, cy_front, cy_rear, "
        "mu, jz, h, eps_r, and with --tire magic c_x, c_y, e_x, e_y (the shape and curvature factors, "
        "shared by all tires) (default cx,cy,mu)",
    )
    fit.add_argument(
        "--tire", choices=("dugoff", "magic"), default=None,
        help="the fit's tire model (default: the --params file's, else dugoff); a file's tire of the "
        "other model keeps its stiffnesses (magic: the default shape factors)",
    )
    fit.add_argument("--segment", type=POS_FLOAT, default=1.0, metavar="S",
                     help="multiple-shooting segment length [s] (default 1)")
    fit.add_argument("--optimizer", choices=("lm", "lbfgs", "adam"), default="lm",
                     help="optimiser: lm (Levenberg-Marquardt, exact Jacobian), lbfgs or adam (for many free "
                     "parameters) (default lm)")
    fit.add_argument("--steps", type=POS_INT, default=100, metavar="K", help="most iterations (default 100)")
    fit.add_argument("--loss", choices=("l2", "huber", "cauchy"), default="l2", help="loss (default l2)")
    fit.add_argument("--lateral", action="store_true",
                     help="lateral-only fit: vx follows the log (for logs without wheel speeds or torques)")
    fit.add_argument("--mu", type=POS_FLOAT, default=None, metavar="X",
                     help="road friction of the logs, the start when mu is free (default: the --params "
                     "file's [road] mu, else 0.9)")
    fit.add_argument("--mask-missing", action="store_true",
                     help="leave missing values and time gaps out of the fit instead of refusing the log")
    fit.add_argument("--start", type=nonneg_float, metavar="S", help="skip the first S seconds of each log")
    fit.add_argument("--duration", type=POS_FLOAT, metavar="S", help="use S seconds of each log")
    fit.add_argument("--out", metavar="DIR", default=os.path.join("evjax_out", "fit"),
                     help="output folder (default evjax_out/fit)")
    add_one_kernel_option(fit)
    add_params_option(fit)
    fit.set_defaults(func=cmd_fit)

    demo = sub.add_parser(
        "demo",
        help="the paper manoeuvre, a batch of 1000 random manoeuvres, the estimator on the paper manoeuvre",
    )
    demo.add_argument(
        "--out",
        metavar="DIR",
        default=os.path.join("evjax_out", "demo"),
        help="output folder (default evjax_out/demo)",
    )
    demo.add_argument("--quick", action="store_true", help="small version for tests: 2 s runs, a batch of 20")
    add_params_option(demo)
    demo.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 2 bad arguments)."""
    # One XLA host device per core, before JAX's first computation: batches
    # are sharded over them (evjax.parallel); a single run uses one.
    from evjax.parallel import use_all_cores

    use_all_cores()
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2), already printed
        return exc.code if isinstance(exc.code, int) else 2
    if one_kernel_wanted(args):
        # Each rollout loop compiled as one kernel: faster runs, slower
        # compiles (evjax.parallel.one_kernel_loops). Called in-process
        # after JAX has started (tests), it cannot act: the command then
        # runs as before, without the warning.
        from evjax.parallel import one_kernel_loops

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            one_kernel_loops()
    use_compile_cache(compile_cache_dir(args.compile_cache))
    try:
        return args.func(args)
    except UsageError as exc:
        print(f"evjax {args.command}: error: {exc}", file=sys.stderr)
        return 2
