"""How long one TCP stream can stall on a lossy link, with and without linear retransmission
timeouts, measured side by side: two network-namespace hosts (A and C, both with the harness's
10 ms ``rto_min``; only C has ``net.ipv4.tcp_thin_linear_timeouts=1``) each stream small
messages to host B at a fleet's rate, while B drops a share of every packet it receives
(nftables, as ``clusterspace hosts --fault loss:B:20``). B streams as many messages back on each
link, so its ACKs ride on data as they do on a Zenoh router link (``--one-way``: B sends
nothing, and its ACKs are delayed). The link from A is a router link without the setting.

It prints, per sender, each message's delay (receipt minus sending; one clock) as quantiles,
the longest, and how many messages were later than 100, 250 and 500 ms (a 500 ms Zenoh lease
expires when nothing arrives for that long).

    sudo .venv/bin/python bench/lossy_link.py [--loss 20] [--seconds 120] [--rate 100]
                                              [--one-way]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.fleet.netns import RTO_MIN, Hosts, host_address

PORT = 7600

_RECEIVER = r"""
import json, socket, struct, sys, time
import threading
srv = socket.create_server(("0.0.0.0", int(sys.argv[1])))
conn, _ = srv.accept()
conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
rate, done = float(sys.argv[2]), threading.Event()
def back():  # B's own stream on the same link, as a router link carries both ways
    k, t0 = 0, time.monotonic()
    while rate > 0 and not done.is_set():
        try:
            conn.sendall(b"b" * 200)
        except OSError:
            return
        k += 1
        time.sleep(max(0.0, t0 + k / rate - time.monotonic()))
threading.Thread(target=back, daemon=True).start()
buf, delays = b"", []
while True:
    chunk = conn.recv(65536)
    if not chunk:
        break
    now = time.time()
    buf += chunk
    while len(buf) >= 200:
        (sent,) = struct.unpack_from("!d", buf)
        delays.append(now - sent)
        buf = buf[200:]
done.set()
print(json.dumps(delays))
"""

_SENDER = r"""
import socket, struct, sys, threading, time
host, port, rate, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
for _ in range(100):
    try:
        s = socket.create_connection((host, port), timeout=1.0)
        break
    except OSError:
        time.sleep(0.05)
s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
threading.Thread(target=lambda: [None for _ in iter(lambda: s.recv(65536), b"")],
                 daemon=True).start()  # drain B's stream
t0 = time.monotonic()
k = 0
while time.monotonic() - t0 < seconds:
    s.sendall(struct.pack("!d", time.time()).ljust(200, b"."))
    k += 1
    time.sleep(max(0.0, t0 + k / rate - time.monotonic()))
s.shutdown(socket.SHUT_WR)
time.sleep(0.5)
s.close()
"""


def _summary(name: str, delays: list[float]) -> str:
    d = sorted(x * 1000.0 for x in delays)
    if not d:
        return f"{name}: nothing received"
    q = [d[int(p * (len(d) - 1))] for p in (0.5, 0.99, 0.999)]
    late = [sum(x > t for x in d) for t in (100.0, 250.0, 500.0)]
    return (f"{name}: {len(d)} messages, delay median {q[0]:.2f} ms, p99 {q[1]:.1f} ms, "
            f"p99.9 {q[2]:.1f} ms, longest {d[-1]:.0f} ms; later than 100 / 250 / 500 ms: "
            f"{late[0]} / {late[1]} / {late[2]}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--loss", type=float, default=20.0, help="percent B drops (default 20)")
    ap.add_argument("--seconds", type=float, default=120.0, help="stream length (default 120)")
    ap.add_argument("--rate", type=float, default=100.0, help="messages per second (100)")
    ap.add_argument("--one-way", dest="both_ways", action="store_false",
                    help="B sends nothing back (its ACKs are then delayed, not piggybacked)")
    ns = ap.parse_args()
    py = sys.executable
    with Hosts(rto_min=RTO_MIN, thin_linear_timeouts=False) as hosts:
        hosts.set_thin_linear_timeouts("C", True)
        recv = {h: subprocess.Popen([*hosts.exec_prefix("B"), py, "-c", _RECEIVER,
                                     str(PORT + i), str(ns.rate if ns.both_ways else 0)],
                                    stdout=subprocess.PIPE, text=True)
                for i, h in enumerate("AC")}
        time.sleep(0.3)  # the receivers listen before the senders connect (they retry too)
        hosts.loss("B", ns.loss)
        send = [subprocess.Popen([*hosts.exec_prefix(h), py, "-c", _SENDER, host_address("B"),
                                  str(PORT + i), str(ns.rate), str(ns.seconds)])
                for i, h in enumerate("AC")]
        for p in send:
            p.wait(timeout=ns.seconds + 60)
        dropped = hosts.dropped("B")
        out = {h: json.loads(p.communicate(timeout=60)[0]) for h, p in recv.items()}
    print(f"{ns.loss:g}% of what host B receives dropped ({dropped} packets), "
          f"rto_min {RTO_MIN}, {ns.rate:g} messages/s of 200 bytes for {ns.seconds:g} s"
          f"{', and as many back' if ns.both_ways else ', one way'}:")
    print(_summary("A, exponential backoff (kernel default)", out["A"]))
    print(_summary("C, tcp_thin_linear_timeouts=1         ", out["C"]))


if __name__ == "__main__":
    main()
