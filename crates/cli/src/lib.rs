//! The sarmap base-station command line: serve, sim, record, replay, eval, export.
