#!/usr/bin/env python3
"""The Ray driver of `skyhaul sweep --ray ADDRESS`.

skyhaul starts it and writes the sweep's pending jobs on its stdin, one JSON object per line
({"index", "job", "args"}). Each job runs as a Ray task: the skyhaul binary with those
arguments, on a worker of the cluster. As each task ends, one JSON line goes to stdout
({"index", "job", "rc", "stdout", "stderr", "wall_s"}); skyhaul turns it into a result line,
exactly as it does for its own worker processes. SIGTERM (Ctrl-C in skyhaul) cancels the tasks
not yet finished.

Requirements: tools/requirements-ray.txt (ray pinned). Ray's usage statistics are switched off
before Ray is imported: a sweep sends no traffic beyond the cluster's own addresses.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import time

os.environ["RAY_USAGE_STATS_ENABLED"] = "0"

import ray  # noqa: E402  (after the environment is set)


@ray.remote
def run_job(binary, index, job, args):
    started = time.monotonic()
    # Its own process group, so that a cancelled task takes its skyhaul with it.
    p = subprocess.Popen([binary] + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         stdin=subprocess.DEVNULL, text=True, start_new_session=True)
    try:
        out, err = p.communicate()
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait()
    return {
        "index": index,
        "job": job,
        "rc": p.returncode,
        "stdout": out,
        "stderr": err,
        "wall_s": time.monotonic() - started,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--address", required=True, help="the cluster: auto or HOST:PORT")
    parser.add_argument("--binary", required=True, help="the skyhaul binary, as the workers see it")
    parser.add_argument("--cpus-per-job", type=int, default=1)
    a = parser.parse_args()

    jobs = [json.loads(line) for line in sys.stdin if line.strip()]
    ray.init(address=a.address, include_dashboard=False, log_to_driver=False)
    task = run_job.options(num_cpus=a.cpus_per_job)
    job_of = {task.remote(a.binary, j["index"], j["job"], j["args"]): j for j in jobs}
    pending = list(job_of)

    def stop(_signum, _frame):
        # Not forced: the task's own cleanup stops its skyhaul (which finishes its recording).
        for ref in pending:
            ray.cancel(ref)
        sys.exit(130)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            try:
                out = ray.get(ref)
            except Exception as e:  # a task that failed on its worker: skyhaul reports it
                j = job_of[ref]
                out = {"index": j["index"], "job": j["job"], "rc": None, "stdout": "",
                       "stderr": f"the Ray task failed: {e}", "wall_s": 0.0}
            print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
