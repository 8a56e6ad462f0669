"""A stand-in for a scanner's ROS 2 driver, written with Python's eclipse-zenoh and rosbags (no
ROS 2 installed): publishes sensor_msgs/PointCloud2 in rmw_zenoh's conventions (key with the
type hash rosbags computes, CDR, attachment, the publisher's liveliness token), 20 times a
second, of the cloud in the file the last stdin line names (raw little-endian float32 x y z
intensity). Usage:

    ros2_scanner_driver.py ENDPOINT TOPIC
    stdin: one file per line; each line is answered "streaming FILE POINTS" on stdout
"""

import hashlib
import json
import struct
import sys
import threading
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

endpoint, topic = sys.argv[1], sys.argv[2]
store = get_typestore(Stores.ROS2_JAZZY)
T = store.types
TYPE = "sensor_msgs/msg/PointCloud2"
HASH = store.hash_rihs01(TYPE)
DDS = "sensor_msgs::msg::dds_::PointCloud2_"

config = zenoh.Config()
config.insert_json5("mode", json.dumps("client"))
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(config)
zid = str(session.zid())
mangled = topic.replace("/", "%")
token_key = f"@ros2_lv/0/{zid}/0/1/MP/%/%/scanner_driver/{mangled}/{DDS}/{HASH}/::,10:,:,:,,"
token = session.liveliness().declare_token(token_key)
gid = hashlib.blake2b(token_key.encode(), digest_size=16).digest()
publisher = session.declare_publisher(f"0/{topic.strip('/')}/{DDS}/{HASH}")

fields = [T["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=7, count=1)
          for n, o in (("x", 0), ("y", 4), ("z", 8), ("intensity", 12))]
current = {"bytes": None}
lock = threading.Lock()


def stream():
    seq = 0
    while True:
        with lock:
            payload = current["bytes"]
        if payload is not None:
            seq += 1
            attachment = struct.pack("<qq", seq, time.time_ns()) + bytes([16]) + gid
            publisher.put(payload, attachment=attachment)
        time.sleep(0.05)


threading.Thread(target=stream, daemon=True).start()
for line in sys.stdin:
    path = line.strip()
    raw = open(path, "rb").read()
    n = len(raw) // 16
    now = time.time_ns()
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    msg = T[TYPE](
        header=Header(stamp=Time(sec=now // 1_000_000_000, nanosec=now % 1_000_000_000), frame_id="world"),
        height=1, width=n, fields=fields, is_bigendian=False, point_step=16, row_step=16 * n,
        data=np.frombuffer(raw, dtype=np.uint8), is_dense=True)
    payload = bytes(store.serialize_cdr(msg, TYPE))
    with lock:
        current["bytes"] = payload
    print(f"streaming {path} {n}", flush=True)
token.undeclare()
session.close()
