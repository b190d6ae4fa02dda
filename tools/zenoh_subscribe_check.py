#!/usr/bin/env python3
"""A Python Zenoh subscriber for the bus tests: connects to a skyhaul session, counts what it
receives on `skyhaul/<session>/*` for a while, prints one JSON line and exits.

    python3 tools/zenoh_subscribe_check.py ENDPOINT SESSION SECONDS [--ca FILE] [--user U --password P]

(eclipse-zenoh pinned in tools/requirements-bus.txt.) A session that refuses the connection
(no or wrong credentials, an untrusted certificate) gives {"connected": false, "error": ...}.
"""
import argparse
import json
import threading
import time

import zenoh


def main():
    p = argparse.ArgumentParser()
    p.add_argument("endpoint")
    p.add_argument("session")
    p.add_argument("seconds", type=float)
    p.add_argument("--ca")
    p.add_argument("--user")
    p.add_argument("--password")
    a = p.parse_args()
    conf = {
        "mode": "client",
        "connect": {"endpoints": [a.endpoint], "timeout_ms": 3000},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }
    transport = {}
    if a.ca:
        transport["link"] = {"tls": {"root_ca_certificate": a.ca, "verify_name_on_connect": True}}
    if a.user is not None:
        transport["auth"] = {"usrpwd": {"user": a.user, "password": a.password}}
    if transport:
        conf["transport"] = transport
    counts = {}
    lock = threading.Lock()

    def on_sample(sample):
        topic = str(sample.key_expr).rsplit("/", 1)[-1]
        with lock:
            counts[topic] = counts.get(topic, 0) + 1

    try:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    except Exception as e:  # refused: no route, bad credentials, untrusted certificate
        print(json.dumps({"connected": False, "error": str(e), "received": {}}))
        return
    sub = session.declare_subscriber(f"skyhaul/{a.session}/*", on_sample)
    time.sleep(a.seconds)
    with lock:
        received = dict(counts)
    sub.undeclare()
    session.close()
    print(json.dumps({"connected": True, "received": received}))


if __name__ == "__main__":
    main()
