#!/usr/bin/env python3
"""Reads a sarmap .rrd recording with the rerun-sdk PyPI package and prints it as JSON.

Usage: read_rrd.py FILE.rrd

Output: {"rerun_version": str, "entities": {path: [{"capture_time_ns": int | null,
"components": {"Archetype:field": value}}, ...]}}, rows in capture-time order, values as
plain JSON lists (one entry per instance). Static rows have "capture_time_ns": null.

Exit codes: 0 ok, 2 bad usage or unreadable file, 77 rerun-sdk missing or of another version
than the Rust crate (the Rust test then skips unless SARMAP_REQUIRE_EXTERNAL=1).
"""

import json
import sys

EXPECTED = "0.36.3"  # the re_sdk version crates/rerun builds against

try:
    import rerun as rr
    from rerun.experimental import RrdReader
except ImportError as e:  # pragma: no cover - environment dependent
    print(f"rerun-sdk not importable: {e}", file=sys.stderr)
    sys.exit(77)

if rr.__version__ != EXPECTED:
    print(f"rerun-sdk {rr.__version__} installed, {EXPECTED} needed", file=sys.stderr)
    sys.exit(77)


def plain(v):
    """Arrow/pyarrow/numpy values to JSON-able Python."""
    if v is None:
        return None
    if hasattr(v, "as_py"):
        v = v.as_py()
    if hasattr(v, "tolist"):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    if isinstance(v, (bytes, bytearray)):
        return v.decode("utf-8", "replace")
    return v


def ns(t):
    """A timeline value (pandas/pyarrow timestamp or int) as integer ns since the epoch."""
    if t is None or isinstance(t, int):
        return t
    if hasattr(t, "value"):  # pandas.Timestamp
        return int(t.value)
    return int(t.timestamp() * 1e9)


def columns(table):
    """Data columns as (name, entity path, 'Archetype:field', is_static)."""
    out = []
    for field in table.schema:
        md = {k.decode(): v.decode() for k, v in (field.metadata or {}).items()}
        if md.get("rerun:kind") != "data":
            continue
        out.append(
            (
                field.name,
                md["rerun:entity_path"],
                md["rerun:component"],
                md.get("rerun:is_static") == "true",
            )
        )
    return out


def main():
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    try:
        store = RrdReader(sys.argv[1]).stream().collect()
        table = store.reader(index="capture_time").to_arrow_table()
    except Exception as e:  # noqa: BLE001 - any reader failure means an unreadable file
        print(f"cannot read {sys.argv[1]}: {e}", file=sys.stderr)
        sys.exit(2)
    cols = columns(table)
    entities = {}
    rows = table.to_pylist()
    # Static data: one row per entity, taken from any row (static columns repeat in each).
    for name, path, comp, static in cols:
        if static:
            value = next((r[name] for r in rows if r[name] is not None), None)
            if value is not None:
                rec = entities.setdefault(path, [])
                if not rec or rec[0]["capture_time_ns"] is not None:
                    rec.insert(0, {"capture_time_ns": None, "components": {}})
                rec[0]["components"][comp] = plain(value)
    for r in rows:
        t = ns(r.get("capture_time"))
        per_entity = {}
        for name, path, comp, static in cols:
            if not static and r[name] is not None:
                per_entity.setdefault(path, {})[comp] = plain(r[name])
        for path, comps in per_entity.items():
            entities.setdefault(path, []).append({"capture_time_ns": t, "components": comps})
    json.dump({"rerun_version": rr.__version__, "entities": entities}, sys.stdout)


if __name__ == "__main__":
    main()
