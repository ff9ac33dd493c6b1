"""Reads a raw taco episode with the Python `mcap` package (and mcap-protobuf-support for the
Foxglove images) and prints a JSON summary on stdout. Used by tests/tests/sim_episode_python.rs:
a file taco writes must be readable without any taco code."""

import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path: str) -> None:
    out = {"topics": {}, "metadata": {}, "attachments": [], "image": None, "state": None}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for cid, ch in summary.channels.items():
            out["topics"][ch.topic] = {
                "encoding": ch.message_encoding,
                "schema": summary.schemas[ch.schema_id].name,
                "count": summary.statistics.channel_message_counts.get(cid, 0),
            }
        for m in reader.iter_metadata():
            out["metadata"][m.name] = dict(m.metadata)
        for a in reader.iter_attachments():
            out["attachments"].append({"name": a.name, "json": json.loads(a.data)})
        for _, ch, msg, decoded in reader.iter_decoded_messages(
            topics=["taco/r1/camera/static/depth"]
        ):
            out["image"] = {
                "width": decoded.width,
                "height": decoded.height,
                "encoding": decoded.encoding,
                "bytes": len(decoded.data),
                "stamp_ns": decoded.timestamp.seconds * 10**9 + decoded.timestamp.nanos,
                "publish_time": msg.publish_time,
            }
            break
        for _, ch, msg in reader.iter_messages(topics=["taco/r1/robot/state"]):
            state = json.loads(msg.data)
            out["state"] = {"seq": state["seq"], "sequence": msg.sequence, "stamp_ns": state["stamp_ns"],
                            "publish_time": msg.publish_time, "joints": len(state["joint_positions_rad"])}
            break
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
