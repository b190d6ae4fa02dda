#!/usr/bin/env bash
# Makes a certificate authority and a server certificate for Zenoh's TLS (assets/zenoh-tls.json5):
#   tools/make_tls_certs.sh DIR [HOSTNAME [IP]]
# writes DIR/ca-cert.pem, DIR/ca-key.pem, DIR/server-cert.pem, DIR/server-key.pem. The server
# certificate names HOSTNAME (default localhost) and IP (default 127.0.0.1): clients check the
# name they connect to against it. Keep ca-key.pem and server-key.pem private; the test
# fixtures in tests/fixtures/tls were made with this script and are for tests only.
set -euo pipefail
dir=${1:?usage: make_tls_certs.sh DIR [HOSTNAME [IP]]}
host=${2:-localhost}
ip=${3:-127.0.0.1}
days=${DAYS:-36500}
mkdir -p "$dir"
cd "$dir"
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days "$days" \
  -subj "/CN=skyhaul example CA" -keyout ca-key.pem -out ca-cert.pem 2>/dev/null
openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
  -subj "/CN=$host" -keyout server-key.pem -out server.csr 2>/dev/null
printf 'subjectAltName=DNS:%s,IP:%s\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\n' \
  "$host" "$ip" > server.ext
openssl x509 -req -in server.csr -CA ca-cert.pem -CAkey ca-key.pem -CAcreateserial \
  -days "$days" -extfile server.ext -out server-cert.pem 2>/dev/null
rm -f server.csr server.ext ca-cert.srl
echo "wrote $dir/{ca-cert,ca-key,server-cert,server-key}.pem for $host / $ip"
