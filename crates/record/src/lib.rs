//! MCAP recordings of protocol traffic: write, read, replay.
