#!/bin/sh
# A throw-away certificate authority, and certificates for one service and one learner.
#
#   examples/secure/make-certs.sh [DIR]      (default: examples/secure/certs)
#
# Writes DIR/ca.pem (the CA certificate both sides trust), DIR/service.pem + service-key.pem
# (CN mfrl-sim, valid for 127.0.0.1 and localhost) and DIR/learner.pem + learner-key.pem
# (CN learner, for mutual TLS). Private keys are PKCS#8, as Zenoh wants them. For a test or a
# trial only: a real deployment takes its certificates from its own CA, with real host names.
set -eu
dir=${1:-$(dirname "$0")/certs}
mkdir -p "$dir"
cd "$dir"
days=30

key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }

key ca-key.pem
openssl req -x509 -new -key ca-key.pem -sha256 -days "$days" -subj "/CN=mfrl-falsify throw-away CA" \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" -out ca.pem

# issue NAME CN SAN: a certificate for NAME signed by the CA
issue() {
    key "$1-key.pem"
    openssl req -new -key "$1-key.pem" -subj "/CN=$2" -out "$1.csr"
    printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s\n' "$3" > "$1.ext"
    openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca-key.pem -CAcreateserial -days "$days" -sha256 \
        -extfile "$1.ext" -out "$1.pem" 2>/dev/null
    rm -f "$1.csr" "$1.ext"
}

issue service mfrl-sim "IP:127.0.0.1,DNS:localhost"
issue learner learner "DNS:learner"
chmod 600 ./*-key.pem
echo "make-certs: CA and certificates in $(pwd)"
