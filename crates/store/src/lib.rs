//! Durable mission record in SQLite (WAL): observations and crew actions, replayed on start.
