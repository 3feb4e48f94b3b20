#!/usr/bin/env bash
# A venv under target/ with the field's own readers — the Python MCAP reader (`mcap`) with
# `jsonschema`, and `fhir.resources` (FHIR R4) — pinned in scripts/checkers-requirements.txt;
# rebuilt only when that file changes. Prints the venv's python. Used by
# server/tests/mcap_conformance.rs and server/tests/fhir_export.rs.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=target/checkers-venv
if [ ! -x "$venv/bin/python" ] || ! cmp -s scripts/checkers-requirements.txt "$venv/requirements.txt"; then
  if ! python3 -m venv --clear "$venv" >/dev/null 2>&1; then
    echo "checkers-venv: python3 -m venv failed; installing Debian's python3-venv" >&2
    if [ "$(id -u)" = 0 ]; then apt-get install -y -qq python3-venv >&2; else sudo apt-get install -y -qq python3-venv >&2; fi
    python3 -m venv --clear "$venv"
  fi
  "$venv/bin/pip" install -q --disable-pip-version-check -r scripts/checkers-requirements.txt >&2
  cp scripts/checkers-requirements.txt "$venv/requirements.txt"
fi
echo "$PWD/$venv/bin/python"
