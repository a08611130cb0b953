//! The server answers as its OpenAPI document says: the document passes a real validator
//! (`openapi-spec-validator`), and successes and refusals of every route (bad ids, bad JSON, bad
//! actions, unknown victims, oversized bodies, no or wrong credentials, a foreign Origin, bad
//! query values) are validated against it by `openapi-core` (tests/openapi/check_responses.py):
//! each status must be declared for its operation and each body must match its schema.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use sarmap_protocol::GeoPoint;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_answer_is_the_documented_one() {
    let Some(py) = python_with("openapi_core, openapi_spec_validator") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut cfg = config("oa", port, &dir.path().join("m.db"));
    // With an origin the KML and the WGS84 GeoJSON are served too.
    cfg.origin = Some(GeoPoint {
        lat_deg: 51.99,
        lon_deg: 4.375,
        alt_m: 43.0,
    });
    let server = start(cfg).await;
    let pubs = publisher_session(port, "oa").await;
    let run = cyberzoo_run("oa", 3.0, true);
    play(&pubs, "oa", &run).await;
    settled(&server, run.messages.len(), newest(&run)).await;
    let addr = server.http_addr;
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/openapi/check_responses.py"
    );
    let out = tokio::process::Command::new(py)
        .arg(script)
        .arg(format!("http://{addr}"))
        .arg(operator_token(addr))
        .output()
        .await
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let report: serde_json::Value = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("{e}: {text}\n{}", String::from_utf8_lossy(&out.stderr)));
    assert!(
        report["failures"].as_array().unwrap().is_empty(),
        "answers the OpenAPI document does not describe:\n{report:#}"
    );
    assert!(out.status.success(), "{report:#}");
    // The refusals were really exercised, not skipped: each status the script aimed at came back.
    let statuses: std::collections::BTreeSet<u64> = report["checked"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c[2].as_u64().unwrap())
        .collect();
    for s in [200, 400, 401, 403, 404, 413, 422] {
        assert!(statuses.contains(&s), "no {s} answer checked: {report:#}");
    }
    server.shutdown().await;
}
