"""Is the model adequate for the log? Residual whiteness and split consistency.

The standard errors of :mod:`identification.uncertainty` describe the
scatter of the fitted values for a model that can explain the log: they
leave model error out. Two checks at the optimum tell whether it does.

Whiteness, per signal s. With e_{i,t} the normalised residuals of segment
i (present samples, each wheel on its own for the wheel speeds) less
their mean over the segment (a constant offset, such as a sensor bias,
is no model error: the 0.1 deg/s bias of the yaw-rate gyro, as large as
its noise, alone gives rho_k = 0.5), the pooled autocorrelation at lag k
is

    rho_k = sum_{i,t} e_{i,t} e_{i,t+k} / sum_{i,t} e_{i,t}^2,

and the statistic is the mean of rho_1 .. rho_K, K = :data:`LAGS` (10
samples, 0.1 s at 100 Hz). White residuals give rho_k ~ N(0, 1/n), n the
pooled samples (a few thousand): |mean| below 0.05. A model that does
not explain the log leaves its error in the residuals, smooth in time,
and the mean rises towards 1. The check fails at :data:`WHITE_LIMIT`,
a margin above what a matched model leaves (0.12 at most, on the
yaw rate, against 0.52 for the example log fitted with Dugoff;
docs/identification.md): its residuals carry the model's response to
noisy inputs and noisy starting states, which is correlated too. A formal
portmanteau test (Ljung-Box) rejects those as well, at these n.

Split consistency. The segments are split into their first and second
halves (in time, across the logs in order); each half is refitted from
the optimum with the other half's residuals masked out, and per parameter

    z = (theta_1 - theta_2) / (2 se),

se the cluster-robust standard error of the whole fit (each half holds
half of the segments, so its covariance is about twice the whole's, and
their difference about four times it). The check fails where some |z|
exceeds the two-sided 3-sigma level (p = 0.0027) of Student's t with
G - 1 degrees of freedom, G the segments (se rests on G clusters: 5.5
for G = 6, 4.1 for G = 10, 3.1 for G = 100): a model that explains the
log finds the same values in both halves; one that does not finds the
effective values of what each half excites.

Where a check fails, the report carries :data:`WARNING`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: Lags of the whiteness statistic [samples].
LAGS = 10
#: Mean autocorrelation over lags 1..LAGS above which a signal's residuals
#: count as not white.
WHITE_LIMIT = 0.3
#: Two-sided tail probability of the split check's limit (3 sigma).
SPLIT_TAIL = 0.0027
#: The report's sentence where a check fails.
WARNING = ("The model does not explain this log: the fitted values are effective values, and their "
           "intervals leave model error out.")


class Adequacy(NamedTuple):
    """The model-adequacy checks of a fit (module docstring).

    Attributes:
      whiteness: per signal, the mean autocorrelation of the normalised
        residuals over lags 1..LAGS.
      split_values: (2, p) the values refitted on the first and second
        halves of the segments (NaN where there were fewer than 2 segments).
      split_z: (p,) (theta_1 - theta_2) / (2 se).
      split_limit: the |z| above which the halves disagree.
      white: per signal, whiteness <= WHITE_LIMIT.
      consistent: all |split_z| <= split_limit.
      adequate: every signal white and the halves consistent.
      warning: :data:`WARNING` where not adequate, else "".
    """

    whiteness: dict
    split_values: np.ndarray
    split_z: np.ndarray
    split_limit: float
    white: dict
    consistent: bool
    adequate: bool
    warning: str

    def lines(self, names) -> list[str]:
        """The report's lines: the statistics, then the warning where there is one."""
        w = ", ".join(f"{s} {v:.2f}" for s, v in self.whiteness.items())
        z = ", ".join(f"{n} {v:+.1f}" for n, v in zip(names, self.split_z, strict=True))
        out = [f"adequacy: residual autocorrelation (mean of lags 1-{LAGS}; limit {WHITE_LIMIT:g}): {w}",
               f"adequacy: first against second half of the segments, z (limit {self.split_limit:.1f}): {z}"]
        if self.warning:
            out.append(f"warning: {self.warning}")
        return out

    def to_json(self) -> dict:
        return dict(whiteness=self.whiteness, white=self.white, split_values=self.split_values.tolist(),
                    split_z=self.split_z.tolist(), consistent=self.consistent, adequate=self.adequate,
                    warning=self.warning, lags=LAGS, white_limit=WHITE_LIMIT, split_limit=self.split_limit)


def whiteness(residuals: dict, lags: int = LAGS) -> dict:
    """Per signal, the mean pooled autocorrelation over lags 1..``lags``.

    Args:
      residuals: ``{signal: (e, used)}``, e (N, T) or (N, T, 4) the
        normalised residuals of N segments and ``used`` their mask.
    """
    out = {}
    for s, (e, used) in residuals.items():
        if e.ndim == 3:  # each wheel on its own
            e = np.moveaxis(e, 2, 1).reshape(-1, e.shape[1])
            used = np.moveaxis(used, 2, 1).reshape(-1, used.shape[1])
        n = np.maximum(used.sum(axis=1, keepdims=True), 1)
        e = np.where(used, e - np.sum(np.where(used, e, 0.0), axis=1, keepdims=True) / n, 0.0)
        den = float(np.sum(e * e))
        if den <= 0 or e.shape[1] <= lags:
            out[s] = float("nan")
            continue
        rho = [float(np.sum(e[:, k:] * e[:, :-k])) / den for k in range(1, lags + 1)]
        out[s] = float(np.mean(rho))
    return out


def assess(residuals: dict, split_values: np.ndarray, se: np.ndarray, clusters: int) -> Adequacy:
    """The checks from the residuals, the halves' values, the whole fit's robust se and its
    number of segments."""
    from identification.uncertainty import t_quantile

    white_stat = whiteness(residuals)
    white = {s: bool(not np.isfinite(v) or v <= WHITE_LIMIT) for s, v in white_stat.items()}
    split_values = np.asarray(split_values, np.float64)
    z = (split_values[0] - split_values[1]) / np.maximum(2.0 * np.asarray(se, np.float64), 1e-300)
    limit = t_quantile(1.0 - SPLIT_TAIL / 2.0, max(clusters - 1, 1))
    consistent = bool(np.all(~(np.abs(z) > limit)))
    adequate = consistent and all(white.values())
    return Adequacy(whiteness=white_stat, split_values=split_values, split_z=z, split_limit=limit,
                    white=white, consistent=consistent, adequate=adequate,
                    warning="" if adequate else WARNING)
