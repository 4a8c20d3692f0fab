"""A plain Zenoh subscriber to `mavlink/**` in its own process, as a new user writes one.

`python -m tests.mavlink_listener --connect EP --mode client|peer` opens a session
(retrying until EP answers, so it may start before the publisher), subscribes, prints
"subscribed <unix time>" and, when stdin closes, one JSON line: every LOCAL_POSITION_NED
received as [header.sequence, time_boot_ms, receive unix time], plus the mavlink-server
shape checks (how many payloads lacked a header or a message type).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import Any

import zenoh

OPEN_RETRY_S = 30.0


def _config(endpoint: str, mode: str) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    return config


def _open(endpoint: str, mode: str) -> zenoh.Session:
    """A session to endpoint; a client whose router is not up yet tries again."""
    deadline = time.monotonic() + OPEN_RETRY_S
    while True:
        try:
            return zenoh.open(_config(endpoint, mode))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


class Listener:
    """Collects what `mavlink/**` brings."""

    def __init__(self) -> None:
        self.positions: list[tuple[int, int, float]] = []
        self.malformed = 0
        self.other = 0
        self._lock = threading.Lock()

    def on_sample(self, sample: zenoh.Sample) -> None:
        received = time.time()
        try:
            data: dict[str, Any] = json.loads(sample.payload.to_string())
            header, body = data["header"], data["message"]
            name = body["type"]
            if str(sample.key_expr) != (f"mavlink/{header['system_id']}/"
                                        f"{header['component_id']}/{name}"):
                raise KeyError("key")
        except (ValueError, KeyError, TypeError):
            with self._lock:
                self.malformed += 1
            return
        with self._lock:
            if name == "LOCAL_POSITION_NED":
                self.positions.append((int(header["sequence"]), int(body["time_boot_ms"]),
                                       received))
            else:
                self.other += 1

    def summary(self) -> dict[str, Any]:
        with self._lock:
            return {"positions": list(self.positions), "malformed": self.malformed,
                    "other": self.other}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--connect", required=True)
    parser.add_argument("--mode", choices=("client", "peer"), required=True)
    ns = parser.parse_args(argv)
    listener = Listener()
    session = _open(ns.connect, ns.mode)
    subscriber = session.declare_subscriber("mavlink/**", listener.on_sample)
    print(f"subscribed {time.time():.6f}", flush=True)
    sys.stdin.read()  # until the test closes our stdin
    subscriber.undeclare()
    print(json.dumps(listener.summary()), flush=True)
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
