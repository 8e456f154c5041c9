#!/usr/bin/python3
"""Closed loop with the Python plant (ctest label integration): a real mosquitto on a free
loopback port (tests/e2e/loop.py's Broker), the real aemc-server with config/server.json, and
examples/python_plant.py (the simulated 50 kg mass with Table II noise and the 0.415 s link
delay each way, simulated in-process); a 10 m target step 2 s in, 25 s of plant time.

Checks:
  - tracking: RMS of (true position - 10 m) from 15 s after the step (where the server's
    reference profile, v_max 1 m/s and a_max 0.5 m/s^2, has long reached 10 m) to the end,
    below the worst tracking_rms of aemc-sim on the same scenario (config/cil.json,
    --duration 25, target at 2 s, settle_after_s 15) over seeds 1-20. The Python mass draws its
    own noise (Python's random, not the C++ streams), so its run is one more draw of the
    distribution the simulator samples, and that distribution is wide: over seeds 1-20 the
    settled RMS goes from 0.18 to 1.0 m (median 0.43), so 1.5 x the worst of 5 seeds (the rule
    of tests/e2e, whose plant sees the simulator's own realisation) would fail about one
    realisation in six. The worst of 20 is about the 95th percentile; the example's seed 1
    gives 0.56 to 0.60 m over runs;
  - the learned delay (state.delay_s) is at least the 0.83 s the links take and within
    0.083 s (10 %) of aemc-sim's learned loop delay on the same scenario;
  - every measurement accounted for: the server's received == the plant's published, and
    processed + rejected + duplicates == received;
  - no command applied after its validity, from the wire: every echo {seq, t_us} in a
    measurement names a command seen on the cmd topic, took effect at or after its apply time
    and at or before the sample, and the sample is before apply (or effect) + valid_us;
  - bad input: malformed, oversized, wrong-size, wrong-version and unknown-field payloads
    published on the cmd topic during the run are each counted under their reason, exactly as
    many as were sent, and the loop still tracks.

Usage: closed_loop.py --bin-dir DIR --out DIR [--seed S]
"""
import argparse
import json
import os
import subprocess
import sys
import threading
import time

from common import EXAMPLE, ROOT, Check, loop, verdict

CONFIG = os.path.join(ROOT, "config")
DURATION_S = 25.0
TARGET_AT_S = 2.0
TARGET_M = 10.0
SETTLE_AFTER_S = 15.0  # config/cil.json metrics.settle_after_s
LINK_DELAY_S = 0.83  # 0.415 s each way
BAD = {  # payload -> the codec reason it must be counted under
    "malformed_json": b'{"v":1,"seq":',
    "too_large": b'{"v":1,"pad":"' + b"x" * 5000 + b'"}',
    "wrong_size": b'{"v":1,"seq":5,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1.0,2.0],'
                  b'"valid_us":1000000}',
    "wrong_version": b'{"v":2,"seq":5}',
    "unknown_field": b'{"v":1,"seq":5,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1.0],'
                     b'"valid_us":1000000,"torque":1}',
}
BAD_EACH = 3
SIM_SEEDS = 20


def sim_summary(bindir, out, seed):
    return loop.sim_summary(bindir, os.path.join(CONFIG, "cil.json"), out, seed,
                            ["--controller", "async-emc", "--duration", str(DURATION_S)])


class Wire:
    """Records the commands and measurements on the plant's topics (an Observer's hook)."""

    def __init__(self):
        self.cmds = {}
        self.meas = []
        self.lock = threading.Lock()

    def __call__(self, topic, payload, _t):
        if not topic.startswith("aemc/v1/plant/cil1/"):
            return
        try:
            j = json.loads(payload)
        except ValueError:
            return  # our own bad payloads
        with self.lock:
            if topic.endswith("/cmd") and isinstance(j, dict) and "valid_us" in j:
                self.cmds[j["seq"]] = j
            elif topic.endswith("/meas"):
                self.meas.append(j)


