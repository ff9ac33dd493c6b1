"""A dataset client written without any taco code: plain eclipse-zenoh, json and hashlib.
It asks a taco dataset service for its manifest, downloads every file in ranges with the
selector-parameter form (`?offset=N;len=M`), checks each SHA-256, reads the catalog and one
sidecar, and asks for a path outside the dataset (which must be refused). Prints a JSON report.
Used by tests/tests/dataset_python.rs.

    python dataset_client.py tcp/127.0.0.1:PORT DATASET OUT_DIR
"""

import hashlib
import json
import os
import sys
import time

import zenoh

CHUNK = 1 << 20


def get_one(session, selector, timeout=10.0):
    replies = list(session.get(selector, timeout=timeout))
    if not replies:
        raise RuntimeError(f"no reply to {selector}")
    r = replies[0]
    if r.ok is not None:
        return True, str(r.ok.encoding), r.ok.payload.to_bytes()
    return False, str(r.err.encoding), r.err.payload.to_bytes()


def main():
    endpoint, dataset, out_dir = sys.argv[1], sys.argv[2], sys.argv[3]
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    base = f"taco/datasets/{dataset}"
    report = {"files": 0, "bytes": 0, "checksums_ok": 0}
    with zenoh.open(conf) as session:
        # The queryable may take a moment to be known after connecting.
        deadline = time.monotonic() + 20
        while True:
            try:
                ok, enc, body = get_one(session, f"{base}/manifest", timeout=2.0)
                break
            except RuntimeError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        assert ok and enc == "application/json;taco.DatasetManifest", enc
        manifest = json.loads(body)
        for f in manifest["files"]:
            data = bytearray()
            while len(data) < f["bytes"]:
                ok, enc, chunk = get_one(session, f"{base}/file/{f['path']}?offset={len(data)};len={CHUNK}")
                assert ok, chunk
                if not chunk:
                    break
                data += chunk
            path = os.path.join(out_dir, f["path"])
            os.makedirs(os.path.dirname(path), exist_ok=True)
            with open(path, "wb") as out:
                out.write(data)
            report["files"] += 1
            report["bytes"] += len(data)
            if hashlib.sha256(data).hexdigest() == f["sha256"]:
                report["checksums_ok"] += 1
        ok, enc, body = get_one(session, f"{base}/catalog")
        catalog = json.loads(body)
        report["episodes"] = [e["episode_id"] for e in catalog["episodes"]]
        ok, enc, body = get_one(session, f"{base}/sidecar/{report['episodes'][0]}")
        report["sidecar_episode"] = json.loads(body)["episode_id"]
        ok, enc, body = get_one(session, f"{base}/file/raw/..%2F..%2Fetc?offset=0;len=10")
        report["traversal_refused"] = (not ok) and json.loads(body)["code"] == "bad_request"
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
