#!/usr/bin/python3
"""The two-input plant between real processes (ctest label integration, about 25 s): mosquitto
on a free loopback port, aemc-server on config/server-2axis.json, and the two-axis plant of
that file (carts of 10 and 20 kg, a 2 N/m spring between them, each input pushing both through
a 0.2 linkage, 1 N on cart 1 from 10 s) simulated here on the Python plant SDK's station
(python/aemc_plant: its command buffer and codec), publishing p1 on ch 0 at 20 Hz (sigma 1 mm,
stamped with t_us); the observer sees p2 through the spring (a second channel on p2 is not
used: docs/config.md, Several inputs). aemc-plant simulates only the mass and rotary plants,
hence the plant in this script. A target r = [1.0, -0.5] at 1 s.

Checks:
  - both carts at their targets at the end (|error| < 2 cm, their own axis' reference each);
  - every command the plant received has u of size 2 within the per-input limits (|u1| <= 8 N,
    |u2| <= 4 N), its horizon too, and the value in force never left them;
  - every measurement accounted for (loop.check_channel_accounting);
  - bad input over the wire at 5 s, each counted once: a target with 3 axes for this 2-input
    plant (targets_rejected), a measurement with two outputs on the one-row ch 0
    (rejected_wrong_size: the decoder refuses it for the plant), and the loop goes on.
"""
import argparse
import json
import os
import queue
import random
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(ROOT, "python"))
import loop  # noqa: E402
import paho.mqtt.client as mqtt  # noqa: E402
from aemc_plant import codec  # noqa: E402
from aemc_plant.station import Station, StationConfig  # noqa: E402

PLANT_ID = "twoaxis1"
PREFIX = f"aemc/v1/plant/{PLANT_ID}"
DURATION_S = 25.0
TARGET_AT_S = 1.0
TARGET = [1.0, -0.5]
INJECT_AT_S = 5.0
DISTURBANCE_AT_S = 10.0
U_MAX = [8.0, 4.0]  # config/server-2axis.json control.u_max (u_min = -u_max)
PERIOD_US = [50000]
PHASE_US = [0]
NOISE_SD = 0.001
BAD = [  # (payload, topic suffix, counter it must raise by one)
    ({"v": 1, "r": [1.0, -0.5, 2.0]}, "target", "targets_rejected"),
    ({"v": 1, "seq": 900000001, "t_us": 1, "y": [0.0, 1.0]}, "meas", "rejected_wrong_size"),
]


def model():
    """config/server-2axis.json's A, B (states p1, v1, p2, v2, d1)."""
    with open(os.path.join(ROOT, "config", "server-2axis.json")) as f:
        m = json.load(f)["plants"][0]["controller"]["model"]
    return m["A"], m["B"]


def rk4(A, B, x, u, h):
    def f(s):
        return [sum(A[i][j] * s[j] for j in range(5)) + sum(B[i][k] * u[k] for k in range(2))
                for i in range(5)]
    k1 = f(x)
    k2 = f([x[i] + 0.5 * h * k1[i] for i in range(5)])
    k3 = f([x[i] + 0.5 * h * k2[i] for i in range(5)])
    k4 = f([x[i] + h * k3[i] for i in range(5)])
    return [x[i] + h / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(5)]


def within(u):
    return len(u) == 2 and all(abs(u[k]) <= U_MAX[k] for k in range(2))


