#!/usr/bin/env python3
"""Stone Soup comparison: a constant-velocity Kalman filter run on the same localized
measurement streams sarmap's tracker saw, scored like `sarmap eval` (RMSE/r, extreme deviation,
mean error against the truth at the measurement times).

Usage:
    sarmap eval cyberzoo --seeds 5 --dump-measurements /tmp/dump.json
    python3 tests/eval/stonesoup_compare.py /tmp/dump.json [--json]

The dump holds, per (scenario, seed, variant): measurements (t_s, x, y, cov_xx, cov_xy, cov_yy),
truth (t_s, x, y) at 50 Hz and sarmap's own track (t_s, x, y). Stone Soup gets every
measurement with its own covariance, a single track started on the first measurement confirmed by the next one, and
gating: a measurement whose Mahalanobis distance exceeds the 99.9 % chi-square gate is skipped
(clutter), as sarmap's gate does. Process noise: white acceleration, q = 0.5 m^2/s^3.
"""
import json
import sys
from collections import defaultdict
from datetime import datetime, timedelta

import numpy as np
from stonesoup.models.measurement.linear import LinearGaussian
from stonesoup.models.transition.linear import (
    CombinedLinearGaussianTransitionModel, ConstantVelocity)
from stonesoup.predictor.kalman import KalmanPredictor
from stonesoup.types.detection import Detection
from stonesoup.types.hypothesis import SingleHypothesis
from stonesoup.types.state import GaussianState
from stonesoup.updater.kalman import KalmanUpdater

GATE = 13.8  # chi-square, 2 dof, 99.9 %
Q = 0.5
T0 = datetime(2026, 1, 1)


def track(meas):
    tm = CombinedLinearGaussianTransitionModel([ConstantVelocity(Q), ConstantVelocity(Q)])
    pred, upd = KalmanPredictor(tm), KalmanUpdater(None)
    # Start on the first measurement confirmed by the next one (0.3 m), so clutter cannot seed it.
    start = next((i for i in range(len(meas) - 1)
                  if np.hypot(meas[i + 1][1] - meas[i][1], meas[i + 1][2] - meas[i][2]) < 0.3), 0)
    meas = meas[start:]
    m0 = meas[0]
    state = GaussianState(np.array([[m0[1]], [0.0], [m0[2]], [0.0]]),
                          np.diag([max(m0[3], 1e-4), 1.0, max(m0[5], 1e-4), 1.0]),
                          timestamp=T0 + timedelta(seconds=m0[0]))
    out = [(m0[0], m0[1], m0[2])]
    for t, x, y, cxx, cxy, cyy in meas[1:]:
        ts = T0 + timedelta(seconds=t)
        if ts < state.timestamp:
            continue
        cov = np.array([[cxx, cxy], [cxy, cyy]])
        mm = LinearGaussian(ndim_state=4, mapping=(0, 2), noise_covar=cov)
        p = pred.predict(state, timestamp=ts)
        det = Detection(np.array([[x], [y]]), timestamp=ts, measurement_model=mm)
        h = SingleHypothesis(p, det)
        mp = upd.predict_measurement(p, measurement_model=mm)
        r = det.state_vector - mp.state_vector
        d2 = (np.asarray(r, float).T @ np.linalg.inv(np.asarray(mp.covar, float)) @ np.asarray(r, float)).item()
        if d2 > GATE:
            state = p
            continue
        state = upd.update(h)
        out.append((t, float(state.state_vector[0, 0]), float(state.state_vector[2, 0])))
    return out


def errors(est, truth):
    tt = np.array([s[0] for s in truth])
    tx = np.array([s[1] for s in truth])
    ty = np.array([s[2] for s in truth])
    e = []
    for t, x, y in est:
        if t < tt[0] or t > tt[-1]:
            continue
        e.append(np.hypot(x - np.interp(t, tt, tx), y - np.interp(t, tt, ty)))
    e = np.array(e)
    return float(np.sqrt(np.mean(e ** 2))), float(e.max()), float(e.mean())


def main():
    dumps = json.load(open(sys.argv[1]))
    res = defaultdict(lambda: defaultdict(list))
    for d in dumps:
        if not d["measurements"] or not d.get("radius_m"):
            continue
        meas = sorted(d["measurements"], key=lambda m: m[0])
        r = d["radius_m"]
        ss = errors(track(meas), d["truth"])
        sm = errors([tuple(p) for p in d["track"]], d["truth"]) if d["track"] else (np.nan,) * 3
        key = (d["scenario"], d["variant"])
        res[key]["stonesoup_rmse_over_r"].append(ss[0] / r)
        res[key]["stonesoup_extreme_m"].append(ss[1])
        res[key]["sarmap_rmse_over_r"].append(sm[0] / r)
        res[key]["sarmap_extreme_m"].append(sm[1])
    table = {f"{k[0]}/{k[1]}": {m: [float(np.mean(v)), float(np.std(v, ddof=1) if len(v) > 1 else 0.0)]
                                for m, v in ms.items()} for k, ms in res.items()}
    if "--json" in sys.argv:
        print(json.dumps(table, indent=2))
        return
    print(f"{'scenario/variant':<34} {'sarmap RMSE/r':>16} {'StoneSoup RMSE/r':>18} {'sarmap ext (m)':>16} {'StoneSoup ext (m)':>18}")
    for k, m in table.items():
        f = lambda n, pct: (f"{100*m[n][0]:.1f} ± {100*m[n][1]:.1f} %" if pct else f"{m[n][0]:.3f} ± {m[n][1]:.3f}")
        print(f"{k:<34} {f('sarmap_rmse_over_r', 1):>16} {f('stonesoup_rmse_over_r', 1):>18} "
              f"{f('sarmap_extreme_m', 0):>16} {f('stonesoup_extreme_m', 0):>18}")


if __name__ == "__main__":
    main()
