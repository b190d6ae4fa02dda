#!/usr/bin/env python3
"""Wall time of `fly` flat out (1 episode of 1000 simulated s, publishing on loopback) with a
frozen `attach` subscriber and without, for two builds, alternating:
    python3 tools/bus_stall_compare.py OLD_BINARY NEW_BINARY ROUNDS"""
import subprocess, sys, time, os, signal, json
old, new, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3])
def every_step(binary):
    # Builds with --publish-max-rate publish every step only when told (0: no limit).
    helptext = subprocess.run([binary, "fly", "--help"], capture_output=True, text=True).stdout
    return ["--publish-max-rate", "0"] if "--publish-max-rate" in helptext else []
def run(binary, port, stalled):
    ep = f"tcp/127.0.0.1:{port}"
    extra = every_step(binary)
    t0 = time.time()
    fly = subprocess.Popen([binary, "fly", "--no-record", "--episodes", "1", "--duration", "1000",
                            "--zenoh-listen", ep, "--session-id", "st", "--json"] + extra,
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    att = None
    if stalled:
        att = subprocess.Popen([binary, "attach", "--json", "--connect", ep, "--session", "st", "--wait", "10"],
                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        att.stdout.readline()
        os.kill(att.pid, signal.SIGSTOP)
    fly.communicate()
    wall = time.time() - t0
    if att:
        att.kill(); att.wait()
    return wall
res = {}
port = 28000
for r in range(rounds):
    for name, b in (("old", old), ("new", new)):
        for stalled in (False, True):
            port += 1
            res.setdefault((name, stalled), []).append(run(b, port, stalled))
for k, v in sorted(res.items()):
    v.sort()
    print(k, "median %.2f s" % v[len(v)//2], ["%.2f" % x for x in v])
