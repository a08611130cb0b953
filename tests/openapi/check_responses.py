#!/usr/bin/env python3
"""Checks a running `sarmap serve` against its own OpenAPI document.

1. The document at /api/v1/openapi.json passes `openapi-spec-validator` (OpenAPI 3.1).
2. A set of requests, successes and every documented kind of refusal, is sent to the server and
   each answer is validated with `openapi-core` against the document: the status must be
   declared for that operation, and the body must match its declared content type and schema.

Usage: check_responses.py BASE_URL OPERATOR_TOKEN
Prints {"checked": [[method, path, status], ...], "failures": [...]} and exits 1 on any failure.
Used by crates/server/tests/openapi_answers.rs.
"""

import json
import sys
import urllib.error
import urllib.request

from openapi_core import Config, OpenAPI
from openapi_core.testing import MockRequest, MockResponse
from openapi_spec_validator import validate


def call(base, method, path, token=None, body=None, headers=None):
    h = dict(headers or {})
    if token:
        h["Authorization"] = f"Bearer {token}"
    data = None
    if body is not None:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        h.setdefault("Content-Type", "application/json")
    req = urllib.request.Request(base + path, data=data, method=method, headers=h)
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def main(base, token):
    status, _, raw = call(base, "GET", "/api/v1/openapi.json")
    assert status == 200, status
    spec = json.loads(raw)
    validate(spec)  # raises on an invalid document
    # openapi-core decodes only application/json itself; GeoJSON is JSON, KML is XML text.
    config = Config(
        extra_media_type_deserializers={
            "application/geo+json": json.loads,
            "application/vnd.google-earth.kml+xml": lambda b: b.decode("utf-8"),
        }
    )
    app = OpenAPI.from_dict(spec, config=config)

    victims = json.loads(call(base, "GET", "/api/v1/victims", token)[2])["victims"]
    assert victims, "the test mission has victims"
    vid = victims[0]["id"]
    stamp = json.loads(call(base, "GET", "/api/v1/mission", token)[2])
    at = victims[0]["last_seen_ns"]
    big = b'{"action":"note","text":"' + b"x" * 300_000 + b'"}'
    cases = [
        ("GET", "/healthz", None, None, {}),
        ("GET", "/metrics", token, None, {}),
        ("GET", "/api/v1/mission", token, None, {}),
        ("GET", "/api/v1/robots", token, None, {}),
        ("GET", "/api/v1/victims", token, None, {}),
        ("GET", f"/api/v1/victims/{vid}", token, None, {}),
        ("GET", "/api/v1/victims/999999", token, None, {}),
        ("GET", "/api/v1/victims/abc", token, None, {}),
        ("GET", "/api/v1/terrain", token, None, {}),
        ("GET", "/api/v1/terrain.geojson", token, None, {}),
        ("GET", "/api/v1/map.geojson", token, None, {}),
        ("GET", "/api/v1/map.kml", token, None, {}),
        ("GET", f"/api/v1/timeline?at={at}", token, None, {}),
        ("GET", "/api/v1/timeline?at=yesterday", token, None, {}),
        ("GET", "/api/v1/stations", token, None, {}),
        # No tile file on this server: both base-map routes answer their documented 404; a tile
        # address that is not numbers is a 400 all the same.
        ("GET", "/api/v1/tiles.json", token, None, {}),
        ("GET", "/api/v1/tiles/0/0/0", token, None, {}),
        ("GET", "/api/v1/tiles/z/0/0", token, None, {}),
        ("GET", "/api/v1/victims", None, None, {}),
        ("GET", "/api/v1/victims", "garbage", None, {}),
        ("POST", f"/api/v1/victims/{vid}/actions", token, {"action": "confirm"}, {}),
        ("POST", f"/api/v1/victims/{vid}/actions", token, b"{not json", {}),
        ("POST", f"/api/v1/victims/{vid}/actions", token, {"action": "dance"}, {}),
        ("POST", "/api/v1/victims/999999/actions", token, {"action": "confirm"}, {}),
        ("POST", f"/api/v1/victims/{vid}/actions", token, big, {}),
        ("POST", f"/api/v1/victims/{vid}/actions", None, {"action": "confirm"}, {}),
        (
            "POST",
            f"/api/v1/victims/{vid}/actions",
            token,
            {"action": "confirm"},
            {"Origin": "http://evil.example"},
        ),
        ("GET", "/api/v1/session", token, None, {}),
        ("GET", "/api/v1/session", None, None, {}),
        ("POST", "/api/v1/session", None, {"token": "wrong"}, {}),
        ("POST", "/api/v1/session", None, {"token": token}, {}),
        ("DELETE", "/api/v1/session", token, None, {}),
    ]
    checked, failures = [], []
    for method, path, tok, body, headers in cases:
        status, head, raw = call(base, method, path, tok, body, headers)
        checked.append([method, path.split("?")[0], status])
        ctype = head.get("Content-Type") or head.get("content-type") or ""
        mimetype = ctype.split(";")[0].strip()
        p, _, q = path.partition("?")
        args = dict(kv.split("=", 1) for kv in q.split("&")) if q else {}
        req_data = body if isinstance(body, bytes) else (json.dumps(body).encode() if body is not None else None)
        req = MockRequest(base, method.lower(), p, args=args, data=req_data, content_type="application/json")
        resp = MockResponse(raw, status_code=status, headers=head, content_type=mimetype)
        try:
            app.validate_response(req, resp)
        except Exception as e:  # every kind of mismatch is a failure to report
            detail = str(e)
            cause = e.__cause__ or e.__context__
            if cause is not None:
                detail += f" ({type(cause).__name__}: {str(cause)[:300]})"
            failures.append(f"{method} {path[:60]} -> {status} {mimetype}: {type(e).__name__}: {detail[:500]}")
    print(json.dumps({"checked": checked, "failures": failures}))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
