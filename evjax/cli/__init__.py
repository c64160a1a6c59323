"""The ``evjax`` command line: simulate manoeuvres, list them, run the demo.

Commands::

    evjax simulate --maneuver NAME|FILE.toml [--batch N] [--seed S] [--tire dugoff|magic]
                   [--drive ideal|lag|dtc] [--integrator rk4|euler] [--duration S]
                   [--dt S] [--out DIR] [--stride K] [--chunk N]
    evjax simulate --inputs FILE [--interpolation linear|previous] [--dt S] [--out DIR] ...
    evjax maneuvers
    evjax estimate [--maneuver NAME] [--seed S] [--noise F] [--duration S]
                   [--gains FILE] [--no-ekf] [--out DIR]
    evjax estimate --log FILE|mbds [--start S] [--duration S] [--filtered]
                   [--gains FILE] [--no-ekf] [--out DIR]
    evjax tune [--manoeuvres N] [--steps K] [--duration S] [--seed S]
               [--free k_vx,k_vy,...] [--lr X] [--init FILE] [--paper-duration S] [--out DIR]
    evjax demo [--out DIR] [--quick]

Every command also takes ``evjax --compile-cache DIR|off COMMAND ...``.

``tune`` tunes the observer's gains with Adam on the estimation error of
vx and vy over random manoeuvres (:mod:`identification.tuning`), printing
a progress line per step to stderr and before/after RMSE tables (the
validation set, the paper manoeuvre, friction outside the training range)
to stdout, and writes ``gains.json`` (for ``estimate --gains``),
``tune.json`` (history and tables) and ``loss.png``.

``--inputs`` replays an inputs file (:mod:`evjax.maneuvers.inputs`: a
CSV or npz table of the manoeuvre's signals), ``--maneuver FILE.toml``
runs a manoeuvre file (:mod:`evjax.maneuvers.file`: a library manoeuvre
and its arguments).

A single run writes ``trajectory.npz`` (every :class:`~evjax.Trajectory`
field, full precision), ``trajectory.csv`` (one row per sample, units in
the header), PNG plots and ``run.json`` (the settings and timings). A batch
(``--batch N``, random manoeuvres only) runs in chunks of ``--chunk``
manoeuvres with :func:`evjax.simulate_batch`, printing progress to stderr,
and writes ``trajectory.npz`` with a leading batch axis, ``summary.csv``
(one row of statistics per run), histograms and ``run.json``.

``estimate`` simulates a manoeuvre (truth: Magic Formula tire, measured by
the default sensors of :mod:`evjax.estimation.sensors`, noise times ``--noise``),
runs the observer (gains from ``--gains``, a file of
:func:`evjax.estimation.observer.save_gains`) and the EKF, and writes
``estimates.npz`` (keys ``observer_*``, ``ekf_*``, ``truth_*``,
``meas_*``: :func:`evjax.estimation.save_estimates`), ``errors.json``
(RMSE and maximum error per signal, the settings) and the paper's figures
3-9 as PNG; it prints the error table. With ``--log`` it runs on a log
instead (today the bundled real log's layout; ``mbds`` names the bundled
one): the lateral observer at the log's vx and the linear single-track KF,
against the log's measured sideslip (``ref_*`` keys, ``lkf_*`` for the
KF, ``sideslip.png``).

Units are SI throughout, frames as in MODEL.md section 1 (ISO 8855 body
frame; wheels FL, FR, RL, RR). The CLI runs in JAX's default float32 and
never changes JAX's numerics. It keeps compiled programs in a persistent
cache folder (:func:`compile_cache_dir`: ``~/.cache/evjax/xla`` unless
``evjax --compile-cache DIR|off`` or ``EVJAX_COMPILE_CACHE`` says
otherwise), so that a later run skips their compilation.

Bad arguments print one line ``evjax <command>: error: <option>: <problem>``
to stderr and return exit status 2.
"""

from evjax.cli.common import COMPILE_CACHE_ENV as COMPILE_CACHE_ENV
from evjax.cli.common import UsageError as UsageError
from evjax.cli.common import compile_cache_dir as compile_cache_dir
from evjax.cli.demo import DEMO_STAGES as DEMO_STAGES
from evjax.cli.parser import main as main
