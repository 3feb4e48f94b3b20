#!/usr/bin/env python3
"""Check a Tandem FHIR export with the field's own models (`fhir.resources`, FHIR R4 4.0.1).

    fhir_check.py FILE

Parses FILE as an R4 `Bundle` with `fhir.resources` (every resource validated against its
model: required elements, types, value sets the models enforce), checks that it is a
`collection`, that every `reference` inside it resolves to an entry of the bundle, and that
every coding of the local code system names a concept the bundle's `CodeSystem` defines.
Prints one JSON line `{"ok": true, "resources": {"Patient": 1, ...}}` and exits 0, or
`{"ok": false, "error": "..."}` and exits 1.
"""
import json
import sys

from fhir.resources.bundle import Bundle

LOCAL = "urn:tandem:fhir:CodeSystem:lar"


def walk(node, visit):
    if isinstance(node, dict):
        visit(node)
        for v in node.values():
            walk(v, visit)
    elif isinstance(node, list):
        for v in node:
            walk(v, visit)


def check(path):
    with open(path, encoding="utf-8") as f:
        raw = json.load(f)
    bundle = Bundle.parse_obj(raw)
    if bundle.type != "collection":
        raise ValueError(f"bundle type {bundle.type!r}, expected 'collection'")
    targets = set()
    kinds = {}
    concepts = set()
    for e in raw.get("entry", []):
        r = e["resource"]
        kinds[r["resourceType"]] = kinds.get(r["resourceType"], 0) + 1
        targets.add(f"{r['resourceType']}/{r['id']}")
        targets.add(e["fullUrl"])
        if r["resourceType"] == "CodeSystem" and r.get("url") == LOCAL:
            concepts = {c["code"] for c in r.get("concept", [])}
    problems = []

    def visit(d):
        ref = d.get("reference")
        if isinstance(ref, str) and ref not in targets:
            problems.append(f"unresolved reference {ref}")
        if d.get("system") == LOCAL and "code" in d and d["code"] not in concepts:
            problems.append(f"code {d['code']} not in the bundle's CodeSystem")

    walk(raw, visit)
    if problems:
        raise ValueError("; ".join(problems))
    return {"ok": True, "resources": kinds}


def main():
    try:
        out = check(sys.argv[1])
    except Exception as e:  # noqa: BLE001 — any failure to validate is the verdict, reported
        print(json.dumps({"ok": False, "error": f"{type(e).__name__}: {e}"}))
        return 1
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
