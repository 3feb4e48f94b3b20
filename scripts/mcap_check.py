#!/usr/bin/env python3
"""Check a Tandem MCAP export with the field's own reader (the `mcap` package).

    mcap_check.py FILE EXPECTED_JSON

Reads FILE with `make_reader(f, validate_crcs=True)`, every message with `iter_messages()`,
validates each message against its channel's JSON Schema (`jsonschema`), and compares the
messages per topic and the `tandem.session` metadata with EXPECTED_JSON
(`{"counts": {"/y_m": 3000, ...}, "metadata": {"session_id": "7", ...}}`). Prints one JSON
line `{"ok": true, "messages": N, "topics": {...}, "metadata": {...}}` and exits 0, or
`{"ok": false, "error": "..."}` and exits 1 (a truncated or corrupt file is reported so).
"""
import json
import sys

import jsonschema
from mcap.reader import make_reader


def check(path, expected):
    counts = {}
    validators = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages():
            if schema is None or schema.encoding != "jsonschema":
                raise ValueError(f"{channel.topic}: no JSON Schema")
            if channel.message_encoding != "json":
                raise ValueError(f"{channel.topic}: encoding {channel.message_encoding}")
            v = validators.get(schema.id)
            if v is None:
                s = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(s)
                if s.get("type") != "object":
                    raise ValueError(f"{channel.topic}: schema is not an object schema")
                v = validators[schema.id] = jsonschema.Draft202012Validator(s)
            v.validate(json.loads(message.data))
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        f.seek(0)
        meta = {}
        for m in make_reader(f).iter_metadata():
            if m.name == "tandem.session":
                meta = dict(m.metadata)
    if counts != expected["counts"]:
        raise ValueError(f"message counts {counts} != expected {expected['counts']}")
    for k, want in expected.get("metadata", {}).items():
        if meta.get(k) != want:
            raise ValueError(f"metadata {k} = {meta.get(k)!r}, expected {want!r}")
    return {"ok": True, "messages": sum(counts.values()), "topics": counts, "metadata": meta}


def main():
    path, expected = sys.argv[1], json.loads(sys.argv[2])
    try:
        out = check(path, expected)
    except Exception as e:  # noqa: BLE001 — any failure to read is the verdict, reported as such
        print(json.dumps({"ok": False, "error": f"{type(e).__name__}: {e}"}))
        return 1
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
