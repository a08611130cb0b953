#!/usr/bin/env bash
# Makes a TEST certificate authority and certificates for Zenoh over TLS/mTLS
# (docs/server.md, "Robot access on Zenoh"):
#
#   deploy/make-test-certs.sh DIR [ROBOT_ID ...]
#
#   DIR/ca.pem, DIR/ca.key          the CA (keep ca.key off the robots)
#   DIR/server.pem, DIR/server.key  the base station; CN "server", SAN localhost, 127.0.0.1, ::1
#                                   plus every name/address in $SARMAP_SERVER_SANS
#                                   (comma-separated, e.g. "DNS:base.local,IP:192.168.1.10")
#   DIR/<id>.pem, DIR/<id>.key      one per robot (default: drone ugv); CN = the robot id, which
#                                   is what the server's generated access control matches
#
# EC P-256 keys, 825-day validity, TLS server and client use on every certificate (a peer may
# both listen and connect). Private keys are written mode 0600. For tests and trials: a real
# deployment keeps its CA key offline and makes certificates with its own process.
# Needs openssl (deploy/install-test-deps.sh installs it). Refuses to overwrite an existing CA.
set -euo pipefail

if [ $# -lt 1 ]; then
  echo "usage: $0 DIR [ROBOT_ID ...]" >&2
  exit 2
fi
dir=$1
shift
robots=("$@")
[ ${#robots[@]} -gt 0 ] || robots=(drone ugv)
command -v openssl >/dev/null 2>&1 || { echo "$0: openssl not found (run deploy/install-test-deps.sh)" >&2; exit 1; }
for id in "${robots[@]}"; do
  # Same rule as a robot id in the protocol: it becomes a Zenoh key chunk and a file name.
  if ! [[ $id =~ ^[A-Za-z0-9_-]{1,64}$ ]]; then
    echo "$0: robot id '$id' must be 1-64 characters of [A-Za-z0-9_-]" >&2
    exit 2
  fi
  if [ "$id" = server ] || [ "$id" = ca ]; then
    echo "$0: robot id '$id' would overwrite the ${id} certificate" >&2
    exit 2
  fi
done

mkdir -p "$dir"
if [ -e "$dir/ca.pem" ]; then
  echo "$0: $dir/ca.pem exists; not overwriting a CA (use a new directory)" >&2
  exit 1
fi
umask 077

openssl req -x509 -new -nodes -newkey ec -pkeyopt ec_paramgen_curve:P-256 -sha256 -days 825 \
  -subj "/CN=sarmap test CA" \
  -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
  -keyout "$dir/ca.key" -out "$dir/ca.pem" 2>/dev/null

# leaf NAME CN SAN: a key and a CA-signed certificate usable for both TLS roles.
leaf() {
  local name=$1 cn=$2 san=$3 ext
  ext=$(mktemp)
  {
    echo "basicConstraints=critical,CA:FALSE"
    echo "keyUsage=critical,digitalSignature,keyEncipherment"
    echo "extendedKeyUsage=serverAuth,clientAuth"
    echo "subjectAltName=$san"
  } >"$ext"
  openssl req -new -nodes -newkey ec -pkeyopt ec_paramgen_curve:P-256 -sha256 \
    -subj "/CN=$cn" -keyout "$dir/$name.key.tmp" -out "$dir/$name.csr" 2>/dev/null
  # rustls reads PKCS#8 (and SEC1/RSA) keys; PKCS#8 works with every reader.
  openssl pkcs8 -topk8 -nocrypt -in "$dir/$name.key.tmp" -out "$dir/$name.key"
  rm -f "$dir/$name.key.tmp"
  openssl x509 -req -in "$dir/$name.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" -CAcreateserial \
    -sha256 -days 825 -extfile "$ext" -out "$dir/$name.pem" 2>/dev/null
  rm -f "$dir/$name.csr" "$ext"
}

san="DNS:localhost,IP:127.0.0.1,IP:::1"
[ -z "${SARMAP_SERVER_SANS:-}" ] || san="$san,$SARMAP_SERVER_SANS"
leaf server server "$san"
for id in "${robots[@]}"; do
  # A robot's certificate names the robot (its key space), not a host.
  leaf "$id" "$id" "DNS:$id"
done
rm -f "$dir/ca.srl"
chmod 0644 "$dir"/*.pem
echo "certificates for server and ${robots[*]} in $dir (CA: $dir/ca.pem)"
