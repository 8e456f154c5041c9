#!/usr/bin/python3
"""The two-input plant between real processes (ctest label integration, about 25 s): mosquitto
on a free loopback port, aemc-server on config/server-2axis.json and aemc-plant on
config/plant-2axis.json: the "matrices" plant kind (aemc/plant/linear.h) with the two-axis plant
of the server's file (carts of 10 and 20 kg, a 2 N/m spring between them, each input pushing
both through a 0.2 linkage, 1 N on cart 1 from 10 s), publishing p1 on ch 0 at 20 Hz (sigma
1 mm, stamped with t_us); the observer sees p2 through the spring (docs/config.md, Several
inputs). A target r = [1.0, -0.5] at 1 s.

Checks:
  - both carts at their targets at the end (|error| < 2 cm, their own axis' reference each;
    the true state is aemc-plant's summary matrices.final_state);
  - every command on the wire (seen by an observer and decoded with the Python package's codec)
    has u of size 2 within the per-input limits (|u1| <= 8 N, |u2| <= 4 N), its horizon too,
    and the value in force at the plant never left them (summary matrices.u_max_abs);
  - every measurement accounted for (loop.check_channel_accounting, and the plant's own
    samples = published + dropped + in flight);
  - bad input over the wire at 5 s, each counted once: a target with 3 axes for this 2-input
    plant (targets_rejected), a measurement with two outputs on the one-row ch 0
    (rejected_wrong_size: the decoder refuses it for the plant), and the loop goes on.
"""
import argparse
import json
import os
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(ROOT, "python"))
import loop  # noqa: E402
from aemc_plant import codec  # noqa: E402

PLANT_ID = "twoaxis1"
PREFIX = f"aemc/v1/plant/{PLANT_ID}"
DURATION_S = 25.0
TARGET_AT_S = 1.0
TARGET = [1.0, -0.5]
INJECT_AT_S = 5.0
U_MAX = [8.0, 4.0]  # config/server-2axis.json control.u_max (u_min = -u_max)
BAD = [  # (payload, topic suffix, counter it must raise by one)
    ({"v": 1, "r": [1.0, -0.5, 2.0]}, "target", "targets_rejected"),
    ({"v": 1, "seq": 900000001, "t_us": 1, "y": [0.0, 1.0]}, "meas", "rejected_wrong_size"),
]


