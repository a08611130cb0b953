#![allow(clippy::unwrap_used)]
//! Crew access on HTTP against a real server on loopback: roles, the Origin rule, bounds,
//! rate limits, the login cookie, and the count of every refusal.

mod common;

use common::*;
use sarmap_server::{Role, TokenConfig, new_token, token_sha256_hex};

/// A server with one victim on the map and a viewer token `medic-1`; returns it with the
/// viewer token and the victim's id.
async fn with_victim(mission: &str, dir: &std::path::Path) -> (sarmap_server::Server, String, u64) {
    let port = free_port();
    let viewer = new_token().unwrap();
    let mut cfg = config(mission, port, &dir.join("m.db"));
    cfg.auth.tokens.push(TokenConfig {
        name: "medic-1".into(),
        role: Role::Viewer,
        sha256: token_sha256_hex(&viewer),
    });
    let server = start(cfg).await;
    let pubs = publisher_session(port, mission).await;
    let run = cyberzoo_run(mission, 3.0, false);
    play(&pubs, mission, &run).await;
    settled(&server, run.messages.len(), newest(&run)).await;
    let v = get_json(server.http_addr, "/api/v1/victims").await;
    let id = v["victims"][0]["id"].as_u64().unwrap();
    (server, viewer, id)
}

fn error_of(a: &Answer) -> String {
    let j: serde_json::Value = serde_json::from_str(&a.body)
        .unwrap_or_else(|e| panic!("refusal {} without a JSON body ({e}): {}", a.status, a.body));
    j["error"]
        .as_str()
        .unwrap_or_else(|| panic!("no `error` in {}", a.body))
        .to_string()
}

