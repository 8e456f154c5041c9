#!/usr/bin/python3
"""Case study 3 between real processes (ctest label integration, about 35 s): mosquitto on a
free loopback port, aemc-server on config/server-fused.json and aemc-plant on
config/plant-cil-fused.json (a 5 Hz position sensor and a 50 Hz velocity sensor, published with
ch 0 and ch 1), the velocity sensor's own uplink losing 10 % (Bernoulli) on top of the Table II
delay, a 10 m target step at 2 s, 30 plant seconds.

Checks:
  - the fused estimate: the server's published x_hat (position and velocity) against the plant's
    true state at the estimate's stamp (plant trace), RMS after settling below 1.5 x the worst
    aemc-sim estimation RMS over seeds 1-3 of the same scenario (config/cil-fused.json with the
    same loss and duration), and the plant's tracking RMS below 1.5 x the worst simulated one;
    the run with seed 1 is printed next to the simulation of seed 1 (same realisation of
    noise, jitter and loss: both seed the sensors with plant::sensor_streams);
  - every measurement of every channel accounted for: per channel, the plant's samples =
    published + dropped by its link + in flight at the end; published = the server's
    ch<i>_received; ch<i>_received = ch<i>_processed + the ch<i>_rejected_* (late replays are
    among the processed: ch<i>_late_replayed <= ch<i>_processed);
  - bad input per channel over the wire, published by the test on the plant's meas topic at
    10 s: a measurement on an undeclared channel (ch 7: rejected_unknown_channel, no ch7_*
    counters), one with two outputs on the one-output ch 1 (rejected_wrong_size: the decoder
    refuses it before the channel is known, so it is counted for the plant, not for ch 1), and
    a counter stamp (`ticks`) on the t_us channel 0 (ch0_rejected_timing_mode); each is counted
    once, in the totals too, and the loop goes on (the checks above).
"""
import argparse
import csv
import json
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import loop  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CONFIG = os.path.join(ROOT, "config")
DURATION_S = 30.0
INJECT_AT_S = 10.0
BAD = [  # (payload, counter it must raise by one)
    ({"v": 1, "seq": 900000001, "t_us": 1, "y": [0.0], "ch": 7}, "rejected_unknown_channel"),
    ({"v": 1, "seq": 900000002, "t_us": 1, "y": [0.0, 1.0], "ch": 1}, "rejected_wrong_size"),
    ({"v": 1, "seq": 900000003, "ticks": 5, "y": [0.0], "ch": 0}, "ch0_rejected_timing_mode"),
]
SEED = 1
TARGET_AT_S = 2.0
TARGET_M = 10.0
SETTLE_S = 15.0  # metrics.settle_after_s of both configs
VELOCITY_LOSS = 0.1
PLANT_ID = "fused1"


def with_velocity_loss(src, dst):
    with open(src) as f:
        j = json.load(f)
    j["sensors"][1]["uplink"] = dict(j["uplink"], loss={"kind": "bernoulli", "p": VELOCITY_LOSS})
    with open(dst, "w") as f:
        json.dump(j, f, indent=2)
    return dst


