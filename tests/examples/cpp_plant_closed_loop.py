#!/usr/bin/python3
"""Closed loop with examples/cpp_plant, the C++ plant on the SDK (ctest label integration): a
real mosquitto on a free loopback port (tests/e2e/loop.py's Broker), the real aemc-server with
config/server.json, and cpp_plant with examples/cpp_plant/plant.json (the simulated 50 kg mass
with the Table II noise, no link delay: the SDK publishes and applies on its own clock); a
10 m target step 2 s in, 25 s of plant time.

Checks:
  - tracking: RMS of (true position - 10 m) from 15 s after the step (the server's reference
    profile, v_max 1 m/s and a_max 0.5 m/s^2, is at 10 m about 12 s after it) to the end, below
    the worst tracking_rms of aemc-sim over seeds 1-10 on the same scenario without the link
    delay (config/cil.json with uplink and downlink delay_s 0, --duration 25). The example
    draws its own noise (std::mt19937_64, not the simulator's streams), so its run is one more
    draw of the distribution the simulator samples; the worst of 10 is about its 90th
    percentile;
  - counters balance: the SDK's samples = published + kept offline + dropped, commands
    received = decoded + rejected, decoded = accepted + stale + invalid + expired; the
    server's received = the plant's published and processed + rejected + duplicates =
    received;
  - no command applied after its validity or before its apply time, from the wire
    (tests/python/closed_loop.py's check_wire), and the seqs without gaps;
  - bad input: the malformed, oversized, wrong-size, wrong-version and unknown-field payloads
    of tests/python/closed_loop.py published on the cmd topic during the run are each counted
    under their reason, exactly as many as were sent, nothing else is rejected, and the loop
    still tracks;
  - one connection, the retained status 'offline' at the end (the SDK's Stop()).

Usage: cpp_plant_closed_loop.py --bin-dir DIR --out DIR [--seed S]
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "python"))

from closed_loop import (BAD, BAD_EACH, DURATION_S, Wire, check_server_counters,  # noqa: E402
                         check_tracking, check_wire, run_closed_loop)
from common import ROOT, Check, loop, verdict  # noqa: E402

CONFIG = os.path.join(ROOT, "config")
PLANT_CONFIG = os.path.join(ROOT, "examples", "cpp_plant", "plant.json")
SIM_SEEDS = 10


def sim_bound(bindir, out):
    with open(os.path.join(CONFIG, "cil.json")) as f:
        scenario = json.load(f)
    scenario["uplink"]["delay_s"] = 0.0
    scenario["downlink"]["delay_s"] = 0.0
    path = os.path.join(out, "cil-no-delay.json")
    with open(path, "w") as f:
        json.dump(scenario, f, indent=1)
    sims = [loop.sim_summary(bindir, path, out, seed,
                             ["--controller", "async-emc", "--duration", str(DURATION_S)])
            for seed in range(1, SIM_SEEDS + 1)]
    return sorted(s["tracking_rms"] for s in sims)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bin-dir", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=1, help="the example's noise seed")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    check = Check()
    sims = sim_bound(args.bin_dir, args.out)

    summary_path = os.path.join(args.out, "plant.json")
    trace_path = os.path.join(args.out, "plant.csv")
    wire = Wire()
    t_target, state = run_closed_loop(
        check, args.bin_dir, args.out,
        [os.path.join(args.bin_dir, "cpp_plant"), "--config", PLANT_CONFIG], "cpp_plant",
        "cpp-example-server", summary_path, trace_path, args.seed, wire)

    with open(summary_path) as f:
        ps = json.load(f)
    print("  plant counters: %s" % json.dumps(ps, sort_keys=True))

    check_tracking(check, trace_path, t_target, sims, "aemc-sim rms without link delay")

    dropped = sum(ps["dropped"].values())
    check(ps["samples"] == ps["published"] + ps["kept_offline"] + dropped and dropped == 0,
          "samples %d = published %d + kept offline %d + dropped %d (0)" %
          (ps["samples"], ps["published"], ps["kept_offline"], dropped))
    cmds, buf = ps["commands"], ps["buffer"]
    check(cmds["received"] == cmds["decoded"] + cmds["rejected_total"],
          "commands received %d = decoded %d + rejected %d" %
          (cmds["received"], cmds["decoded"], cmds["rejected_total"]))
    check(cmds["decoded"] == buf["accepted"] + buf["stale"] + buf["invalid"] + buf["expired"],
          "decoded %d = accepted %d + stale %d + invalid %d + expired %d" %
          (cmds["decoded"], buf["accepted"], buf["stale"], buf["invalid"], buf["expired"]))
    check(buf["accepted"] > 100 and buf["invalid"] == 0,
          "commands accepted %d, invalid %d" % (buf["accepted"], buf["invalid"]))
    for reason in BAD:
        check(cmds["rejected"][reason] == BAD_EACH,
              "bad command counted as %s: %d of %d" % (reason, cmds["rejected"][reason],
                                                       BAD_EACH))
    others = {k: v for k, v in cmds["rejected"].items() if k not in BAD and v}
    check(not others, "no other rejections (%s)" % others)
    check_server_counters(check, state, ps["published"])
    check(ps["connects"] == 1 and ps["connection_losses"] == 0,
          "one connection, no losses (%d, %d)" % (ps["connects"], ps["connection_losses"]))
    check_wire(check, wire)
    return verdict(check)


if __name__ == "__main__":
    sys.exit(main())
