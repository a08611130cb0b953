//! Scenario engine: simulated robots, cameras and victims producing protocol messages with ground truth.