def run_closed_loop(check, bin_dir, out, plant_argv, plant_name, server_id, summary_path,
                    trace_path, seed, wire):
    """mosquitto, aemc-server (config/server.json) and the plant `plant_argv` (given --broker,
    --duration, --summary, --trace and --seed) on loopback; the target 0, then 10 m at 2 s;
    the BAD payloads, BAD_EACH times each, 5 s after the step; every message on the plant's
    topics to `wire`. Returns the monotonic time of the step and the server's last state."""
    broker = loop.Broker(out).start()
    procs = []
    obs = None
    try:
        obs = loop.Observer(broker.port, on_message=wire)
        server = loop.start([os.path.join(bin_dir, "aemc-server"), "--config",
                             os.path.join(CONFIG, "server.json"), "--broker", broker.uri,
                             "--client-id", server_id, "--log-level", "info"],
                            os.path.join(out, "server.log"))
        procs.append(server)
        time.sleep(0.5)
        plant = loop.start(plant_argv + ["--broker", broker.uri, "--duration", str(DURATION_S),
                                         "--summary", summary_path, "--trace", trace_path,
                                         "--seed", str(seed)],
                           os.path.join(out, "plant.log"))
        procs.append(plant)
        t0 = time.monotonic()
        obs.publish_target("cil1", 0.0)
        time.sleep(TARGET_AT_S)
        t_target = time.monotonic()
        obs.publish_target("cil1", TARGET_M)
        # Bad commands in the middle of the run, spread over 3 s.
        time.sleep(5.0)
        for _ in range(BAD_EACH):
            for payload in BAD.values():
                obs.publish("aemc/v1/plant/cil1/cmd", payload)
                time.sleep(0.2)
        try:
            rc = plant.wait(DURATION_S + 30 - (time.monotonic() - t0))
        except subprocess.TimeoutExpired:
            rc = None
        check(rc == 0, "%s exited 0 (got %s)" % (plant_name, rc))
        time.sleep(1.0)  # a last state publication after the final measurements
        state = obs.get("aemc/v1/plant/cil1/state") or {}
        status = loop.retained_status(broker.port, "aemc/v1/plant/cil1/status")
        check(status is not None and status.get("state") == "offline",
              "the plant left 'offline' retained at its end (got %s)" % status)
        check(loop.terminate(server) == 0, "aemc-server exited 0 on SIGTERM")
    finally:
        for p in procs:
            loop.terminate(p)
        if obs:
            obs.stop()
        broker.stop()
    return t_target, state


def tracking_error(trace_path, t_target):
    """The errors (true position - 10 m) of the trace's rows from SETTLE_AFTER_S after the step
    (t_monotonic_s,x_true,...) and their RMS (None if there are none)."""
    rows = []
    with open(trace_path) as f:
        next(f)
        for line in f:
            t, x = map(float, line.split(",")[:2])
            rows.append((t, x))
    window = [x - TARGET_M for t, x in rows if t >= t_target + SETTLE_AFTER_S]
    rms = (sum(e * e for e in window) / len(window)) ** 0.5 if window else None
    return window, rms


def check_tracking(check, trace_path, t_target, sims, what):
    """Checks the trace's tracking window (more than 100 samples) and that its RMS is below the
    worst of `sims` (sorted RMS of aemc-sim runs, described by `what`)."""
    window, rms = tracking_error(trace_path, t_target)
    check(len(window) > 100, "%d samples in the tracking window (from 15 s after the step)" %
          len(window))
    check(rms is not None and rms < sims[-1],
          "tracking rms %s m < worst %s over seeds 1-%d = %.3f m (sims: %s)" %
          (rms and round(rms, 4), what, len(sims), sims[-1], [round(v, 3) for v in sims]))


def check_server_counters(check, state, published):
    """Every measurement accounted for by the server: received = the plant's published, and
    processed + rejected + duplicates = received."""
    c = state.get("counters", {})
    received = c.get("received")
    check(received == published and received > 0,
          "server received %s = plant published %s" % (received, published))
    rejected = sum(v for k, v in c.items() if k.startswith("rejected_"))
    check(c.get("processed", 0) + rejected + c.get("duplicates", 0) == received,
          "processed %s + rejected %s + duplicates %s = received %s" %
          (c.get("processed"), rejected, c.get("duplicates", 0), received))


