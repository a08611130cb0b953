//! Multi-target tracking: Kalman filter with EMA output, gating, global-nearest-neighbour assignment, track life cycle.
