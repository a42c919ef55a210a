"""How much of the landing residual the learning's query can predict at all.

Learning can take out of the landing spread only what the query q predicts of the residual; the
rest (the execution's and the landing observation's noise, perception's error, what the query
does not hold, such as an unseen spin's part the incoming flight does not show) stays in every
compensated return. So the held-out error of the best predictor of the residual from q bounds
from below the spread full compensation can reach.

On a memory of an experiment (records in the order they were learned), the first `fit_share`
fit and the rest are predicted, along y (the table's length, the landing frame's Y):
- the mean of the fitted residuals (what a constant correction leaves);
- a global linear model of the standardised q, ridge-regularised (Hoerl & Kennard 1970): the
  residual's smooth dependence on the incoming ball and the stroke, fitted on every record;
- the configured estimator (app/strategy/dwa.py) built on the fitted records.
"""

from __future__ import annotations

import numpy as np

from ttbot.strategy.dwa import DwaEstimator
from ttbot.strategy.learning import ALL_FEATURES, LearningConfig, features_of
from ttbot.strategy.memory import Memory

RIDGE = 10.0  # of the global linear model, in standardised units (0.1-100 move its error by under 3 %)


def held_out_errors(memory: Memory, learn: LearningConfig, fit_share: float = 0.6) -> dict[str, float]:
    """RMS error [m] along y of each predictor on the held-out records, and the counts."""
    names = features_of(learn)
    q, r = memory.column(*names), memory.column("residual_x", "residual_y")
    if learn.follow == "level":  # the memory learns what the level did not take up
        r = r - memory.column("level_x", "level_y")
    cut = int(fit_share * len(q))
    if cut < len(names) + 2 or len(q) - cut < 2:
        raise ValueError(f"{len(q)} records are too few to fit and hold out")
    mu, sd = q[:cut].mean(axis=0), np.maximum(q[:cut].std(axis=0), 1e-9)
    a = np.c_[np.ones(cut), (q[:cut] - mu) / sd]
    b = np.c_[np.ones(len(q) - cut), (q[cut:] - mu) / sd]
    penalty = RIDGE * np.eye(a.shape[1])
    penalty[0, 0] = 0.0  # the intercept is not shrunk
    beta = np.linalg.solve(a.T @ a + penalty, a.T @ r[:cut, 1])  # ridge: (A'A + lambda I) beta = A'y
    pick = [ALL_FEATURES.index(name) for name in names]
    with np.errstate(divide="ignore"):  # weight 0: scale inf, the feature ignored (as the learner does)
        scale = (
            np.maximum(q[:cut].std(axis=0), np.array(learn.feature_floor)[pick]) / np.array(learn.feature_weights)[pick]
        )
    estimator = DwaEstimator(q[:cut], r[:cut], scale, learn.settings())
    local = np.array([estimator.estimate(x).dp[1] for x in q[cut:]])
    truth = r[cut:, 1]

    def rms(pred) -> float:
        return float(np.sqrt(np.mean(np.square(pred - truth))))

    return {
        "fitted": cut,
        "held_out": len(q) - cut,
        "mean": rms(r[:cut, 1].mean()),
        "global_linear": rms(b @ beta),
        "estimator": rms(local),
    }
