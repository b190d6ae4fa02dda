#!/usr/bin/env python3
"""A Foxglove WebSocket client for the tests (tests/ros2.rs): connects to a running skyhaul
session's `--foxglove` server (offering `foxglove.sdk.v1`, the name the foxglove crate's server
negotiates for the protocol first published as `foxglove.websocket.v1`, and that old name),
reads the server
info and the channel advertisements, subscribes to every channel, counts the messages and time
updates it receives for a while, and prints one JSON object.

    python3 tools/foxglove_check.py ws://127.0.0.1:8765 SECONDS

(`websockets`, pinned in tools/requirements-ros2.txt.)
"""
import json
import struct
import sys
import time

from websockets.sync.client import connect

MESSAGE_DATA = 0x01
TIME = 0x02


def main():
    url, seconds = sys.argv[1], float(sys.argv[2])
    deadline = time.time() + 20
    while True:
        try:
            ws = connect(
                url,
                subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                open_timeout=5,
            )
            break
        except OSError:
            if time.time() > deadline:
                raise
            time.sleep(0.1)
    server_info, channels, counts, times = None, {}, {}, 0
    first = {}
    states = []  # (log time, payload) of the /skyhaul/state messages, for the test to compare
    last_time = None
    log_times_ok = True
    subscribed = False
    end = time.time() + seconds
    subprotocol = ws.subprotocol
    with ws:
        while time.time() < end:
            try:
                frame = ws.recv(timeout=max(0.05, end - time.time()))
            except TimeoutError:
                break
            except Exception:  # the session ended and closed the server
                break
            if isinstance(frame, str):
                message = json.loads(frame)
                if message["op"] == "serverInfo":
                    server_info = message
                elif message["op"] == "advertise":
                    for c in message["channels"]:
                        channels[c["id"]] = c
                    subscriptions = [{"id": cid, "channelId": cid} for cid in channels]
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
                    subscribed = True
                continue
            op = frame[0]
            if op == MESSAGE_DATA:
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                payload = frame[13:]
                topic = channels[sub_id]["topic"]
                counts[topic] = counts.get(topic, 0) + 1
                if topic == "/skyhaul/state":
                    state = json.loads(payload)
                    first.setdefault(topic, state)
                    states.append([log_time, payload.decode()])
                    # The log time is simulated time: never before the episode's own time.
                    if log_time < int(state["time_s"] * 1e9) - 1000:
                        log_times_ok = False
            elif op == TIME:
                (t,) = struct.unpack_from("<Q", frame, 1)
                times += 1
                last_time = t
    print(
        json.dumps(
            {
                "server_info": server_info,
                "subprotocol": subprotocol,
                "channels": sorted(c["topic"] for c in channels.values()),
                "encodings": {c["topic"]: c["encoding"] for c in channels.values()},
                "subscribed": subscribed,
                "messages": counts,
                "time_messages": times,
                "last_time_ns": last_time,
                "first_state": first.get("/skyhaul/state"),
                "log_times_ok": log_times_ok,
                "states": states,
            },
            sort_keys=True,
        )
    )


if __name__ == "__main__":
    main()
