#!/usr/bin/python3
"""Warm hand-over through the session checkpoint (ctest integration_checkpoint_restart, label
integration): real mosquitto, aemc-server and aemc-plant as processes on loopback, Table II
(0.83 s delay, 40 ms), no injected impairments, a quiet sensor (below), about 25 s.

The plant is sent a 30 m target at 2 s; with v_max = 1 m/s it cruises at about 1 m/s from
about 4 s to past the end. aemc-server is killed (-9) twice while the plant cruises:
  - server A (checkpoints on, 10 Hz) at 8 s; server B starts at 8.5 s with checkpoints on and
    finds A's retained checkpoint: a warm start;
  - server B at 16 s; server C starts at 16.5 s with checkpoints off (today's restart): cold.
During each outage the plant coasts (its commands expire and its safe command, zero force, is
what a cruising mass needs anyway). The transient of a restart is the plant's largest
velocity deviation from its velocity at the kill in the 6 s after the restart: a cold session
starts at rest on its first sample (no velocity, no disturbance, no delay) and re-plans the
reference from there, so the plant brakes and accelerates again; the warm one continues the
checkpoint's estimate and reference. Checks: warm transient < 1/3 of the cold one and below
0.1 m/s; B restored exactly one checkpoint and refused none; no command applied after its
validity.
"""
import argparse
import csv
import json
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import loop  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CONFIG = os.path.join(ROOT, "config")
DURATION_S = 23.0
TARGET_AT_S = 2.0
TARGET_M = 30.0
CRUISE_MPS = 1.0  # config/server.json reference.v_max
# (kill, restart, kind): the successor of a kill is warm when checkpoints are on.
KILLS = ((8.0, 8.5, "warm"), (16.0, 16.5, "cold"))
WINDOW_S = 6.0
SENSOR_NOISE_POWER = 1e-6


def server_config(out, checkpoints):
    with open(os.path.join(CONFIG, "server.json")) as f:
        c = json.load(f)
    if checkpoints:
        c["checkpoint"] = {"rate_hz": 10, "expiry_s": 10, "wait_s": 2}
    path = os.path.join(out, "server-checkpoint.json" if checkpoints else "server.json")
    with open(path, "w") as f:
        json.dump(c, f, indent=2)
    return path


def plant_config(out):
    """config/plant-cil.json with a quiet sensor (noise power 1e-6 instead of 0.1): with the
    default noise the loop wanders by about 1 m/s around the cruise, which would hide the
    transient this test compares."""
    with open(os.path.join(CONFIG, "plant-cil.json")) as f:
        c = json.load(f)
    c["plant"]["mass"]["sensor_noise_power"] = SENSOR_NOISE_POWER
    path = os.path.join(out, "plant-quiet.json")
    with open(path, "w") as f:
        json.dump(c, f, indent=2)
    return path


