#!/usr/bin/env bash
# Runs every test of the project: the Rust workspace, then the dashboard's unit tests and a
# production build of it. Installs the dashboard's npm packages from web/package-lock.json.
# This is README.md's test command; CI (.ci/run) calls it after the format and lint checks.
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== cargo test"
cargo test --workspace --locked

echo "== web: npm ci, unit tests, build"
(
  cd web
  npm ci --no-audit --no-fund
  npm test
  npm run build
)
