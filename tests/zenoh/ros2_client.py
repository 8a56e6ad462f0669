"""An independent ROS 2 client of a sandcell gateway: Python's eclipse-zenoh for the transport and
rosbags for the message types, their CDR and their type hashes (no ROS 2 installed).

Subscribes to the gateway's JointState, WrenchStamped and DiagnosticArray topics in rmw_zenoh's conventions
(key <domain>/<topic>/<dds type>/<RIHS01 hash computed by rosbags>), checks each sample's
attachment (sequence number, source time, gid), decodes it and prints one JSON line per sample;
then prints the ROS 2 liveliness tokens it finds. Usage:

    ros2_client.py ENDPOINT NAMESPACE SECONDS
"""

import json
import struct
import sys
import threading
import time

import zenoh
from rosbags.typesys import Stores, get_typestore

endpoint, namespace, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
store = get_typestore(Stores.ROS2_JAZZY)


def key(topic, msgtype):
    pkg, _, name = msgtype.split("/")
    full = topic.strip("/") if topic.startswith("/") else f"{namespace.strip('/')}/{topic}"
    return f"0/{full}/{pkg}::msg::dds_::{name}_/{store.hash_rihs01(msgtype)}"


config = zenoh.Config()
config.insert_json5("mode", json.dumps("client"))
config.insert_json5("connect/endpoints", json.dumps([endpoint]))
config.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(config)
lock = threading.Lock()
last_seq = {}


def emit(line):
    with lock:
        print(json.dumps(line), flush=True)


def handler(topic, msgtype):
    def on_sample(sample):
        attachment = sample.attachment
        if attachment is None:
            emit({"error": f"{topic}: a sample without an attachment"})
            return
        raw = attachment.to_bytes()
        if len(raw) != 33 or raw[16] != 16:
            emit({"error": f"{topic}: attachment of {len(raw)} bytes: {raw.hex()}"})
            return
        seq, source_ns = struct.unpack_from("<qq", raw)
        if seq <= last_seq.get(topic, 0):
            emit({"error": f"{topic}: sequence {seq} after {last_seq[topic]}"})
        last_seq[topic] = seq
        msg = store.deserialize_cdr(sample.payload.to_bytes(), msgtype)
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        line = {"topic": topic, "seq": seq, "stamp_ns": stamp_ns, "frame": msg.header.frame_id}
        if topic == "diagnostics":
            line.update(statuses=[{"name": st.name, "level": int(st.level), "message": st.message,
                                   "values": {kv.key: kv.value for kv in st.values}}
                                  for st in msg.status])
        elif topic == "joint_states":
            line.update(name=list(msg.name), position=msg.position.tolist(),
                        velocity=msg.velocity.tolist(), effort=msg.effort.tolist())
        else:
            w = msg.wrench
            line.update(force=[w.force.x, w.force.y, w.force.z],
                        torque=[w.torque.x, w.torque.y, w.torque.z])
        emit(line)
    return on_sample


subscribers = [
    session.declare_subscriber(key("joint_states", "sensor_msgs/msg/JointState"),
                               handler("joint_states", "sensor_msgs/msg/JointState")),
    session.declare_subscriber(key("wrench", "geometry_msgs/msg/WrenchStamped"),
                               handler("wrench", "geometry_msgs/msg/WrenchStamped")),
    session.declare_subscriber(key("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
                               handler("diagnostics", "diagnostic_msgs/msg/DiagnosticArray")),
]
time.sleep(seconds)
tokens = sorted(str(reply.ok.key_expr) for reply in session.liveliness().get("@ros2_lv/0/**", timeout=5.0) if reply.ok)
emit({"tokens": tokens})
for subscriber in subscribers:
    subscriber.undeclare()
session.close()
