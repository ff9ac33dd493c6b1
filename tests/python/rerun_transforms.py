"""Reads an .rrd that Rerun's own `rerun mcap convert` made from a raw taco episode, with the
released rerun-sdk's chunk reader, and prints on stdout, per entity that holds Transform3D
data, what Rerun understood: parent and child frames, and each row's `timestamp` (the
FrameTransform's own stamp, ns) and translation. Used by tests/tests/viewer_transforms.rs; no
taco code is involved."""

import json
import sys

import pyarrow as pa
import rerun as rr


def first(cell):
    # A component cell is a list of values (one per instance); a transform has one.
    return cell[0] if cell else None


def main(path: str) -> None:
    out = {}
    for chunk in rr.chunk.RrdReader(path).stream().to_chunks():
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "Transform3D:translation" not in names:
            continue
        entity = out.setdefault(
            chunk.entity_path, {"parent": set(), "child": set(), "rows": []}
        )
        stamps = batch.column("timestamp").cast(pa.int64()).to_pylist()
        translations = batch.column("Transform3D:translation").to_pylist()
        parents = batch.column("Transform3D:parent_frame").to_pylist()
        children = batch.column("Transform3D:child_frame").to_pylist()
        for stamp, t, p, c in zip(stamps, translations, parents, children):
            entity["parent"].add(first(p))
            entity["child"].add(first(c))
            entity["rows"].append([stamp, first(t)])
    for entity in out.values():
        entity["parent"] = sorted(x for x in entity["parent"] if x is not None)
        entity["child"] = sorted(x for x in entity["child"] if x is not None)
        entity["rows"].sort(key=lambda r: r[0])
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