async fn crew_actions(addr: std::net::SocketAddr) -> u64 {
    get_json(addr, "/api/v1/mission").await["record"]["crew_actions"]
        .as_u64()
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_an_operator_writes_and_only_a_viewer_reads() {
    let dir = tempfile::tempdir().unwrap();
    let (server, viewer, id) = with_victim("acc", dir.path()).await;
    let addr = server.http_addr;
    let op = format!("Bearer {}", operator_token(addr));
    let vb = format!("Bearer {viewer}");
    let path = format!("/api/v1/victims/{id}/actions");
    let confirm = r#"{"action":"confirm","author":"medic-1"}"#;

    // Reads: a viewer or an operator; nothing else. /healthz and the UI stay open.
    let a = raw(addr, "GET", "/api/v1/victims", &[], "").await;
    assert_eq!(a.status, 401);
    assert!(error_of(&a).contains("sign in"), "{}", a.body);
    assert_eq!(a.headers("www-authenticate"), ["Bearer realm=\"sarmap\""]);
    assert_eq!(raw(addr, "GET", "/metrics", &[], "").await.status, 401);
    assert_eq!(
        raw(addr, "GET", "/api/v1/events", &[], "").await.status,
        401
    );
    assert_eq!(raw(addr, "GET", "/healthz", &[], "").await.status, 200);
    assert_eq!(
        raw(addr, "GET", "/api/v1/openapi.json", &[], "")
            .await
            .status,
        200
    );
    let a = raw(
        addr,
        "GET",
        "/api/v1/victims",
        &[("Authorization", &vb)],
        "",
    )
    .await;
    assert_eq!(a.status, 200, "{}", a.body);

    // Writes: an operator only.
    let before = crew_actions(addr).await;
    let a = raw(addr, "POST", &path, &[], confirm).await;
    assert_eq!(a.status, 401);
    error_of(&a);
    let a = raw(
        addr,
        "POST",
        &path,
        &[("Authorization", "Bearer garbage")],
        confirm,
    )
    .await;
    assert_eq!(a.status, 401);
    assert_eq!(error_of(&a), "unknown token");
    let a = raw(addr, "POST", &path, &[("Authorization", &vb)], confirm).await;
    assert_eq!(a.status, 403);
    assert!(error_of(&a).contains("needs an operator"), "{}", a.body);
    assert_eq!(
        crew_actions(addr).await,
        before,
        "nothing refused was recorded"
    );
    let v = get_json(addr, &format!("/api/v1/victims/{id}")).await;
    assert_ne!(v["victim"]["status"], "confirmed");

    // A foreign page cannot write even with a token it should not have; the own origin can.
    let evil = [
        ("Authorization", op.as_str()),
        ("Origin", "http://evil.example"),
    ];
    let a = raw(addr, "POST", &path, &evil, confirm).await;
    assert_eq!(a.status, 403);
    assert!(error_of(&a).contains("evil.example"), "{}", a.body);
    let own = format!("http://{addr}");
    let a = raw(
        addr,
        "POST",
        &path,
        &[("Authorization", &op), ("Origin", &own)],
        confirm,
    )
    .await;
    assert_eq!(a.status, 200, "{}", a.body);
    let v: serde_json::Value = serde_json::from_str(&a.body).unwrap();
    assert_eq!(v["status"], "confirmed");
    assert_eq!(crew_actions(addr).await, before + 1);

    // Every string a crew sends is bounded: refused whole, nothing recorded.
    let long_author = format!(r#"{{"action":"confirm","author":"{}"}}"#, "a".repeat(65));
    let a = raw(addr, "POST", &path, &[("Authorization", &op)], &long_author).await;
    assert_eq!(a.status, 422);
    assert!(error_of(&a).contains("`author` is 65 bytes"), "{}", a.body);
    let long_note = format!(r#"{{"action":"note","text":"{}"}}"#, "n".repeat(2001));
    let a = raw(addr, "POST", &path, &[("Authorization", &op)], &long_note).await;
    assert_eq!(a.status, 422, "{}", a.body);
    let ctl = r#"{"action":"confirm","author":"a\u0007b"}"#;
    let a = raw(addr, "POST", &path, &[("Authorization", &op)], ctl).await;
    assert_eq!(a.status, 422, "{}", a.body);
    // The body as a whole: past http.max_body_bytes (64 KiB) it is refused before it is read.
    let huge = format!(r#"{{"action":"note","text":"{}"}}"#, "x".repeat(200 * 1024));
    let a = raw(addr, "POST", &path, &[("Authorization", &op)], &huge).await;
    assert_eq!(a.status, 413);
    error_of(&a);
    assert_eq!(crew_actions(addr).await, before + 1);

    // The live push: a foreign Origin is refused on the WebSocket upgrade and on SSE.
    assert_eq!(
        live_socket(addr, &[("origin", "http://evil.example")])
            .await
            .err(),
        Some(403)
    );
    assert_eq!(live_socket_with(addr, &[]).await.err(), Some(401));
    assert!(live_socket(addr, &[("origin", own.as_str())]).await.is_ok());
    let viewer_ws = format!("Bearer {viewer}");
    assert!(
        live_socket_with(addr, &[("authorization", viewer_ws.as_str())])
            .await
            .is_ok()
    );
    let a = raw(addr, "GET", "/api/v1/events", &evil, "").await;
    assert_eq!(a.status, 403);

    // Security headers on every response, the static files' and the refusals' included.
    for a in [
        raw(addr, "GET", "/healthz", &[], "").await,
        raw(addr, "GET", "/api/v1/victims", &[], "").await,
    ] {
        assert_eq!(a.headers("x-content-type-options"), ["nosniff"]);
        assert_eq!(a.headers("x-frame-options"), ["DENY"]);
        assert_eq!(a.headers("referrer-policy"), ["no-referrer"]);
        let csp = a.headers("content-security-policy").join(";");
        assert!(csp.contains("script-src 'self'"), "{csp}");
        assert!(csp.contains("frame-ancestors 'none'"), "{csp}");
    }

    // Every refusal is counted with its reason.
    let (_, m) = http(addr, "GET", "/metrics", None).await;
    for (status, reason) in [
        (401, "no_credentials"),
        (401, "bad_token"),
        (403, "forbidden_role"),
        (403, "bad_origin"),
        (422, "field_too_long"),
        (422, "bad_field"),
        (413, "body_too_large"),
    ] {
        let series =
            format!("sarmap_http_refused_total{{status=\"{status}\",reason=\"{reason}\"}} ");
        assert!(metric(&m, &series) >= 1.0, "{series} not counted:\n{m}");
    }
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn failed_authentications_and_writes_are_rate_limited() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config("rl", free_port(), &dir.path().join("m.db"));
    // Budgets refill at these rates per minute: the requests below come far faster on any
    // machine (a refill of one needs 20 s).
    cfg.auth.failed_auth_per_minute = 3;
    cfg.auth.writes_per_minute = 2;
    let server = start(cfg).await;
    let addr = server.http_addr;
    let op = format!("Bearer {}", operator_token(addr));

    // Writes per token: two, then 429 (an unknown victim still spends the budget: the request
    // passed the guard).
    let w = |auth: String| async move {
        raw(
            addr,
            "POST",
            "/api/v1/victims/999/actions",
            &[("Authorization", &auth)],
            r#"{"action":"confirm"}"#,
        )
        .await
    };
    assert_eq!(w(op.clone()).await.status, 404);
    assert_eq!(w(op.clone()).await.status, 404);
    let a = w(op.clone()).await;
    assert_eq!(a.status, 429);
    assert!(error_of(&a).contains("writes per minute"), "{}", a.body);
    // Reads are not writes.
    assert_eq!(
        raw(
            addr,
            "GET",
            "/api/v1/victims",
            &[("Authorization", &op)],
            ""
        )
        .await
        .status,
        200
    );

    // Failed authentications per address: three, then 429 even for a good token or a login.
    for _ in 0..3 {
        let a = raw(
            addr,
            "GET",
            "/api/v1/victims",
            &[("Authorization", "Bearer nope")],
            "",
        )
        .await;
        assert_eq!(a.status, 401);
    }
    let a = raw(
        addr,
        "GET",
        "/api/v1/victims",
        &[("Authorization", &op)],
        "",
    )
    .await;
    assert_eq!(a.status, 429);
    error_of(&a);
    let login = format!(r#"{{"token":"{}"}}"#, operator_token(addr));
    assert_eq!(
        raw(addr, "POST", "/api/v1/session", &[], &login)
            .await
            .status,
        429
    );
    let (_, m) = {
        // The metrics need a token too, and this address is blocked: read them in-process.
        let mut body = String::new();
        server.shared.auth.render_metrics(&mut body);
        (200, body)
    };
    assert!(
        metric(
            &m,
            "sarmap_http_refused_total{status=\"429\",reason=\"rate_limited_auth\"} "
        ) >= 2.0,
        "{m}"
    );
    assert!(
        metric(
            &m,
            "sarmap_http_refused_total{status=\"429\",reason=\"rate_limited_writes\"} "
        ) >= 1.0,
        "{m}"
    );
    server.shutdown().await;
}

fn session_cookie(a: &Answer) -> String {
    let set = a.headers("set-cookie");
    assert_eq!(set.len(), 1, "{set:?}");
    set[0]
        .split(';')
        .next()
        .unwrap()
        .trim()
        .strip_prefix("sarmap_session=")
        .unwrap()
        .to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_login_exchanges_the_token_for_a_strict_cookie_that_survives_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("m.db");
    let server = start(config("li", free_port(), &db)).await;
    let addr = server.http_addr;
    let own = format!("http://{addr}");
    let token = operator_token(addr);
    let login = format!(r#"{{"token":"{token}"}}"#);

    let a = raw(
        addr,
        "POST",
        "/api/v1/session",
        &[("Origin", &own)],
        r#"{"token":"nope"}"#,
    )
    .await;
    assert_eq!(a.status, 401);
    assert!(a.headers("set-cookie").is_empty());
    let a = raw(
        addr,
        "POST",
        "/api/v1/session",
        &[("Origin", "http://evil.example")],
        &login,
    )
    .await;
    assert_eq!(a.status, 403, "a foreign page cannot log a browser in");

    let a = raw(addr, "POST", "/api/v1/session", &[("Origin", &own)], &login).await;
    assert_eq!(a.status, 200, "{}", a.body);
    let set = a.headers("set-cookie")[0].clone();
    for attr in ["HttpOnly", "SameSite=Strict", "Path=/", "Max-Age=43200"] {
        assert!(set.split("; ").any(|p| p == attr), "{attr} missing: {set}");
    }
    assert!(!set.contains("Secure"), "no TLS here: {set}");
    assert!(!set.contains(&token), "the cookie is not the token");
    let id = session_cookie(&a);
    let cookie = format!("sarmap_session={id}");

    let a = raw(addr, "GET", "/api/v1/session", &[("Cookie", &cookie)], "").await;
    assert_eq!(a.status, 200);
    let who: serde_json::Value = serde_json::from_str(&a.body).unwrap();
    assert_eq!(
        (
            who["name"].as_str(),
            who["role"].as_str(),
            who["via"].as_str()
        ),
        (Some("operator"), Some("operator"), Some("cookie"))
    );
    // A cookie write must name its origin (browsers do); with its own origin it passes.
    let w = |hs: Vec<(&'static str, String)>| async move {
        let hs: Vec<(&str, &str)> = hs.iter().map(|(k, v)| (*k, v.as_str())).collect();
        raw(
            addr,
            "POST",
            "/api/v1/victims/999/actions",
            &hs,
            r#"{"action":"confirm"}"#,
        )
        .await
    };
    let a = w(vec![("Cookie", cookie.clone())]).await;
    assert_eq!(a.status, 403);
    assert!(error_of(&a).contains("Origin"), "{}", a.body);
    let a = w(vec![("Cookie", cookie.clone()), ("Origin", own.clone())]).await;
    assert_eq!(a.status, 404, "past the guard: {}", a.body);

    // The session outlives a restart (kept by digest, mode 0600); the token does too.
    server.shutdown().await;
    let sessions = dir.path().join("sarmap-sessions.json");
    let kept = std::fs::read_to_string(&sessions).unwrap();
    assert!(!kept.contains(&id), "sessions are kept by digest only");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        for f in [&sessions, &dir.path().join("sarmap-operator.token")] {
            let mode = std::fs::metadata(f).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600, "{}", f.display());
        }
    }
    let mut server = start(config("li", free_port(), &db)).await;
    assert_eq!(server.take_new_operator_token(), None, "made once only");
    let addr = server.http_addr;
    assert_eq!(operator_token(addr), token);
    let a = raw(addr, "GET", "/api/v1/session", &[("Cookie", &cookie)], "").await;
    assert_eq!(a.status, 200, "{}", a.body);

    // Sign-out ends the session and clears the cookie.
    let own = format!("http://{addr}");
    let a = raw(
        addr,
        "DELETE",
        "/api/v1/session",
        &[("Cookie", &cookie), ("Origin", &own)],
        "",
    )
    .await;
    assert_eq!(a.status, 200, "{}", a.body);
    assert!(a.headers("set-cookie")[0].contains("Max-Age=0"));
    let a = raw(addr, "GET", "/api/v1/victims", &[("Cookie", &cookie)], "").await;
    assert_eq!(a.status, 401);
    assert!(error_of(&a).contains("login link"), "{}", a.body);
    server.shutdown().await;

    // Behind a TLS proxy the cookie is marked Secure.
    let mut cfg = config("li", free_port(), &db);
    cfg.auth.cookie_secure = true;
    let server = start(cfg).await;
    let addr = server.http_addr;
    let a = raw(addr, "POST", "/api/v1/session", &[], &login).await;
    assert_eq!(a.status, 200);
    assert!(
        a.headers("set-cookie")[0]
            .split("; ")
            .any(|p| p == "Secure")
    );
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn anonymous_viewers_read_but_never_write() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config("an", free_port(), &dir.path().join("m.db"));
    cfg.auth.anonymous_viewer = true;
    let server = start(cfg).await;
    let addr = server.http_addr;
    assert_eq!(
        raw(addr, "GET", "/api/v1/victims", &[], "").await.status,
        200
    );
    let a = raw(addr, "GET", "/api/v1/session", &[], "").await;
    assert!(a.body.contains("anonymous"), "{}", a.body);
    let a = raw(
        addr,
        "POST",
        "/api/v1/victims/1/actions",
        &[],
        r#"{"action":"confirm"}"#,
    )
    .await;
    assert_eq!(a.status, 401);
    // The Origin rule still holds for the live push.
    assert_eq!(
        live_socket_with(addr, &[("origin", "http://evil.example")])
            .await
            .err(),
        Some(403)
    );
    server.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_openapi_document_states_the_security_and_the_refusals() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(config("oa", free_port(), &dir.path().join("m.db"))).await;
    let a = raw(server.http_addr, "GET", "/api/v1/openapi.json", &[], "").await;
    assert_eq!(a.status, 200, "open without credentials");
    let doc: serde_json::Value = serde_json::from_str(&a.body).unwrap();
    let schemes = &doc["components"]["securitySchemes"];
    assert_eq!(schemes["bearer"]["scheme"], "bearer");
    assert_eq!(schemes["session"]["in"], "cookie");
    let post = &doc["paths"]["/api/v1/victims/{id}/actions"]["post"];
    for code in ["401", "403", "413", "422", "429"] {
        assert!(post["responses"][code].is_object(), "{code}: {post}");
    }
    assert!(post["security"].is_array());
    let get = &doc["paths"]["/api/v1/victims"]["get"];
    assert!(get["responses"]["401"].is_object() && get["responses"]["429"].is_object());
    assert!(
        get["responses"]["403"].is_null(),
        "a read has no Origin rule"
    );
    assert!(doc["paths"]["/healthz"]["get"]["security"].is_null());
    assert!(doc["paths"]["/api/v1/session"]["post"].is_object());
    server.shutdown().await;
}