def wait_until(t0, t):
    while time.monotonic() - t0 < t:
        time.sleep(0.02)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin-dir", default=os.path.join(ROOT, "build/bin"))
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    out = a.out or os.path.join("/tmp", f"aemc-handover-{os.getpid()}")
    os.makedirs(out, exist_ok=True)
    print(f"handover: logs and traces in {out}")
    check = loop.Check()
    broker = loop.Broker(out).start()
    obs = loop.Observer(broker.port)
    procs = []

    def server(checkpoints, name):
        cmd = [os.path.join(a.bin_dir, "aemc-server"), "--config", server_config(out, checkpoints),
               "--broker", broker.uri, "--client-id", "handover-server", "--log-level", "info"]
        p = loop.start(cmd, os.path.join(out, f"server-{name}.log"))
        procs.append(p)
        return p

    summary = os.path.join(out, "plant.json")
    trace = os.path.join(out, "plant.csv")
    states = {}
    try:
        srv = server(True, "A")
        time.sleep(0.5)
        plant = loop.start([os.path.join(a.bin_dir, "aemc-plant"), "--config",
                            plant_config(out), "--broker", broker.uri,
                            "--duration", str(DURATION_S), "--no-status", "--summary-json",
                            summary, "--trace-csv", trace, "--seed", "1"],
                           os.path.join(out, "plant.log"))
        procs.append(plant)
        t0 = time.monotonic()
        obs.publish_target("cil1", 0.0)
        wait_until(t0, TARGET_AT_S)
        obs.publish_target("cil1", TARGET_M)
        restarts = []
        for i, (kill_s, restart_s, kind) in enumerate(KILLS):
            wait_until(t0, kill_s)
            states[i] = obs.get("aemc/v1/plant/cil1/state") or {}
            srv.kill()  # kill -9: no orderly stop, no hand-over but the retained checkpoint
            srv.wait()
            wait_until(t0, restart_s)
            srv = server(kind == "warm", "BC"[i])
            restarts.append((time.monotonic() - t0, kind))
        try:
            rc = plant.wait(DURATION_S + 20)
        except subprocess.TimeoutExpired:
            rc = None
        check(rc == 0, f"aemc-plant exited 0 (got {rc})")
        time.sleep(0.5)
        states[len(KILLS)] = obs.get("aemc/v1/plant/cil1/state") or {}
        check(loop.terminate(srv) == 0, "aemc-server exited 0 on SIGTERM")
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        obs.stop()
        broker.stop()

    with open(trace) as f:
        rows = [(int(r["t_us"]) * 1e-6, float(r["velocity"])) for r in csv.DictReader(f)]
    # Plant time ~ time since t0 (the plant was started just before it, pace 1).
    dev = {}
    for t_restart, kind in restarts:
        before = [v for t, v in rows if t_restart - 1.5 <= t <= t_restart - 0.5]
        check(before and abs(min(before) - CRUISE_MPS) < 0.15 * CRUISE_MPS and
              abs(max(before) - CRUISE_MPS) < 0.15 * CRUISE_MPS,
              f"{kind}: cruising at {CRUISE_MPS} m/s +- 15 % in the second before the kill "
              f"({min(before) if before else None}..{max(before) if before else None})")
        v_kill = sum(before) / len(before) if before else CRUISE_MPS
        vs = [abs(v - v_kill) for t, v in rows if t_restart <= t <= t_restart + WINDOW_S]
        dev[kind] = max(vs) if vs else None
    print(f"  max |v - v_kill| in the {WINDOW_S} s after the restart: "
          f"warm {dev['warm']}, cold {dev['cold']} m/s")
    check(dev["cold"] is not None and dev["warm"] is not None, "samples after both restarts")
    if dev["cold"] is not None and dev["warm"] is not None:
        check(dev["warm"] < dev["cold"] / 3.0,
              f"warm transient {dev['warm']:.3f} < 1/3 of the cold one {dev['cold']:.3f} m/s")
        # Measured 0.018 m/s (cold 0.89): the bound leaves 5x for a loaded machine.
        check(dev["warm"] < 0.1, f"warm transient {dev['warm']:.3f} < 0.1 m/s")
    ca = states.get(0, {}).get("counters", {})
    cb = states.get(1, {}).get("counters", {})
    cc = states.get(2, {}).get("counters", {})
    check(ca.get("checkpoints_published", 0) > 0,
          f"server A published checkpoints ({ca.get('checkpoints_published')})")
    check(cb.get("checkpoints_restored") == 1,
          f"server B restored one checkpoint (got {cb.get('checkpoints_restored')})")
    refused = {k: v for k, v in cb.items()
               if (k == "checkpoints_rejected" or k.startswith("checkpoints_refused_")) and v}
    check(not refused, f"server B refused or rejected none ({refused})")
    check(cc.get("checkpoints_restored") == 0 and cc.get("checkpoints_published") == 0,
          "server C (checkpoints off) restored and published none")
    with open(summary) as f:
        ps = json.load(f)
    check(ps["applied_after_validity"] == 0, "no command applied after its validity")
    passed = not check.failures
    print(f"handover: {'PASSED' if passed else 'FAILED: ' + '; '.join(check.failures)}")
    sys.exit(0 if passed else 1)


if __name__ == "__main__":
    main()
