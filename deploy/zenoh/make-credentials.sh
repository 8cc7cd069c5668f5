#!/usr/bin/env bash
# Write fresh random credentials for every user of the rig's router:
#   deploy/zenoh/make-credentials.sh [DIR]     (default deploy/zenoh/secrets)
# DIR/credentials.txt is the router's dictionary; DIR/<user>.password is what each service reads
# (ZENOH_USER=<user>, --password-file DIR/<user>.password). Give laptops laptop.password only.
#
# With openssl installed it also writes the rig's TLS certificates (docs/deployment.md, "TLS"):
#   DIR/ca.pem, DIR/ca.key          a private CA, made fresh each run (ca.key never leaves DIR)
#   DIR/router.pem, DIR/router.key  the router's certificate, signed by that CA, and its key
# The keys are mode 600 like the passwords; the two certificates are public (644).
# Clients trust ca.pem (--tls-ca, ZENOH_TLS_ROOT_CA); the router serves router.pem/router.key
# (--tls-cert/--tls-key, ZENOH_TLS_CERTIFICATE/ZENOH_TLS_PRIVATE_KEY). The router certificate
# names localhost, 127.0.0.1 and `router` (compose's service name), and the names in
# ROUTER_TLS_NAMES (comma separated host names or IP addresses clients connect to, e.g.
# ROUTER_TLS_NAMES="gpu-host,rig.lab,192.168.1.20"): a client checks the name it connects to.
# Without openssl the passwords are still written, and a line says the certificates were not.
set -euo pipefail
dir="${1:-$(dirname "$0")/secrets}"
mkdir -p "$dir"; chmod 700 "$dir"
: > "$dir/credentials.txt"
for user in router planner operator bridge slam segmenter mapper detector laptop; do
  pw="$(head -c 18 /dev/urandom | base64 | tr -d '/+=')"
  printf '%s:%s\n' "$user" "$pw" >> "$dir/credentials.txt"
  printf '%s\n' "$pw" > "$dir/$user.password"
done
chmod 600 "$dir"/*
echo "credentials written to $dir" >&2

# -- TLS: a private CA and the router's certificate ---------------------------------------------
if ! command -v openssl > /dev/null 2>&1; then
  echo "make-credentials: openssl not found, no TLS certificates written (apt-get install openssl, then run this again)" >&2
  exit 0
fi
san="DNS:localhost,IP:127.0.0.1,DNS:router"
IFS=',' read -r -a extra <<< "${ROUTER_TLS_NAMES:-}"
for name in ${extra[@]+"${extra[@]}"}; do
  name="${name//[[:space:]]/}"
  [ -n "$name" ] || continue
  if [[ "$name" =~ ^[0-9]+(\.[0-9]+){3}$ || "$name" =~ ^[0-9A-Fa-f:]+:[0-9A-Fa-f:.]*$ ]]; then
    san="$san,IP:$name"
  elif [[ "$name" =~ ^(\*\.)?[A-Za-z0-9]([A-Za-z0-9-]*[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]*[A-Za-z0-9])?)*$ ]]; then
    san="$san,DNS:$name"
  else
    echo "make-credentials: ROUTER_TLS_NAMES: $name is neither a host name nor an IP address" >&2
    exit 1
  fi
done
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
umask 077
cat > "$work/openssl.cnf" <<EOF
[req]
distinguished_name = dn
prompt = no
[dn]
CN = placeholder
[ca]
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
[router]
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = serverAuth
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
subjectAltName = $san
EOF
ec=(-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes)
if ! {
  openssl req -x509 -config "$work/openssl.cnf" -extensions ca "${ec[@]}" -days 3650 -sha256 \
    -subj "/O=STEMbot/CN=STEMbot rig CA" -keyout "$dir/ca.key" -out "$dir/ca.pem" &&
  openssl req -new -config "$work/openssl.cnf" "${ec[@]}" -subj "/O=STEMbot/CN=router" \
    -keyout "$dir/router.key" -out "$work/router.csr" &&
  openssl x509 -req -in "$work/router.csr" -CA "$dir/ca.pem" -CAkey "$dir/ca.key" \
    -set_serial "0x$(openssl rand -hex 16)" -days 825 -sha256 \
    -extfile "$work/openssl.cnf" -extensions router -out "$dir/router.pem"
} > "$work/openssl.log" 2>&1; then
  cat "$work/openssl.log" >&2
  echo "make-credentials: openssl failed, no TLS certificates written (the passwords are)" >&2
  rm -f "$dir/ca.key" "$dir/ca.pem" "$dir/router.key" "$dir/router.pem"
  exit 0
fi
chmod 600 "$dir"/*
chmod 644 "$dir/ca.pem" "$dir/router.pem"
names="${san//DNS:/}"; echo "TLS certificates written to $dir (router.pem names ${names//IP:/}; clients trust ca.pem)" >&2
