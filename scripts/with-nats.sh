#!/usr/bin/env bash
# Runs a command beside a throw-away nats-server (Debian's `nats-server`, installed with apt
# when missing; root or sudo) on a free loopback port, stopped when the command ends. The
# command sees TANDEM_TEST_NATS_URL (the replicas' test, server/tests/replicas.rs).
#   scripts/with-postgres.sh scripts/with-nats.sh cargo test -p server --locked
set -euo pipefail

NATS="$(command -v nats-server || true)"
if [ -z "$NATS" ] && [ -x /usr/sbin/nats-server ]; then NATS=/usr/sbin/nats-server; fi
if [ -z "$NATS" ]; then
  echo "with-nats: installing nats-server (apt)" >&2
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq nats-server >/dev/null
  NATS="$(command -v nats-server || echo /usr/sbin/nats-server)"
fi

port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
dir="$(mktemp -d)"
"$NATS" --addr 127.0.0.1 --port "$port" --log "$dir/nats.log" &
pid=$!
trap 'kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; rm -rf "$dir"' EXIT
up=""
for _ in $(seq 1 100); do
  if python3 -c "import socket,sys; socket.create_connection(('127.0.0.1', $port), 0.2)" 2>/dev/null; then
    up=1
    break
  fi
  sleep 0.1
done
if [ -z "$up" ]; then
  echo "with-nats: nats-server did not listen on 127.0.0.1:$port within 10 s; its log:" >&2
  cat "$dir/nats.log" >&2 || true
  exit 1
fi
export TANDEM_TEST_NATS_URL="nats://127.0.0.1:$port"
echo "with-nats: nats-server at $TANDEM_TEST_NATS_URL" >&2
"$@"
