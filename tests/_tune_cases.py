"""The tuning run shared by the tuner's tests (identification.tuning and ``evjax tune``).

One tuning run on a fixed seed (float32, one device), computed once per
pytest process (``functools.cache``) and read, never changed, by
tests/identification/test_tuning.py; tests/cli/test_tune.py runs
``evjax tune`` with the same shapes after it, so that it reuses the
run's compiled functions.
"""

import functools

from identification import tuning

#: The fixture's run: 40 random manoeuvres of 3 s (30 to train on, 10 to
#: validate), 40 Adam steps; the paper manoeuvre over the same 3 s.
CONFIG = dict(manoeuvres=40, duration=3.0, steps=40, seed=0, paper_duration=3.0, shard=False)


@functools.cache
def tuning_result():
    """The run on CONFIG, its progress lines kept as ``progress_lines``."""
    lines = []
    res = tuning.tune(tuning.TuneConfig(**CONFIG), progress=lines.append)
    res.progress_lines = lines
    return res
