#!/usr/bin/python3
"""Plants per cluster instance: aemc-load against ONE aemc-server in cluster mode (docs/cluster.md,
"Figures"). A bench, not a CI test; every process it starts runs on loopback and is stopped at
the end, every phase is bounded in time.

For each N: a private etcd (Debian's etcd-server) and mosquitto on free 127.0.0.1 ports, the
configuration of `aemc-load --write-config` (N mass plants load0.., on_measurement) with a
`cluster` section (64 shards, TTL 2 s, poll 200 ms: the defaults; the only instance claims all 64
shards) and checkpoints at 5 Hz (each plant's checkpoint is an extra publication per 5 commands
at 25 Hz), aemc-server on it, and `aemc-load --no-spawn` measuring the round trip and the
daemon's CPU for --duration s at --rate Hz. The instance serves N plants "within the bound" when
the p99 round trip is below --p99-ms and no measurement of the window went unanswered.

  /usr/bin/python3 bench/cluster_load.py --bin-dir build/bin -n 50 100 200 --json out.json
"""
import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port, proc, what, timeout_s=15.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{what} exited at start-up")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"{what} not listening on {port} after {timeout_s} s")


def stop(proc, timeout_s=5.0):
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run_one(a, n, work):
    etcd_port, peer_port, mqtt_port = free_port(), free_port(), free_port()
    procs = []
    logs = []

    def start(cmd, name):
        log = open(os.path.join(work, f"{name}-{n}.log"), "w")
        logs.append(log)
        p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        procs.append(p)
        return p

    try:
        etcd = start([a.etcd, "--name", "bench", "--data-dir", os.path.join(work, f"etcd-{n}"),
                      "--listen-client-urls", f"http://127.0.0.1:{etcd_port}",
                      "--advertise-client-urls", f"http://127.0.0.1:{etcd_port}",
                      "--listen-peer-urls", f"http://127.0.0.1:{peer_port}",
                      "--initial-advertise-peer-urls", f"http://127.0.0.1:{peer_port}",
                      "--initial-cluster", f"bench=http://127.0.0.1:{peer_port}"], "etcd")
        conf = os.path.join(work, f"mosquitto-{n}.conf")
        with open(conf, "w") as f:
            f.write(f"listener {mqtt_port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
                    "set_tcp_nodelay true\nlog_dest stderr\nlog_type error\nlog_type warning\n")
        broker = start([a.mosquitto, "-c", conf], "mosquitto")
        wait_port(etcd_port, etcd, "etcd")
        wait_port(mqtt_port, broker, "mosquitto")
        uri = f"tcp://127.0.0.1:{mqtt_port}"
        server_conf = os.path.join(work, f"server-{n}.json")
        subprocess.run([os.path.join(a.bin_dir, "aemc-load"), "-n", str(n), "--broker", uri,
                        "--no-spawn", "--write-config", server_conf], check=True,
                       stdout=subprocess.DEVNULL, timeout=30)
        with open(server_conf) as f:
            c = json.load(f)
        c["cluster"] = {"etcd_endpoints": [f"http://127.0.0.1:{etcd_port}"],
                        "instance_id": "bench0", "shards": 64, "lease_ttl_s": 2,
                        "publish_margin_s": 0.5, "poll_interval_ms": 200}
        c["checkpoint"] = {"rate_hz": a.checkpoint_hz, "expiry_s": 10, "wait_s": 2}
        with open(server_conf, "w") as f:
            json.dump(c, f, indent=2)
        server = start([os.path.join(a.bin_dir, "aemc-server"), "--config", server_conf,
                        "--log-level", "warn"], "server")
        result = os.path.join(work, f"load-{n}.json")
        subprocess.run([os.path.join(a.bin_dir, "aemc-load"), "-n", str(n), "-r", str(a.rate),
                        "-d", str(a.duration), "--broker", uri, "--no-spawn", "--server-pid",
                        str(server.pid), "--server-id", c["server_id"], "--json", result],
                       check=True, stdout=subprocess.DEVNULL, timeout=a.duration + 120)
        server_rc = None
        stop(server)
        server_rc = server.returncode
        with open(result) as f:
            r = json.load(f)
        r["cluster_bench"] = {"server_exit": server_rc, "checkpoint_hz": a.checkpoint_hz}
        return r
    finally:
        for p in reversed(procs):
            stop(p)
        for log in logs:
            log.close()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin-dir", default="build/bin")
    ap.add_argument("-n", "--plants", type=int, nargs="+", default=[50, 100, 200])
    ap.add_argument("-r", "--rate", type=float, default=25.0)
    ap.add_argument("-d", "--duration", type=float, default=10.0)
    ap.add_argument("--checkpoint-hz", type=float, default=5.0)
    ap.add_argument("--p99-ms", type=float, default=10.0)
    ap.add_argument("--etcd", default="/usr/bin/etcd")
    ap.add_argument("--mosquitto", default="/usr/sbin/mosquitto")
    ap.add_argument("--json", help="write every run's aemc-load figures here")
    a = ap.parse_args()
    if not (1 <= a.duration <= 600):
        ap.error(f"--duration {a.duration}: 1..600 s")
    if any(n < 1 or n > 2000 for n in a.plants):
        ap.error(f"--plants {a.plants}: each 1..2000")
    work = tempfile.mkdtemp(prefix="aemc-cluster-load-")
    runs = {}
    try:
        print(f"{'N':>5} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'missing':>8} "
              f"{'late':>6} {'daemon CPU/msg us':>18} {'other CPU %':>12} {'within':>7}")
        for n in a.plants:
            r = run_one(a, n, work)
            runs[n] = r
            rt = r["round_trip"]
            acc = r["accounted"]
            cpu = r["cpu"]["server"]
            # What other processes took of the machine in the window (aemc-load's own figure;
            # it can exceed 100 % when compilers' CPU is reaped by their parents meanwhile).
            other = r["machine"].get("other_processes_fraction", 0.0) * 100
            within = rt["p99_us"] < a.p99_ms * 1000 and acc["window_missing"] == 0 and \
                acc["window_replied_after_timeout"] == 0
            per_msg = (cpu or {}).get("schedstat_us_per_message", float("nan"))
            print(f"{n:>5} {rt['p50_us'] / 1000:>8.2f} {rt['p99_us'] / 1000:>8.2f} "
                  f"{rt['max_us'] / 1000:>8.2f} {acc['window_missing']:>8} "
                  f"{acc['window_replied_after_timeout']:>6} {per_msg:>18.1f} {other:>12.1f} "
                  f"{'yes' if within else 'no':>7}", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({str(n): r for n, r in runs.items()}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
