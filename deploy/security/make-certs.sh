#!/usr/bin/env bash
# Make a test certificate authority and one certificate per process of a formation swarm.
#
# usage: make-certs.sh OUTDIR N_AGENTS
#
# OUTDIR/ca.pem, ca.key                       the test CA (keep ca.key off the vehicles)
# OUTDIR/<name>.pem, <name>.key               name = router, groundstation, simulator,
#                                             agent-0 .. agent-<N_AGENTS-1>
# The certificate common name (CN) is the name: the router's access control matches on it.
# Every certificate carries SAN DNS:localhost and IP:127.0.0.1. Set EXTRA_SANS (comma
# separated openssl SAN list, e.g. "IP:192.168.50.1,DNS:gs.local") to add the router's real
# address when the router is reached over a network.
# DAYS (default 825) sets the validity of the leaf certificates; the CA lasts 3650 days.
set -euo pipefail

if [[ $# -ne 2 ]]; then
    echo "usage: $0 OUTDIR N_AGENTS" >&2
    exit 2
fi
out=$1
n_agents=$2
if ! [[ $n_agents =~ ^[0-9]+$ ]]; then
    echo "N_AGENTS must be a non-negative integer, got '$n_agents'" >&2
    exit 2
fi
days=${DAYS:-825}
sans="DNS:localhost,IP:127.0.0.1${EXTRA_SANS:+,$EXTRA_SANS}"

mkdir -p "$out"
umask 077
cd "$out"

if [[ ! -f ca.key || ! -f ca.pem ]]; then
    openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout ca.key -out ca.pem -days 3650 -subj "/O=formation/CN=formation-test-ca" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" 2>/dev/null
fi

make_leaf() {
    local name=$1
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes \
        -keyout "$name.key.tmp" -out "$name.csr" -subj "/O=formation/CN=$name" 2>/dev/null
    # rustls wants PKCS#8 private keys
    openssl pkcs8 -topk8 -nocrypt -in "$name.key.tmp" -out "$name.key"
    rm -f "$name.key.tmp"
    cat > "$name.ext" <<EXT
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature,keyEncipherment
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=$sans
EXT
    openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial \
        -out "$name.pem" -days "$days" -extfile "$name.ext" 2>/dev/null
    rm -f "$name.csr" "$name.ext"
}

names=(router groundstation simulator)
for ((i = 0; i < n_agents; i++)); do
    names+=("agent-$i")
done
for name in "${names[@]}"; do
    make_leaf "$name"
done
rm -f ca.srl
chmod 0644 ./*.pem
echo "wrote CA and ${#names[@]} certificates to $(pwd)"
