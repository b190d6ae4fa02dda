#!/usr/bin/env python3
"""Simulation speed of two skyhaul builds, alternating on one machine (issue 26's measurement).

    python3 tools/sim_speed_alternate.py OLD_BINARY NEW_BINARY [ROUNDS]

Each round runs both builds' simulation bench (1, 3 and 8 drones, one thread, 120 simulated
seconds each), in alternating order, and prints the new/old ratio of control steps per second.
A build with `bench --sim-only --json` is read from its JSON; an older one (before the flag) from
its text lines `N drones: X physics steps/s`, converted at its 10 physics steps per control step
(5 ms physics, 50 ms control: pass --old-physics-per-control to change it). Besides the paired
ratios it prints each build's fastest run and their ratio (best/best).
"""
import json
import re
import statistics as st
import subprocess
import sys


def json_bench(binary):
    out = subprocess.run([binary, "bench", "--sim-only", "--sim-seconds", "120", "--json"],
                         capture_output=True, text=True, check=True).stdout
    return {r["drones"]: r["control_steps_per_s"] for r in json.loads(out)["simulation"]}


def text_bench(binary, physics_per_control):
    p = subprocess.Popen([binary, "bench", "--sim-seconds", "120", "--mpc-episodes", "0"],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    out = {}
    for line in p.stdout:
        m = re.match(r"(\d+) drones: (\d+) physics steps/s", line)
        if m:
            out[int(m.group(1))] = int(m.group(2)) / physics_per_control
            if int(m.group(1)) == 8:
                break
    p.kill()
    p.wait()
    return out


def bench(binary, physics_per_control):
    help_text = subprocess.run([binary, "bench", "--help"], capture_output=True, text=True).stdout
    if "--sim-only" in help_text:
        return json_bench(binary)
    return text_bench(binary, physics_per_control)


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    ppc = 10.0
    for a in sys.argv[1:]:
        if a.startswith("--old-physics-per-control="):
            ppc = float(a.split("=", 1)[1])
    old, new = args[0], args[1]
    rounds = int(args[2]) if len(args) > 2 else 8
    runs = {"old": [], "new": []}
    for i in range(rounds):
        order = [("old", old), ("new", new)]
        if i % 2:
            order.reverse()
        for name, binary in order:
            runs[name].append(bench(binary, ppc))
        print(i, {k: round(runs["new"][-1][k] / runs["old"][-1][k], 2) for k in (1, 3, 8)},
              flush=True)
    for k in (1, 3, 8):
        o = [r[k] for r in runs["old"]]
        n = [r[k] for r in runs["new"]]
        ratios = sorted(a / b for a, b in zip(n, o))
        # Interference from other work on a shared machine only slows a run, so each build's
        # fastest run is its least disturbed one: best/best is the second figure to read.
        print(f"{k} drones: control steps/s median old {st.median(o):.0f}, new {st.median(n):.0f};"
              f" paired new/old min {ratios[0]:.2f} median {st.median(ratios):.2f}"
              f" max {ratios[-1]:.2f}; best old {max(o):.0f}, best new {max(n):.0f},"
              f" best/best {max(n) / max(o):.2f} ({rounds} rounds)")


if __name__ == "__main__":
    main()
