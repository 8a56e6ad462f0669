"""Streams from a Net F/T with Python's NetFT package (PyPI), a client no one here wrote.

Usage: python_client.py IP RECORDS HTTP_PORT

Prints one JSON line per record NetFT read: its ft_sequence (from the datagram NetFT received)
and the six counts NetFT decoded from it; then one line with a single measurement
(getMeasurement), and one with the configuration the box's web server serves, read with the
standard library's HTTP client and XML parser.
"""

import json
import socket
import sys
import urllib.request
import xml.etree.ElementTree as ET

from NetFT import Sensor


class Recording:
    """The sensor's socket, keeping the last datagram NetFT received through it."""

    def __init__(self, sock):
        self.sock = sock
        self.last = b""

    def recv(self, size):
        self.last = self.sock.recv(size)
        return self.last

    def __getattr__(self, name):
        return getattr(self.sock, name)


def ft_sequence(datagram):
    # RDT record: rdt_sequence, ft_sequence, status, then six counts; big-endian.
    return int.from_bytes(datagram[4:8], "big")


def main():
    ip, records, http_port = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    sensor = Sensor(ip)
    # A sensor that does not answer fails the test instead of hanging it.
    sensor.sock.settimeout(5.0)
    sensor.sock = Recording(sensor.sock)

    sensor.startStreaming(handler=False)
    for _ in range(records):
        counts = sensor.receive()
        print(json.dumps({"ft_sequence": ft_sequence(sensor.sock.last), "counts": counts}))
    sensor.stopStreaming()
    # Drain what was on its way when the stream stopped.
    sensor.sock.settimeout(0.2)
    try:
        while True:
            sensor.sock.sock.recv(1024)
    except socket.timeout:
        pass
    sensor.sock.settimeout(5.0)

    counts = sensor.getMeasurement()
    print(json.dumps({"single": True, "ft_sequence": ft_sequence(sensor.sock.last), "counts": counts}))

    url = "http://%s:%d/netftapi2.xml" % (ip, http_port)
    with urllib.request.urlopen(url, timeout=5) as response:
        root = ET.fromstring(response.read())
    page = {child.tag: (child.text or "") for child in root}
    print(json.dumps({"page": page, "root": root.tag}))


if __name__ == "__main__":
    main()
