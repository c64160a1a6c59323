"""``evjax demo``: every job once on the bundled defaults."""


from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable

from evjax.cli.common import DEFAULT_BATCH_DURATION, load_vehicle, road_note
from evjax.cli.estimate import EstimateSettings, run_estimate
from evjax.cli.fit import FitSettings, run_fit
from evjax.cli.simulate import RunSettings, simulate_many, simulate_one
from evjax.cli.tune import run_tune, tune_config


@dataclasses.dataclass
class DemoContext:
    """State shared by the demo's stages.

    Attributes:
      out_dir: the demo's output folder; each stage writes to
        ``out_dir/<stage name>``.
      quick: the small version (for tests).
      params: ``--params``, the car of every stage (None: the default car).
      results: each finished stage's returned dict, by stage name (a later
        stage, e.g. an estimator, can use ``results["paper"]["trajectory"]``).
    """

    out_dir: str
    quick: bool
    params: str | None = None  # the vehicle file of every stage; None: the default car
    results: dict = dataclasses.field(default_factory=dict)

    def stage_dir(self, name: str) -> str:
        return os.path.join(self.out_dir, name)


def _stage_paper(ctx: DemoContext) -> dict:
    """The paper's manoeuvre on the default vehicle: npz, CSV, plots."""
    s = RunSettings(maneuver="paper", duration=2.0 if ctx.quick else None, params=ctx.params)
    return simulate_one(s, ctx.stage_dir("paper"), title="paper manoeuvre")


def _stage_random_batch(ctx: DemoContext) -> dict:
    """A batch of random manoeuvres (1000 x 10 s; 20 x 2 s with --quick)."""
    n, duration = (20, 2.0) if ctx.quick else (1000, DEFAULT_BATCH_DURATION)
    s = RunSettings(maneuver="random", batch=n, duration=duration, seed=0, params=ctx.params)
    return simulate_many(s, ctx.stage_dir("random_batch"))


def _stage_estimation(ctx: DemoContext) -> dict:
    """The paper manoeuvre (Magic Formula truth, noisy sensors) estimated by the observer and the EKF."""
    s = EstimateSettings(maneuver="paper", duration=2.0 if ctx.quick else None, params=ctx.params)
    return run_estimate(s, ctx.stage_dir("estimation"), title="paper manoeuvre")


def _stage_tune(ctx: DemoContext) -> dict:
    """A short tuning run of the observer's gains (16 manoeuvres x 3 s, 40 steps; --quick: 4 x 1 s)."""
    if ctx.quick:
        config = tune_config(
            manoeuvres=4,
            duration=1.0,
            steps=3,
            paper_duration=1.0,
            start=0.2,
            robustness_manoeuvres=1,
            eval_every=0,
        )
    else:
        config = tune_config(manoeuvres=16, duration=3.0, steps=40, eval_every=5)
    return run_tune(config, ctx.stage_dir("tune"), params_path=ctx.params)


def _stage_fit(ctx: DemoContext) -> dict:
    """Fit cx, cy, mu of a Dugoff model to the example log (Magic Formula truth); --quick: 2 s, 3 steps."""
    if ctx.quick:
        # Compilation dominates: the default Levenberg-Marquardt (its forward-mode
        # Jacobian compiled faster than Adam's reverse-mode gradient: 25 s against
        # 42 s for this fit on the 2-core machine under load) and no standard errors.
        s = FitSettings(logs=("example",), duration=2.0, segment=0.5, steps=3, uncertainty=False,
                        params=ctx.params)
    else:
        # Huber: Dugoff cannot follow the Magic Formula truth in wheel spin,
        # and with l2 those residuals dominate the fit (README, Fitting).
        s = FitSettings(logs=("example",), steps=60, loss="huber", params=ctx.params)
    return run_fit(s, ctx.stage_dir("fit"))


#: The demo's stages, run in order: ``(name, function(ctx) -> dict)``.
#: Later stages (fitting, tuning) are appended here.
DEMO_STAGES: list[tuple[str, Callable[[DemoContext], dict]]] = [
    ("paper", _stage_paper),
    ("random_batch", _stage_random_batch),
    ("estimation", _stage_estimation),
    ("tune", _stage_tune),
    ("fit", _stage_fit),
]


def cmd_demo(args) -> int:
    if args.params is not None:  # checked before any stage compiles
        note = road_note(args.params, load_vehicle(args.params).road)
        if note:
            print(note)
    ctx = DemoContext(out_dir=args.out, quick=args.quick, params=args.params)
    t0 = time.perf_counter()
    for i, (name, stage) in enumerate(DEMO_STAGES, 1):
        print(f"[{i}/{len(DEMO_STAGES)}] {name}: {(stage.__doc__ or '').strip().splitlines()[0]}")
        ts = time.perf_counter()
        ctx.results[name] = stage(ctx)
        print(
            f"[{i}/{len(DEMO_STAGES)}] {name}: done in {time.perf_counter() - ts:.1f} s, "
            f"outputs in {os.path.abspath(ctx.stage_dir(name))}"
        )
    print(
        f"demo finished in {time.perf_counter() - t0:.1f} s; "
        f"outputs written to {os.path.abspath(ctx.out_dir)}"
    )
    return 0
