#!/usr/bin/env bash
# A venv under target/ with the Python MCAP reader (`mcap`, the field's own reader) and
# `jsonschema`, pinned in scripts/mcap-requirements.txt; rebuilt only when that file changes.
# Prints the venv's python. Used by server/tests/mcap_conformance.rs.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/mcap-venv
if [ ! -x "$venv/bin/python" ] || ! cmp -s scripts/mcap-requirements.txt "$venv/requirements.txt"; then
  if ! python3 -m venv --clear "$venv" >/dev/null 2>&1; then
    echo "mcap-venv: python3 -m venv failed; installing Debian's python3-venv" >&2
    if [ "$(id -u)" = 0 ]; then apt-get install -y -qq python3-venv >&2; else sudo apt-get install -y -qq python3-venv >&2; fi
    python3 -m venv --clear "$venv"
  fi
  "$venv/bin/pip" install -q --disable-pip-version-check -r scripts/mcap-requirements.txt >&2
  cp scripts/mcap-requirements.txt "$venv/requirements.txt"
fi
echo "$PWD/$venv/bin/python"
