#!/usr/bin/python3
"""End-to-end check (ctest label e2e): real mosquitto, aemc-server and aemc-plant as separate
processes on loopback, Table II (0.83 s delay, 40 ms) plus 10 ms jitter and 20 % bursty loss
on both links, a target step, about 30 s.

  e2e.py --case steady   stability, tracking bound, learned delay, message accounting,
                         no command applied after its validity
  e2e.py --case restart  aemc-server killed and restarted mid-run: the plant falls back to the
                         safe command within its validity window and control resumes

The tracking bound is derived from the simulator: aemc-sim runs the same scenario (same
configs, duration, impairments, target time) over 5 seeds and the bound is 1.5 x the worst
of them; the real-time loop adds only scheduling noise to what the simulator models.
aemc-plant and aemc-sim derive their random components from the seed alike
(plant::run_component_seed), so the plant's run with --seed S (1 here) sees the noise, loss and
jitter realisation of `aemc-sim --seed S`, and the run is also compared with that simulation.

Measurement options (the ctest cases use the defaults): --seed S, --duration D, --clean (no
injected jitter or loss, in the plant and in the simulated bound).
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
IMPAIR = ["--jitter", "0.01", "--burst-loss", "0.2"]
DURATION_S = 32.0
SEED = 1
TARGET_AT_S = 2.0
TARGET_M = 10.0
DELAY_S = 0.83


CONFIG = os.path.join(ROOT, "config")


def sim_rms(bindir, out, seed):
    return loop.sim_summary(bindir, os.path.join(CONFIG, "cil.json"), out, seed,
                            ["--duration", str(DURATION_S)] + IMPAIR)["tracking_rms"]


def sim_bound(bindir, out):
    return max(sim_rms(bindir, out, seed) for seed in range(1, 6))


def run_loop(bindir, out, case, check):
    broker = loop.Broker(out).start()
    obs = loop.Observer(broker.port)
    server_cmd = [os.path.join(bindir, "aemc-server"), "--config",
                  os.path.join(CONFIG, "server.json"), "--broker", broker.uri,
                  "--client-id", "e2e-server", "--log-level", "info"]
    plant_summary = os.path.join(out, "plant.json")
    plant_trace = os.path.join(out, "plant.csv")
    server = loop.start(server_cmd, os.path.join(out, "server.log"))
    time.sleep(0.5)
    plant = loop.start([os.path.join(bindir, "aemc-plant"), "--config",
                        os.path.join(CONFIG, "plant-cil.json"), "--broker", broker.uri,
                        "--duration", str(DURATION_S), "--no-status", "--summary-json",
                        plant_summary, "--trace-csv", plant_trace, "--seed", str(SEED)] + IMPAIR,
                       os.path.join(out, "plant.log"))
    t0 = time.monotonic()
    obs.publish_target("cil1", 0.0)
    while time.monotonic() - t0 < TARGET_AT_S:
        time.sleep(0.05)
    obs.publish_target("cil1", TARGET_M)
    kill_at = restart_at = None
    if case == "restart":
        while time.monotonic() - t0 < 14.0:
            time.sleep(0.05)
        server.kill()  # a crash: no orderly offline, the last will speaks for it
        server.wait()
        kill_at = time.monotonic() - t0
        while time.monotonic() - t0 < 18.0:
            time.sleep(0.05)
        check(loop.retained_status(broker.port, "aemc/v1/server/aemc1/status") is not None and
              loop.retained_status(broker.port, "aemc/v1/server/aemc1/status").get("state") ==
              "offline", "killed server: its last will left 'offline' retained")
        server = loop.start(server_cmd, os.path.join(out, "server.log"))
        restart_at = time.monotonic() - t0
    try:
        rc = plant.wait(DURATION_S + 30)
    except subprocess.TimeoutExpired:
        plant.kill()
        rc = None
    check(rc == 0, f"aemc-plant exited 0 (got {rc})")
    time.sleep(1.0)  # a last state publication after the final measurements
    state = obs.get("aemc/v1/plant/cil1/state") or {}
    rc = loop.terminate(server)
    check(rc == 0, f"aemc-server exited 0 on SIGTERM (got {rc})")
    status = loop.retained_status(broker.port, "aemc/v1/server/aemc1/status")
    check(status is not None and status.get("state") == "offline",
          f"SIGTERM left 'offline' retained (got {status})")
    obs.stop()
    broker.stop()
    with open(plant_summary) as f:
        ps = json.load(f)
    return ps, state, plant_trace, kill_at, restart_at


def run_external(broker, summary_path, check):
    """docker compose: broker, server and plant are services; only observe and drive."""
    host, port = broker.rsplit(":", 1)
    obs = loop.Observer(int(port), host=host)
    obs.publish_target("cil1", 0.0)
    time.sleep(TARGET_AT_S)
    obs.publish_target("cil1", TARGET_M)
    deadline = time.monotonic() + DURATION_S + 60
    while not os.path.exists(summary_path) and time.monotonic() < deadline:
        time.sleep(0.5)
    time.sleep(1.5)  # the file is written at the plant's end; let the server's state follow
    state = obs.get("aemc/v1/plant/cil1/state") or {}
    obs.stop()
    check(os.path.exists(summary_path), f"plant summary {summary_path} appeared")
    with open(summary_path) as f:
        return json.load(f), state


def steady(bindir, out, external=None, plant_summary=None):
    check = loop.Check()
    bound = 1.5 * sim_bound(bindir, out)
    same_seed = sim_rms(bindir, out, SEED)
    if external:
        ps, state = run_external(external, plant_summary, check)
    else:
        ps, state, _, _, _ = run_loop(bindir, out, "steady", check)
    tr = ps["tracking"]
    print(f"  plant: tracking rms {tr['rms']} m, max {tr['max']} m; simulated with seed {SEED}: "
          f"{same_seed:.3f} m; sim-derived bound {bound:.3f} m")
    check(tr["has_target"] and tr["samples"] > 100, "tracking window has samples")
    check(tr["max"] is not None and tr["max"] < 5.0,
          "loop stable: max tracking error after settling < 5 m (the simulator's limit)")
    check(tr["rms"] is not None and tr["rms"] < bound,
          f"tracking rms {tr['rms']} < 1.5 x worst simulated rms = {bound:.3f}")
    delay = state.get("delay_s")
    check(delay is not None and abs(delay - DELAY_S) <= 0.1 * DELAY_S,
          f"learned delay {delay} s within 10 % of {DELAY_S} s")
    c = state.get("counters", {})
    received = c.get("received")
    check(received == ps["published"],
          f"server received {received} = plant published {ps['published']}")
    rejected = sum(v for k, v in c.items() if k.startswith("rejected_"))
    handled = c.get("processed", 0) + rejected + c.get("duplicates", 0)
    check(handled == received,
          f"processed {c.get('processed')} + rejected {rejected} + duplicates "
          f"{c.get('duplicates', 0)} = received {received}")
    up = ps["uplink"]
    check(ps["samples"] == up["submitted"], "every sample went through the uplink model")
    check(up["submitted"] == up["dropped_total"] + (up["delivered"] - up["duplicated"]) +
          up["pending_at_end"],
          f"uplink: {up['submitted']} sampled = {up['dropped_total']} dropped by the injected "
          f"impairment + {up['delivered'] - up['duplicated']} delivered + "
          f"{up['pending_at_end']} in flight at the end")
    check(ps["published"] == up["delivered"] - up["pending_at_end"] or
          ps["published"] == up["delivered"],
          f"published {ps['published']} = uplink deliveries {up['delivered']}")
    check(ps["applied_after_validity"] == 0, "no command applied after its validity")
    # Overruns (> 2 ms late) are counted, not absorbed; a loaded 2-core machine produces some.
    check(ps["pacing"]["overruns"] * 20 < ps["pacing"]["events"],
          f"pacing overruns {ps['pacing']['overruns']} < 5 % of {ps['pacing']['events']} "
          f"(max lateness {ps['pacing']['max_lateness_ms']} ms)")
    return check.failures


def restart(bindir, out):
    check = loop.Check()
    ps, state, trace, kill_at, restart_at = run_loop(bindir, out, "restart", check)
    with open(trace) as f:
        rows = list(csv.DictReader(f))
    t = [int(r["t_us"]) * 1e-6 for r in rows]
    fb = [r["fallback"] == "1" for r in rows]
    # Plant time ~ wall time since the plant started (pace 1), which was ~0.5 s after t0.
    kill_plant = kill_at - 0.5
    valid_s = 1.0  # config/server.json command.valid_us
    first_fb = next((ti for ti, f in zip(t, fb) if f and ti > kill_plant), None)
    check(first_fb is not None, "plant fell back after the server was killed")
    if first_fb is not None:
        limit = kill_plant + DELAY_S + valid_s + 0.5
        check(first_fb <= limit,
              f"fallback at {first_fb:.2f} s <= kill {kill_plant:.2f} + delay + validity "
              f"+ 0.5 s = {limit:.2f} s")
    resumed = next((ti for ti, f in zip(t, fb) if ti > restart_at - 0.5 and not f and
                    ti > (first_fb or 0)), None)
    check(resumed is not None and resumed < restart_at + 8.0,
          f"control resumed after the restart (first non-fallback sample at {resumed})")
    last = rows[-1]
    err = abs(float(last["position"]) - TARGET_M)
    check(err < 5.0, f"back near the target at the end: |p - r| = {err:.2f} m < 5 m")
    check(ps["applied_after_validity"] == 0, "no command applied after its validity")
    return check.failures


def main():
    global CONFIG, SEED, DURATION_S, IMPAIR
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin-dir", default=os.path.join(ROOT, "build/bin"))
    ap.add_argument("--case", choices=["steady", "restart"], required=True)
    ap.add_argument("--out", default=None)
    ap.add_argument("--config-dir", default=CONFIG)
    ap.add_argument("--external", metavar="HOST:PORT",
                    help="broker of an already running server and plant (docker compose); "
                         "only the steady case, without the process-control checks")
    ap.add_argument("--plant-summary", help="with --external: the plant's --summary-json file")
    ap.add_argument("--seed", type=int, default=SEED, help="the plant's run seed (measurements)")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="plant seconds")
    ap.add_argument("--clean", action="store_true", help="no injected jitter or loss")
    a = ap.parse_args()
    CONFIG = a.config_dir
    SEED, DURATION_S = a.seed, a.duration
    if a.clean:
        IMPAIR = []
    if a.external and (a.case != "steady" or not a.plant_summary):
        ap.error("--external needs --case steady and --plant-summary")
    out = a.out or os.path.join("/tmp", f"aemc-e2e-{a.case}-{os.getpid()}")
    os.makedirs(out, exist_ok=True)
    print(f"e2e {a.case}: logs and traces in {out}")
    if a.case == "steady":
        failures = steady(a.bin_dir, out, a.external, a.plant_summary)
    else:
        failures = restart(a.bin_dir, out)
    passed = not failures
    print(f"e2e {a.case}: {'PASSED' if passed else 'FAILED: ' + '; '.join(failures)}")
    sys.exit(0 if passed else 1)


if __name__ == "__main__":
    main()