def within(u):
    return len(u) == 2 and all(abs(u[k]) <= U_MAX[k] + 1e-9 for k in range(2))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin-dir", default=os.path.join(ROOT, "build/bin"))
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    out = args.out or tempfile.mkdtemp(prefix="aemc-twoaxis-")
    os.makedirs(out, exist_ok=True)
    check = loop.Check()
    cmds = []
    lock = threading.Lock()

    def on_message(topic, payload, _t):
        if topic == PREFIX + "/cmd":
            with lock:
                cmds.append(bytes(payload))

    broker = loop.Broker(out).start()
    server = plant = obs = None
    state = {}
    summary_path = os.path.join(out, "plant.json")
    try:
        obs = loop.Observer(broker.port, on_message=on_message)
        server = loop.start([os.path.join(args.bin_dir, "aemc-server"), "--config",
                             os.path.join(ROOT, "config", "server-2axis.json"), "--broker",
                             broker.uri, "--client-id", "twoaxis-server", "--log-level", "info"],
                            os.path.join(out, "server.log"))
        time.sleep(0.5)
        plant = loop.start([os.path.join(args.bin_dir, "aemc-plant"), "--config",
                            os.path.join(ROOT, "config", "plant-2axis.json"), "--broker",
                            broker.uri, "--duration", str(DURATION_S), "--no-status",
                            "--summary-json", summary_path], os.path.join(out, "plant.log"))
        t0 = time.monotonic()
        while time.monotonic() - t0 < TARGET_AT_S:
            time.sleep(0.05)
        obs.publish(PREFIX + "/target", json.dumps({"v": 1, "r": TARGET}), qos=1)
        while time.monotonic() - t0 < INJECT_AT_S:
            time.sleep(0.05)
        for payload, suffix, _ in BAD:
            obs.publish(f"{PREFIX}/{suffix}", json.dumps(payload), qos=1)
        rc = plant.wait(DURATION_S + 30)
        check(rc == 0, f"aemc-plant exited 0 (got {rc})")
        time.sleep(1.0)  # a last state publication after the final measurements
        state = obs.get(PREFIX + "/state") or {}
        rc = loop.terminate(server)
        check(rc == 0, f"aemc-server exited 0 on SIGTERM (got {rc})")
    finally:
        for p in (plant, server):
            if p is not None:
                loop.terminate(p)
        if obs is not None:
            obs.stop()
        broker.stop()

    with open(summary_path) as f:
        ps = json.load(f)
    m = ps.get("matrices", {})
    x = m.get("final_state") or [float("nan")] * 4
    print(f"  final p1 {x[0]:.4f} m (target {TARGET[0]}), p2 {x[2]:.4f} m (target {TARGET[1]}); "
          f"published {ps['published']}, commands seen {len(cmds)}, u_max_abs "
          f"{m.get('u_max_abs')}")
    check(abs(x[0] - TARGET[0]) < 0.02, f"cart 1 at its target: |{x[0]:.4f} - {TARGET[0]}| < 0.02")
    check(abs(x[2] - TARGET[1]) < 0.02, f"cart 2 at its target: |{x[2]:.4f} - {TARGET[1]}| < 0.02")

    limits = codec.Limits(ny=1, nu=2)
    decoded = bad_cmds = 0
    for payload in cmds:
        cmd, rej = codec.decode_cmd(payload, limits)
        if rej is not None:
            bad_cmds += 1
            continue
        decoded += 1
        if not (within(cmd.u) and all(within(h) for h in (cmd.horizon_u or []))):
            bad_cmds += 1
    check(decoded > 300, f"{decoded} commands on the wire decoded for a 2-input plant")
    check(bad_cmds == 0, f"every command's u (and horizon) of size 2 within |u| <= {U_MAX} "
          f"({bad_cmds} not)")
    # The answer to the last measurement may arrive after the plant stopped.
    check(len(cmds) - 1 <= ps["commands"]["received"] <= len(cmds),
          f"the plant received every command seen but perhaps the last "
          f"({ps['commands']['received']} of {len(cmds)})")
    check(ps["commands"]["rejected_total"] == 0, "the plant rejected no command")
    u_abs = m.get("u_max_abs") or []
    check(len(u_abs) == 2 and within(u_abs) and min(u_abs) > 0,
          f"the value in force used both inputs and stayed within the limits (max |u| {u_abs})")

    r_ref = state.get("r_ref") or []
    check(len(r_ref) == 2 and abs(r_ref[0] - TARGET[0]) < 1e-6 and abs(r_ref[1] - TARGET[1]) < 1e-6,
          f"the state's r_ref has both axes' references at their targets (got {r_ref})")
    c = state.get("counters", {})
    check(c.get("targets_applied") == 1, f"targets_applied = 1 (got {c.get('targets_applied')})")
    for payload, _, counter in BAD:
        check(c.get(counter) == 1, f"bad input {json.dumps(payload)}: {counter} = 1 "
              f"(got {c.get(counter)})")
    chans = ps.get("channels", [])
    check(len(chans) == 1, f"plant summary has 1 channel (got {len(chans)})")
    loop.check_plant_channels(check, chans)
    loop.check_channel_accounting(check, c, [ch["published"] for ch in chans])
    check(c.get("received") == ps["published"] + 1,
          f"server received {c.get('received')} = plant published {ps['published']} + 1 injected")
    check(ps["applied_after_validity"] == 0, "no command applied after its validity")
    return check.exit_code(out)


if __name__ == "__main__":
    sys.exit(main())
