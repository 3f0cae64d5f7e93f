"""A Python subscriber of kinectd's live stream, with the ecosystem's own libraries:
`websockets` for the connection and Google's `protobuf` to decode each message by the schema
the server advertised (the FileDescriptorSet in the channel's `schema`).

Usage: python3 subscribe.py ws://HOST:PORT TOPIC [COUNT]
Prints one JSON line per message (topic, log time, a few decoded fields) and exits after
COUNT messages (default 3).
"""

import asyncio
import base64
import json
import struct
import sys

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


def message_class(channel):
    """The protobuf class of a channel, built from its advertised schema."""
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in files.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


async def main(url, topic, count):
    async with websockets.connect(
        url, subprotocols=["foxglove.websocket.v1"], max_size=None
    ) as ws:
        decode = None
        received = 0
        async for frame in ws:
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise" and decode is None:
                    channel = next(c for c in op["channels"] if c["topic"] == topic)
                    if channel["encoding"] == "json":
                        decode = json.loads
                    else:
                        cls = message_class(channel)
                        decode = cls.FromString
                    await ws.send(json.dumps({
                        "op": "subscribe",
                        "subscriptions": [{"id": 1, "channelId": channel["id"]}],
                    }))
                continue
            opcode, subscription, log_time = struct.unpack_from("<BIQ", frame)
            if opcode != 1 or subscription != 1:
                continue
            message = decode(frame[13:])
            fields = message if isinstance(message, dict) else {
                f.name: v for f, v in message.ListFields()
                if f.name in ("width", "height", "encoding", "frame_id", "point_stride")
            }
            print(json.dumps({"topic": topic, "log_time_ns": log_time, "fields": fields}))
            received += 1
            if received == count:
                return


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 3))