def run_plant(port, check):
    """The plant, in real time on this thread; returns (published per channel, final x)."""
    A, B = model()
    station = Station(StationConfig(ny=1, nu=2))
    inbox = queue.Queue()
    t0 = time.monotonic()

    def now_us():
        return int((time.monotonic() - t0) * 1e6)

    client = mqtt.Client(client_id="aemc-twoaxis-plant", protocol=mqtt.MQTTv5)
    client.on_connect = lambda c, u, f, rc, p=None: c.subscribe(PREFIX + "/cmd", qos=0)
    client.on_message = lambda c, u, msg: inbox.put((now_us(), bytes(msg.payload)))
    client.connect("127.0.0.1", port)
    client.loop_start()
    rng = random.Random(1)
    x = [0.0] * 5
    t_sim = 0
    nxt = list(PHASE_US)
    published = [0] * len(PERIOD_US)
    cmds = bad_cmds = 0
    u_ok = True
    try:
        while t_sim < DURATION_S * 1e6:
            now = now_us()
            while True:
                try:
                    arrival, payload = inbox.get_nowait()
                except queue.Empty:
                    break
                cmd, rej = codec.decode_cmd(payload, station.limits)
                if rej is None:
                    cmds += 1
                    if not (within(cmd.u) and all(within(h) for h in (cmd.horizon_u or []))):
                        bad_cmds += 1
                station.on_payload(payload, arrival)
            # Integrate up to now in 1 ms steps under the value in force at each step.
            while t_sim + 1000 <= now and t_sim < DURATION_S * 1e6:
                u = station.advance(t_sim)
                u_ok = u_ok and within(u)
                if t_sim >= DISTURBANCE_AT_S * 1e6:
                    x[4] = 1.0
                x = rk4(A, B, x, u, 1e-3)
                t_sim += 1000
                for ch in range(len(PERIOD_US)):
                    if t_sim >= nxt[ch]:
                        y = x[0 if ch == 0 else 2] + rng.gauss(0.0, NOISE_SD)
                        m = station.sample(t_sim, [y])
                        m.ch = ch
                        client.publish(PREFIX + "/meas", codec.encode_meas(m), qos=0)
                        published[ch] += 1
                        nxt[ch] += PERIOD_US[ch]
            time.sleep(0.002)
    finally:
        client.loop_stop()
        client.disconnect()
    check(cmds > 300, f"the plant received {cmds} commands")
    check(bad_cmds == 0, f"every command's u (and horizon) of size 2 within |u| <= {U_MAX} "
          f"({bad_cmds} not)")
    check(u_ok, "the value in force stayed within the per-input limits")
    return published, x


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin-dir", default=os.path.join(ROOT, "build/bin"))
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    out = args.out or tempfile.mkdtemp(prefix="aemc-twoaxis-")
    os.makedirs(out, exist_ok=True)
    check = loop.Check()
    broker = loop.Broker(out).start()
    server = obs = None
    published, x, state = [0] * len(PERIOD_US), [0.0] * 5, {}
    try:
        obs = loop.Observer(broker.port)
        server = loop.start([os.path.join(args.bin_dir, "aemc-server"), "--config",
                             os.path.join(ROOT, "config", "server-2axis.json"), "--broker",
                             broker.uri, "--client-id", "twoaxis-server", "--log-level", "info"],
                            os.path.join(out, "server.log"))
        time.sleep(0.5)

        def operator():
            time.sleep(TARGET_AT_S)
            obs.publish(PREFIX + "/target", json.dumps({"v": 1, "r": TARGET}), qos=1)
            time.sleep(INJECT_AT_S - TARGET_AT_S)
            for payload, suffix, _ in BAD:
                obs.publish(f"{PREFIX}/{suffix}", json.dumps(payload), qos=1)
        op = threading.Thread(target=operator, daemon=True)
        op.start()
        published, x = run_plant(broker.port, check)
        op.join(5)
        time.sleep(1.0)  # a last state publication after the final measurements
        state = obs.get(PREFIX + "/state") or {}
        rc = loop.terminate(server)
        check(rc == 0, f"aemc-server exited 0 on SIGTERM (got {rc})")
    finally:
        if server is not None:
            loop.terminate(server)
        if obs is not None:
            obs.stop()
        broker.stop()

    print(f"  final p1 {x[0]:.4f} m (target {TARGET[0]}), p2 {x[2]:.4f} m (target {TARGET[1]}); "
          f"published {published}")
    check(abs(x[0] - TARGET[0]) < 0.02, f"cart 1 at its target: |{x[0]:.4f} - {TARGET[0]}| < 0.02")
    check(abs(x[2] - TARGET[1]) < 0.02, f"cart 2 at its target: |{x[2]:.4f} - {TARGET[1]}| < 0.02")
    r_ref = state.get("r_ref") or []
    check(len(r_ref) == 2 and abs(r_ref[0] - TARGET[0]) < 1e-6 and abs(r_ref[1] - TARGET[1]) < 1e-6,
          f"the state's r_ref has both axes' references at their targets (got {r_ref})")
    c = state.get("counters", {})
    check(c.get("targets_applied") == 1, f"targets_applied = 1 (got {c.get('targets_applied')})")
    for payload, _, counter in BAD:
        check(c.get(counter) == 1, f"bad input {json.dumps(payload)}: {counter} = 1 "
              f"(got {c.get(counter)})")
    loop.check_channel_accounting(check, c, published)
    check(c.get("received") == sum(published) + 1,
          f"server received {c.get('received')} = plant published {sum(published)} + 1 injected")
    return check.exit_code(out)


if __name__ == "__main__":
    sys.exit(main())
