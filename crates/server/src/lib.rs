//! The sarmap base-station server: Zenoh ingest, fusion, durable record, HTTP API and live push.
