#!/usr/bin/env bash
# A venv under target/ with the field's own readers — the Python MCAP reader (`mcap`) with
# `jsonschema`, and `fhir.resources` (FHIR R4) — pinned in scripts/checkers-requirements.txt.
# Prints the venv's python. Used by server/tests/mcap_conformance.rs and
# server/tests/fhir_export.rs.
exec "$(dirname "$0")/venv.sh" checkers scripts/checkers-requirements.txt
