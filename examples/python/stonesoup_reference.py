"""Stone Soup on exactly the detections sarmap localized: a per-robot reference tracker.

The cyberzoo-foreign folder gives Stone Soup's figures for both robots fused only. This runs the
folder's reference configuration (Stone Soup constant-velocity Kalman filter, q = 0.25 m²/s³,
99.9 % chi-square gate, one track) on each robot's localized detections, with the covariance
sarmap gave each one as its measurement noise, and scores it with the folder's own metrics.py,
so each robot alone can be compared with sarmap's tracker fed the same detections.

    cargo run --release -p sarmap-eval --example foreign_localized -- DATA /tmp/loc.json
    .venv/bin/python examples/python/stonesoup_reference.py DATA /tmp/loc.json

Needs `stonesoup` (deploy/install-eval-deps.sh), numpy and shapely.
"""
import datetime
import json
import statistics
import sys
from collections import defaultdict

import numpy as np
from scipy.stats import chi2
from stonesoup.models.measurement.linear import LinearGaussian
from stonesoup.models.transition.linear import (
    CombinedLinearGaussianTransitionModel,
    ConstantVelocity,
)
from stonesoup.predictor.kalman import KalmanPredictor
from stonesoup.types.detection import Detection
from stonesoup.types.hypothesis import SingleHypothesis
from stonesoup.types.state import GaussianState
from stonesoup.updater.kalman import KalmanUpdater

GATE = chi2.ppf(0.999, 2)
Q = 0.25
T0 = datetime.datetime(2026, 1, 1)


def track(rows):
    """One track, initiated on the first detection, updated by the nearest gated detection of
    each frame; the held estimate is the state after each update (what a display shows)."""
    transition = CombinedLinearGaussianTransitionModel([ConstantVelocity(Q), ConstantVelocity(Q)])
    predictor = KalmanPredictor(transition)
    updater = KalmanUpdater(measurement_model=None)
    frames = defaultdict(list)
    for r in rows:
        frames[r[0]].append(r)
    state, est_t, est_xy = None, [], []
    for t in sorted(frames):
        when = T0 + datetime.timedelta(seconds=t)
        if state is None:
            r = frames[t][0]
            state = GaussianState(
                np.array([[r[1]], [0.0], [r[2]], [0.0]]),
                np.diag([r[3], 1.0, r[5], 1.0]),
                timestamp=when,
            )
            est_t.append(t)
            est_xy.append([r[1], r[2]])
            continue
        pred = predictor.predict(state, timestamp=when)
        best = None
        for r in frames[t]:
            model = LinearGaussian(
                ndim_state=4, mapping=(0, 2), noise_covar=np.array([[r[3], r[4]], [r[4], r[5]]])
            )
            det = Detection(np.array([[r[1]], [r[2]]]), timestamp=when, measurement_model=model)
            mp = updater.predict_measurement(pred, measurement_model=model)
            v = det.state_vector - mp.state_vector
            v = np.asarray(v, dtype=float).reshape(2)
            d2 = float(v @ np.linalg.solve(np.asarray(mp.covar, dtype=float), v))
            if d2 <= GATE and (best is None or d2 < best[0]):
                best = (d2, det, mp)
        if best is None:
            continue
        state = updater.update(SingleHypothesis(pred, best[1], measurement_prediction=best[2]))
        est_t.append(t)
        est_xy.append([float(state.state_vector[0, 0]), float(state.state_vector[2, 0])])
    return np.array(est_t), np.array(est_xy)


def main():
    data, loc = sys.argv[1], sys.argv[2]
    sys.path.insert(0, data)
    import metrics  # the folder's reference definition

    by = defaultdict(list)
    for c in json.load(open(loc)):
        gt = np.loadtxt(c["gt"], delimiter=",", skiprows=1)
        est_t, est_xy = track(c["localized"])
        m = metrics.evaluate(est_t, est_xy, gt, c["radius_m"], 2.0)
        by[(c["scenario"], c["robot"])].append(m)
    print("Stone Soup CV (q = 0.25, 99.9 % gate, one track) on sarmap's localized detections")
    print(f"{'scenario':16} {'robot':7} {'RMSE/r %':>14} {'max err m':>13} {'mean err m':>15} {'area %':>13}")
    for (scenario, robot), ms in sorted(by.items()):
        def f(k, p):
            xs = [m[k] for m in ms]
            sd = statistics.stdev(xs) if len(xs) > 1 else 0.0
            return f"{statistics.mean(xs):.{p}f} ± {sd:.{p}f}"
        print(f"{scenario:16} {robot:7} {f('rmse_r', 1):>14} {f('max_err', 2):>13} {f('mean_err', 3):>15} {f('area', 1):>13}")


if __name__ == "__main__":
    main()
