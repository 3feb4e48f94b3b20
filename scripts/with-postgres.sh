#!/usr/bin/env bash
# Runs a command with a throw-away PostgreSQL cluster: Debian's pg_virtualenv creates it in a
# temporary directory, exports PGHOST/PGPORT/PGUSER/PGPASSWORD, and drops the cluster when the
# command ends. The command sees TANDEM_TEST_POSTGRES_URL (the cluster's `postgres` database);
# the tests create a database of their own on it for every test server
# (`server::db::test_database_url`). Installs Debian's `postgresql` when pg_virtualenv is
# missing (apt, so root or sudo).
#   scripts/with-postgres.sh cargo test -p server --locked
set -euo pipefail

if ! command -v pg_virtualenv >/dev/null 2>&1; then
  echo "with-postgres: installing postgresql (apt)" >&2
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq postgresql postgresql-common >/dev/null
fi

version="$(ls /usr/lib/postgresql | sort -V | tail -n 1)"
exec pg_virtualenv -t -v "$version" bash -c '
  export TANDEM_TEST_POSTGRES_URL="postgres://$PGUSER:$PGPASSWORD@$PGHOST:$PGPORT/postgres"
  echo "with-postgres: PostgreSQL $PGVERSION at $PGHOST:$PGPORT" >&2
  exec "$@"
' with-postgres "$@"
