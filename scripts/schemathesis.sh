#!/usr/bin/env bash
# Property-based API test: Schemathesis generates requests from the server's own OpenAPI
# document (`GET /api/v1/openapi.json`) and runs them against a real `server serve` on a fresh
# database, authenticated with a personal API token. It fails on any server error (5xx) and on
# any answer the document does not describe (status code, content type, body schema).
# Schemathesis comes from PyPI, pinned in scripts/schemathesis-requirements.txt, into a venv
# under target/. Called by scripts/test.sh (README's test command).
#
#   TANDEM_SERVER_BIN          server binary (default target/debug/server)
#   TANDEM_SCHEMATHESIS_EXAMPLES  examples per operation (default 100)
set -euo pipefail
cd "$(dirname "$0")/.."
server_bin=${TANDEM_SERVER_BIN:-target/debug/server}
examples=${TANDEM_SCHEMATHESIS_EXAMPLES:-100}
venv=target/schemathesis-venv

if [ ! -x "$venv/bin/schemathesis" ] || ! cmp -s scripts/schemathesis-requirements.txt "$venv/requirements.txt"; then
  if ! python3 -m venv --clear "$venv" 2>/dev/null; then
    echo "schemathesis: python3 -m venv failed; installing Debian's python3-venv"
    if [ "$(id -u)" = 0 ]; then apt-get install -y -qq python3-venv; else sudo apt-get install -y -qq python3-venv; fi
    python3 -m venv --clear "$venv"
  fi
  "$venv/bin/pip" install -q --disable-pip-version-check -r scripts/schemathesis-requirements.txt
  cp scripts/schemathesis-requirements.txt "$venv/requirements.txt"
fi

work=$(mktemp -d)
pid=
cleanup() {
  if [ -n "$pid" ]; then kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; fi
  rm -rf "$work"
}
trap cleanup EXIT

db="sqlite://$work/schemathesis.db"
email=probe@clinic.test
password="schemathesis probe password"
echo "$password" | "$server_bin" admin create-therapist --email "$email" --name Probe --database "$db" >/dev/null
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
"$server_bin" serve --bind "127.0.0.1:$port" --database "$db" --no-web --cookie-secure false >"$work/server.log" 2>&1 &
pid=$!

# Wait for the server, sign in, and make a token (the standard library only).
token=$(python3 - "$port" "$email" "$password" <<'PY'
import http.cookiejar, json, sys, time, urllib.request
port, email, password = sys.argv[1], sys.argv[2], sys.argv[3]
base = f"http://127.0.0.1:{port}"
for _ in range(200):
    try:
        urllib.request.urlopen(f"{base}/healthz", timeout=1)
        break
    except OSError:
        time.sleep(0.05)
opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(http.cookiejar.CookieJar()))
def post(path, body):
    req = urllib.request.Request(f"{base}{path}", json.dumps(body).encode(),
                                 {"content-type": "application/json", "origin": base})
    return json.load(opener.open(req, timeout=10))
post("/api/v1/auth/login", {"email": email, "password": password})
print(post("/api/v1/auth/tokens", {"name": "schemathesis"})["token"])
PY
)

# Sign-in and sign-out are left out (they would throttle and end the probe's own session), and
# so is token revocation (it would revoke the probe's token).
status=0
"$venv/bin/schemathesis" run "http://127.0.0.1:$port/api/v1/openapi.json" \
  -H "Authorization: Bearer $token" \
  --checks not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance \
  --max-examples "$examples" --generation-deterministic --request-timeout 30 --workers 1 \
  --exclude-path-regex '/auth/(login|logout|tokens/)' || status=$?
if [ "$status" != 0 ]; then
  echo "schemathesis: failed (exit $status); server log:"
  tail -n 50 "$work/server.log"
fi
exit "$status"