def check_wire(check, wire):
    """No command applied after its validity or before its apply time, from the wire: every
    echo {seq, t_us} names a command seen on the cmd topic, took effect at or after its apply
    time and at or before the sample, and the sample is before apply (or effect) + valid_us;
    the measurement seqs run 1, 2, ... without gaps."""
    bad_echo = []
    echoed = 0
    for m in wire.meas:
        a = m.get("applied")
        if not a:
            continue
        echoed += 1
        cmd = wire.cmds.get(a["seq"])
        if cmd is None:
            bad_echo.append("echo of unseen command %s" % a["seq"])
            continue
        ref = cmd["apply_at_us"] or a["t_us"]
        if not (a["t_us"] >= cmd["apply_at_us"] and a["t_us"] <= m["t_us"] <
                ref + cmd["valid_us"]):
            bad_echo.append("meas %d at %d: cmd %d apply_at %d effect %d valid %d" %
                            (m["seq"], m["t_us"], a["seq"], cmd["apply_at_us"], a["t_us"],
                             cmd["valid_us"]))
    check(echoed > 100 and not bad_echo,
          "no command applied after its validity or before its apply time (%d echoes; %s)" %
          (echoed, bad_echo[:3]))
    seqs = [m["seq"] for m in wire.meas]
    check(seqs == list(range(1, len(seqs) + 1)), "measurement seqs 1, 2, ... without gaps")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin-dir", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=1, help="the Python mass's noise seed")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    check = Check()

    sims = [sim_summary(args.bin_dir, args.out, seed) for seed in range(1, SIM_SEEDS + 1)]
    sim_delay = sims[0]["loop_delay_s"]

    summary_path = os.path.join(args.out, "plant.json")
    trace_path = os.path.join(args.out, "plant.csv")
    wire = Wire()
    t_target, state = run_closed_loop(check, args.bin_dir, args.out,
                                      ["/usr/bin/python3", EXAMPLE], "python_plant.py",
                                      "py-server", summary_path, trace_path, args.seed, wire)

    with open(summary_path) as f:
        ps = json.load(f)
    print("  plant summary: %s" % json.dumps(ps, sort_keys=True))

    check_tracking(check, trace_path, t_target, sorted(s["tracking_rms"] for s in sims),
                   "aemc-sim rms")
    delay = state.get("delay_s")
    check(delay is not None and LINK_DELAY_S <= delay <= sim_delay + 0.1 * LINK_DELAY_S,
          "learned delay %s s in [%.2f, aemc-sim's %.3f + 0.083] s" % (delay, LINK_DELAY_S,
                                                                        sim_delay))
    check_server_counters(check, state, ps["published"])
    lost = ps["not_connected"] + ps["publish_failed"]
    check(ps["samples"] == ps["published"] + ps["kept_offline"] + ps["in_flight"] + lost and
          lost == 0 and ps["in_flight"] <= 11,
          "samples %d = published %d + kept offline %d + %d in the simulated 0.415 s uplink at "
          "the end (<= 11) + %d lost" % (ps["samples"], ps["published"], ps["kept_offline"],
                                         ps["in_flight"], lost))
    check(ps["connects"] == 1 and ps["connection_losses"] == 0,
          "one connection, no losses (%d, %d)" % (ps["connects"], ps["connection_losses"]))
    for reason in BAD:
        check(ps["rejected_" + reason] == BAD_EACH,
              "bad command counted as %s: %d of %d" % (reason, ps["rejected_" + reason],
                                                       BAD_EACH))
    others = {k: v for k, v in ps.items()
              if k.startswith("rejected_") and k[9:] not in BAD and v}
    check(not others, "no other rejections (%s)" % others)
    check(ps["buffer_accepted"] > 100 and ps["buffer_invalid"] == 0,
          "commands accepted %d, invalid %d" % (ps["buffer_accepted"], ps["buffer_invalid"]))

    check_wire(check, wire)
    return verdict(check)


if __name__ == "__main__":
    sys.exit(main())