def rms(errors):
    return (sum(e * e for e in errors) / len(errors)) ** 0.5 if errors else None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin-dir", default=os.path.join(ROOT, "build/bin"))
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    out = args.out or tempfile.mkdtemp(prefix="aemc-fused-")
    os.makedirs(out, exist_ok=True)
    check = loop.Check()
    sim_cfg = with_velocity_loss(os.path.join(CONFIG, "cil-fused.json"),
                                 os.path.join(out, "cil-fused-loss.json"))
    plant_cfg = with_velocity_loss(os.path.join(CONFIG, "plant-cil-fused.json"),
                                   os.path.join(out, "plant-cil-fused-loss.json"))
    sims = {s: loop.sim_summary(args.bin_dir, sim_cfg, out, s, ["--duration", str(DURATION_S)])
            for s in (1, 2, 3)}
    track_bound = 1.5 * max(s["tracking_rms"] for s in sims.values())
    pos_bound = 1.5 * max(s["estimation_rms"] for s in sims.values())
    vel_bound = 1.5 * max(s["rate_estimation_rms"] for s in sims.values())

    broker = loop.Broker(out).start()
    server = plant = obs = None
    try:
        obs = loop.Observer(broker.port)
        server = loop.start([os.path.join(args.bin_dir, "aemc-server"), "--config",
                             os.path.join(CONFIG, "server-fused.json"), "--broker", broker.uri,
                             "--client-id", "fused-server", "--log-level", "info"],
                            os.path.join(out, "server.log"))
        time.sleep(0.5)
        summary_path = os.path.join(out, "plant.json")
        trace_path = os.path.join(out, "plant.csv")
        plant = loop.start([os.path.join(args.bin_dir, "aemc-plant"), "--config", plant_cfg,
                            "--broker", broker.uri, "--duration", str(DURATION_S), "--no-status",
                            "--summary-json", summary_path, "--trace-csv", trace_path,
                            "--seed", str(SEED)], os.path.join(out, "plant.log"))
        t0 = time.monotonic()
        while time.monotonic() - t0 < TARGET_AT_S:
            time.sleep(0.05)
        obs.publish_target(PLANT_ID, TARGET_M)
        while time.monotonic() - t0 < INJECT_AT_S:
            time.sleep(0.05)
        for payload, _ in BAD:
            obs.publish(f"aemc/v1/plant/{PLANT_ID}/meas", json.dumps(payload), qos=1)
        rc = plant.wait(DURATION_S + 30)
        check(rc == 0, f"aemc-plant exited 0 (got {rc})")
        time.sleep(1.0)  # a last state publication after the final measurements
        state = obs.get(f"aemc/v1/plant/{PLANT_ID}/state") or {}
        states = [p for _, p in obs.states]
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
    truth = {}
    with open(trace_path) as f:
        for row in csv.DictReader(f):
            truth[int(row["clock_us"])] = (int(row["t_us"]), float(row["position"]),
                                           float(row["velocity"]))
    window_from_us = (TARGET_AT_S + SETTLE_S) * 1e6
    pos_err, vel_err = [], []
    for s in states:
        tr = truth.get(s.get("plant_t_us"))
        if tr is None or tr[0] < window_from_us:
            continue
        pos_err.append(s["x_hat"][0] - tr[1])
        vel_err.append(s["x_hat"][1] - tr[2])
    pos_rms, vel_rms = rms(pos_err), rms(vel_err)
    tr = ps["tracking"]
    s1 = sims[SEED]
    print(f"  plant seed {SEED}: tracking rms {tr['rms']} m, estimation rms position {pos_rms} m "
          f"velocity {vel_rms} m/s over {len(pos_err)} states; aemc-sim seed {SEED}: "
          f"{s1['tracking_rms']:.4f} / {s1['estimation_rms']:.4f} / "
          f"{s1['rate_estimation_rms']:.4f}; bounds (1.5 x worst of seeds 1-3) {track_bound:.4f} "
          f"/ {pos_bound:.4f} / {vel_bound:.4f}")
    check(len(pos_err) > 30, f"{len(pos_err)} published estimates matched to the plant's truth")
    check(pos_rms is not None and pos_rms < pos_bound,
          f"fused position estimation rms {pos_rms} < {pos_bound:.4f}")
    check(vel_rms is not None and vel_rms < vel_bound,
          f"fused velocity estimation rms {vel_rms} < {vel_bound:.4f}")
    check(tr["has_target"] and tr["samples"] > 100, "tracking window has samples")
    check(tr["rms"] is not None and tr["rms"] < track_bound,
          f"tracking rms {tr['rms']} < {track_bound:.4f}")

    c = state.get("counters", {})
    chans = ps.get("channels", [])
    check(len(chans) == 2, f"plant summary has 2 channels (got {len(chans)})")
    loop.check_plant_channels(check, chans)
    loop.check_channel_accounting(check, c, [ch["published"] for ch in chans], BAD)
    if len(chans) == 2:
        lost = chans[1]["uplink"]["dropped"].get("loss_bernoulli", 0)
        check(0 < lost < chans[1]["samples"] * 2 * VELOCITY_LOSS,
              f"ch1: its own uplink lost {lost} of {chans[1]['samples']} "
              f"(Bernoulli {VELOCITY_LOSS})")
        check(chans[0]["uplink"]["dropped_total"] == 0, "ch0: its lossless uplink lost none")
    for payload, counter in BAD:
        check(c.get(counter) == 1, f"bad input {json.dumps(payload)}: {counter} = 1 "
              f"(got {c.get(counter)})")
    check(not any(k.startswith("ch7_") for k in c), "no counters for the undeclared ch 7")
    check(c.get("received") == ps["published"] + len(BAD),
          f"server received {c.get('received')} = plant published {ps['published']} + "
          f"{len(BAD)} injected")
    check(ps["applied_after_validity"] == 0, "no command applied after its validity")
    return check.exit_code(out)


if __name__ == "__main__":
    sys.exit(main())
