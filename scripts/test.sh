#!/usr/bin/env bash
# Runs every test of the project: the Rust workspace (the server's tests twice: on SQLite, and
# on a throw-away PostgreSQL cluster with a nats-server, scripts/with-postgres.sh and
# scripts/with-nats.sh, where the two-replica tests run too), the dashboard's unit tests and production
# build, Schemathesis against a real `server serve` (scripts/schemathesis.sh; Python packages
# pinned in scripts/schemathesis-requirements.txt), then the dashboard's browser test against a real `tandem demo` (headless Chromium,
# installed by scripts/install-browser.sh when /usr/bin/chromium is missing; apt, so root or
# sudo). Installs the dashboard's npm packages from web/package-lock.json.
# This is README.md's test command; CI (.ci/run) calls it after the format and lint checks.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo test"
cargo test --workspace --locked

echo "== cargo test -p server against PostgreSQL and NATS (throw-away services)"
# The same server tests, every test server on a fresh PostgreSQL database of its own, and the
# two-replica tests (server/tests/replicas.rs), which need both services and must run here.
TANDEM_TEST_REQUIRE_REPLICAS=1 bash scripts/with-postgres.sh bash scripts/with-nats.sh \
  cargo test -p server --locked

echo "== schemathesis against server serve (OpenAPI conformance, no server errors)"
# cargo test built target/debug/server already (the integration tests run it).
cargo build -p server --locked
bash scripts/schemathesis.sh

echo "== web: npm ci, unit tests, build"
(
  cd web
  npm ci --no-audit --no-fund
  npm test
  npm run build
)

echo "== web: browser test against tandem demo (debug binaries)"
bash scripts/install-browser.sh
# cargo test built these binaries already (integration tests need them); this is a no-op then.
cargo build -p server -p agent -p tools --locked
(
  cd web
  TANDEM_DEMO_BIN="$PWD/../target/debug/tandem" TANDEM_AGENT_BIN="$PWD/../target/debug/agent" \
    node test/e2e/demo.e2e.mjs
)
