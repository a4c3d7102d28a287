#!/usr/bin/env python3
"""Reads a harvester recording with the Python MCAP reader, independently of our Rust reader.

Every message of every channel is decoded twice where it can be: by `mcap-protobuf-support` from
the schema written into the file (protobuf channels) or as JSON (JSON channels), and, for the
`foxglove.*` schemas, again by the precompiled classes of the `foxglove-schemas-protobuf` wheel,
which must give the same message: the file's schemas are Foxglove's own. PNG images are decoded by
their magic and IHDR (width, height). Prints one JSON object on stdout: per topic the count, the
decode failures and whether log times are monotonic; the image pairs; the distinct `/targets`
entity ids with their outcome, sphere centres and the error to the true centre (where known); the
`/imu` samples (each checked against the harvester.Imu schema's fields: three finite numbers for the
accelerometer and the gyroscope, an integer MCU time) with their rate on the messages' log times and
on the MCU's clock; the metadata and attachments; with --digests, each message in file
order (as written, not sorted by time: the monotonic check means something) as [topic, log time, SHA-1 of its data, publish time (wall ns), sequence], for the durability test.
Exit 1 (one line on stderr) if the file cannot be read.

Usage: read_recording.py FILE [--digests]
"""

import hashlib
import importlib
import json
import math
import struct
import sys

from mcap.decoder import DecoderFactory as BaseDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory


class JsonDecoderFactory(BaseDecoderFactory):
    """JSON channels: the message is a UTF-8 JSON document."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json":
            return lambda data: json.loads(data.decode("utf-8"))
        return None


def wheel_class(schema_name):
    """The foxglove-schemas-protobuf class of a `foxglove.X` schema."""
    name = schema_name.split(".", 1)[1]
    module = importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2")
    return getattr(module, name)


def check_imu(m):
    """One /imu message: the fields of harvester.Imu with their types, or ValueError."""
    for key in ("accel_m_s2", "gyro_rad_s"):
        v = m[key]
        if len(v) != 3 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v):
            raise ValueError(f"{key} {v!r}: not three finite numbers")
    if not isinstance(m["mcu_ns"], int) or m["mcu_ns"] < 0:
        raise ValueError(f"mcu_ns {m['mcu_ns']!r}")
    if not isinstance(m["temperature_c"], (int, float)):
        raise ValueError(f"temperature_c {m['temperature_c']!r}")
    mag = m["magnetic_t"]
    if mag is not None and len(mag) != 3:
        raise ValueError(f"magnetic_t {mag!r}")
    if m["frame_sync"] is not None and not isinstance(m["frame_sync"], int):
        raise ValueError(f"frame_sync {m['frame_sync']!r}")
    return m["mcu_ns"]


def rate(times_ns):
    """Samples per second from the first to the last of `times_ns`."""
    if len(times_ns) < 2 or times_ns[-1] <= times_ns[0]:
        return 0.0
    return (len(times_ns) - 1) / ((times_ns[-1] - times_ns[0]) * 1e-9)


def png_size(data):
    if data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        raise ValueError("not a PNG")
    return struct.unpack(">II", data[16:24])


def main():
    if len(sys.argv) < 2:
        print("usage: read_recording.py FILE [--digests]", file=sys.stderr)
        return 2
    path = sys.argv[1]
    topics = {}
    failures = []
    entities = {}
    images = {"/camera/left/image": [], "/camera/right/image": []}
    digests = []
    imu_log, imu_mcu = [], []
    try:
        with open(path, "rb") as f:
            reader = make_reader(
                f, decoder_factories=[ProtobufDecoderFactory(), JsonDecoderFactory()]
            )
            summary = reader.get_summary()
            for schema, channel, message, decoded in reader.iter_decoded_messages(
                log_time_order=False
            ):
                t = topics.setdefault(
                    channel.topic,
                    {"schema": schema.name, "messages": 0, "monotonic": True, "last": None},
                )
                t["messages"] += 1
                if t["last"] is not None and message.log_time < t["last"]:
                    t["monotonic"] = False
                t["last"] = message.log_time
                digests.append(
                    [
                        channel.topic,
                        message.log_time,
                        hashlib.sha1(message.data).hexdigest(),
                        message.publish_time,
                        message.sequence,
                    ]
                )
                try:
                    if schema.name.startswith("foxglove."):
                        again = wheel_class(schema.name).FromString(message.data)
                        if again.SerializeToString() != decoded.SerializeToString():
                            raise ValueError("the wheel's class decodes it differently")
                    if channel.topic == "/imu":
                        imu_mcu.append(check_imu(decoded))
                        imu_log.append(message.log_time)
                    if channel.topic in images:
                        if decoded.format != "png":
                            raise ValueError(f"format {decoded.format}")
                        images[channel.topic].append(
                            (message.log_time, png_size(bytes(decoded.data)))
                        )
                    if channel.topic == "/targets":
                        for e in decoded.entities:
                            meta = {kv.key: kv.value for kv in e.metadata}
                            entities[e.id] = {
                                "outcome": meta.get("outcome", ""),
                                "spheres": len(e.spheres),
                                "centres_m": [
                                    [s.pose.position.x, s.pose.position.y, s.pose.position.z]
                                    for s in e.spheres
                                ],
                                "error_mm": meta.get("error_mm"),
                            }
                except Exception as e:  # noqa: BLE001 - every failure is reported
                    failures.append(f"{channel.topic} #{t['messages']}: {e}")
            attachments = sorted(a.name for a in reader.iter_attachments())
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except Exception as e:  # noqa: BLE001
        print(f"{path}: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    left, right = images["/camera/left/image"], images["/camera/right/image"]
    out = {
        "topics": {
            k: {"schema": v["schema"], "messages": v["messages"], "monotonic": v["monotonic"]}
            for k, v in topics.items()
        },
        "channels": sorted(c.topic for c in summary.channels.values()) if summary else [],
        "failures": failures,
        "image_pairs": sum(1 for a, b in zip(left, right) if a[0] == b[0]),
        "image_sizes": sorted({s for _, s in left + right}),
        "target_entities": entities,
        "imu": {
            "messages": len(imu_log),
            "rate_hz": rate(imu_log),
            "rate_mcu_hz": rate(imu_mcu),
        },
        "attachments": attachments,
        "metadata": metadata,
    }
    if "--digests" in sys.argv:
        out["digests"] = digests
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
