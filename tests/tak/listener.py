#!/usr/bin/env python3
"""A TAK-speaking listener for the live CoT feed's tests (crates/server/tests/tak_feed.rs).

Stands in for a TAK Server (streaming TCP, TLS with client certificates) and for an ATAK client
on the mesh (UDP), and decodes every event with takproto, the PyPI TAK protocol library (its
XML-to-TakMessage path, the one TAK tools use to read legacy CoT). Loopback only.

Prints one JSON line per thing that happened to stdout:
  {"ready": {"tcp": port, "tls": port, "udp": port}}         once, when every socket listens
  {"conn": "tcp"|"tls", "n": k}                               a client connected (k-th time)
  {"refused": "tls", "error": "..."}                          a TLS handshake failed
  {"event": {...}, "via": "tcp"|"tls"|"udp"}                  a decoded event
The test stops it by closing stdin or killing it.
"""

import argparse
import json
import socket
import ssl
import sys
import threading
import xml.etree.ElementTree as ET

import takproto

LOCK = threading.Lock()


def say(obj):
    with LOCK:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()


def decode(doc: bytes, via: str):
    msg = takproto.parse_proto(bytearray(doc))
    if msg is None:
        say({"undecodable": doc[:200].decode("utf-8", "replace"), "via": via})
        return
    ev = msg.cotEvent
    detail = ev.detail.xmlDetail
    link_uid = None
    status = None
    if detail:
        # takproto keeps unmodelled detail children as an XML string.
        root = ET.fromstring("<detail>" + detail + "</detail>")
        link = root.find("link")
        if link is not None:
            link_uid = link.get("uid")
        s = root.find("sarmap")
        if s is not None:
            status = s.get("status")
    say(
        {
            "via": via,
            "event": {
                "uid": ev.uid,
                "type": ev.type,
                "lat": ev.lat,
                "lon": ev.lon,
                "ce": ev.ce,
                "send_ms": ev.sendTime,
                "start_ms": ev.startTime,
                "stale_ms": ev.staleTime,
                "callsign": ev.detail.contact.callsign,
                "link_uid": link_uid,
                "forcedelete": "__forcedelete" in detail,
                "status": status,
            },
        }
    )


def serve_stream(sock: socket.socket, via: str, ctx):
    n = 0
    while True:
        try:
            conn, _ = sock.accept()
        except OSError:
            return
        n += 1
        # A thread per connection: TAK Server keeps many clients connected at once.
        threading.Thread(target=serve_conn, args=(conn, via, ctx, n), daemon=True).start()


def serve_conn(conn: socket.socket, via: str, ctx, n: int):
    if ctx is not None:
        try:
            conn = ctx.wrap_socket(conn, server_side=True)
        except (ssl.SSLError, OSError) as e:
            say({"refused": via, "error": str(e)})
            conn.close()
            return
    say({"conn": via, "n": n})
    buf = b""
    with conn:
        while True:
            try:
                chunk = conn.recv(65536)
            except (ssl.SSLError, OSError):
                break
            if not chunk:
                break
            buf += chunk
            # TAK streams are XML documents back to back: each ends with </event>.
            while b"</event>" in buf:
                doc, buf = buf.split(b"</event>", 1)
                decode(doc.strip() + b"</event>", via)


def serve_udp(sock: socket.socket):
    while True:
        try:
            data, _ = sock.recvfrom(65536)
        except OSError:
            return
        decode(data, "udp")


def listen_tcp(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("127.0.0.1", port))
    s.listen(8)
    return s


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tcp-port", type=int, default=0)
    ap.add_argument("--tls-port", type=int, default=0)
    ap.add_argument("--udp-port", type=int, default=0)
    ap.add_argument("--ca", required=True, help="CA whose client certificates are accepted")
    ap.add_argument("--cert", required=True, help="this server's certificate")
    ap.add_argument("--key", required=True, help="this server's key")
    a = ap.parse_args()

    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.load_cert_chain(a.cert, a.key)
    ctx.load_verify_locations(a.ca)
    # TAK Server's TLS input: no client certificate from the mission's CA, no connection.
    ctx.verify_mode = ssl.CERT_REQUIRED

    tcp = listen_tcp(a.tcp_port)
    tls = listen_tcp(a.tls_port)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", a.udp_port))
    for target, args in [
        (serve_stream, (tcp, "tcp", None)),
        (serve_stream, (tls, "tls", ctx)),
        (serve_udp, (udp,)),
    ]:
        threading.Thread(target=target, args=args, daemon=True).start()
    say(
        {
            "ready": {
                "tcp": tcp.getsockname()[1],
                "tls": tls.getsockname()[1],
                "udp": udp.getsockname()[1],
            }
        }
    )
    # Until the test closes stdin.
    sys.stdin.read()


if __name__ == "__main__":
    main()
