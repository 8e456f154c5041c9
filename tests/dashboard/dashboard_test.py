#!/usr/bin/python3
"""Browser test of the live dashboard (ctest label e2e): a real loop on loopback and the page in
Debian's headless Chromium, driven by playwright-core (tests/dashboard/browser.js).

mosquitto with a TCP and a WebSockets listener on free loopback ports (an ACL: anonymous
clients read and write the loop's topics but not targets; the operator user aemc-operator
with a password sets targets), aemc-server (config/server.json), aemc-plant
(config/plant-cil.json, Table II: 0.83 s delay, 40 ms, plus the e2e scenario's 10 ms jitter and
20 % bursty loss on both links) and the dashboard served by python's http.server. The browser
checks that live points arrive and update, that the form refuses a wrong password and an
anonymous publish and publishes the operator's target, and that the plant's trace on the page
reaches it; here the plant's own trace (noise-free position) is checked against the same bound.
A screenshot goes to --out (out/dashboard/ by default).

The bound for reaching the target: the step is 4 m from rest. The reference generator
(config/server.json reference: v_max 1 m/s, a_max 0.5 m/s^2) takes d / v_max + v_max / a_max =
4 + 2 = 6 s for it (4 m >= v_max^2 / a_max = 2 m, so it reaches v_max); then the loop settles:
config/plant-cil.json metrics.settle_after_s (15 s) is the window the project takes for that
after a target change (the e2e tracking checks start there). Bound: 6 + 15 = 21 s, plus the
0.83 s round-trip delay before the plant moves: 22 s. Reached: within 1 m of the target for
the first time. Table II's sensor noise (std about 1.5 m on y) makes the loop wander: about
+-1.4 m around a constant target in a run like this one (the plant's noise-free position in its
trace), so 1 m is a band the plant enters on its way up and not one a plant left at 0 can be
in. The page has only the noisy measurement: it takes the median of its last 25 samples (1 s)
together with the estimate. The reference the server tracks (state r_ref) is checked on the
page: it rises from 0 to the target, strictly between for samples during the 6 s ramp (5 Hz
states: at least 2 per second of it), at most v_max per second of plant time, then exactly at
the target (the limits read from config/server.json). After that the plant trace must stay within 5 m of the target to
the end (the e2e stability limit; the disturbance step of plant-cil.json, 20 N at plant time
30 s, may fall inside the run).
"""
import argparse
import csv
import json
import os
import shutil
import signal
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "tests", "e2e"))
import loop  # noqa: E402

IMPAIR = ["--jitter", "0.01", "--burst-loss", "0.2"]  # as tests/e2e/e2e.py
TARGET_M = 4.0
TOLERANCE_M = 1.0
BOUND_S = 6.0 + 15.0 + 1.0
OPERATOR = "aemc-operator"
PLANT = "cil1"
# Anonymous clients (the server, the plant, the page's viewer connection): the loop's topics,
# targets read-only. The operator: everything.
ACL = """topic readwrite aemc/v1/plant/+/meas
topic readwrite aemc/v1/plant/+/cmd
topic readwrite aemc/v1/plant/+/state
topic readwrite aemc/v1/plant/+/status
topic read aemc/v1/plant/+/target
topic readwrite aemc/v1/server/#
user aemc-operator
topic readwrite aemc/v1/#
"""


def reference_limits():
    """v_max, a_max of PLANT's reference in config/server.json and the profile's duration for
    the step 0 -> TARGET_M (bang-coast-bang: d / v_max + v_max / a_max when it reaches v_max)."""
    with open(os.path.join(ROOT, "config", "server.json")) as f:
        cfg = json.load(f)
    ref = next(p for p in cfg["plants"] if p["id"] == PLANT)["controller"]["reference"]
    v, a = float(ref["v_max"]), float(ref["a_max"])
    ramp = TARGET_M / v + v / a if TARGET_M >= v * v / a else 2.0 * (TARGET_M / a) ** 0.5
    return v, ramp


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin-dir", default=os.path.join(ROOT, "build", "bin"))
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "dashboard"))
    ap.add_argument("--chromium", default="/usr/bin/chromium")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    node = shutil.which("node")
    driver = os.path.join(ROOT, "dashboard", "node_modules", "playwright-core")
    for what, path in (("node", node), ("chromium", a.chromium), ("playwright-core", driver),
                       ("mqtt.js", os.path.join(ROOT, "dashboard", "node_modules", "mqtt")),
                       ("uPlot", os.path.join(ROOT, "dashboard", "node_modules", "uplot"))):
        if not path or not os.path.exists(path):
            print(f"dashboard test: {what} not found ({path}); scripts/setup installs it")
            return 1
    v_max, ramp_s = reference_limits()
    password = "op-" + os.urandom(6).hex()
    broker = loop.Broker(a.out, users={OPERATOR: password}, acl=ACL, websockets=True,
                         anonymous=True).start()
    procs = []
    failures = []
    try:
        web, web_port = loop.serve_static(os.path.join(ROOT, "dashboard"),
                                          os.path.join(a.out, "http.log"))
        procs.append(web)
        op = loop.Observer(broker.port, username=OPERATOR, password=password,
                           client_id="dashboard-test-operator")
        server = loop.start([os.path.join(a.bin_dir, "aemc-server"), "--config",
                             os.path.join(ROOT, "config", "server.json"), "--broker", broker.uri,
                             "--client-id", "dashboard-test-server"],
                            os.path.join(a.out, "server.log"))
        procs.append(server)
        trace = os.path.join(a.out, "plant.csv")
        plant = loop.start([os.path.join(a.bin_dir, "aemc-plant"), "--config",
                            os.path.join(ROOT, "config", "plant-cil.json"), "--broker",
                            broker.uri, "--duration", "0", "--no-status", "--trace-csv", trace,
                            "--summary-json", os.path.join(a.out, "plant.json")] + IMPAIR,
                           os.path.join(a.out, "plant.log"))
        procs.append(plant)
        op.publish_target(PLANT, 0.0)
        url = (f"http://127.0.0.1:{web_port}/index.html?broker={broker.ws_uri}&window=45")
        print(f"dashboard test: {url}; logs and screenshot in {a.out}")
        shot = os.path.join(a.out, "dashboard.png")
        # Its own process group: on a timeout the driver and the Chromium it started go
        # together.
        drv = subprocess.Popen([node, os.path.join(ROOT, "tests", "dashboard", "browser.js"),
                                "--url", url, "--plant", PLANT, "--target", str(TARGET_M),
                                "--user", OPERATOR, "--password", password,
                                "--bound", str(BOUND_S), "--tolerance", str(TOLERANCE_M),
                                "--v-max", str(v_max), "--ramp-s", str(ramp_s),
                                "--screenshot", shot, "--chromium", a.chromium],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               start_new_session=True)
        try:
            output, _ = drv.communicate(timeout=BOUND_S + 60)
        except subprocess.TimeoutExpired:
            os.killpg(drv.pid, signal.SIGKILL)
            output, _ = drv.communicate()
            failures.append(f"browser driver killed after {BOUND_S + 60:.0f} s")
        lines = output.splitlines()
        print("\n".join(ln for ln in lines if not ln.startswith("RESULT ")))
        result = next((json.loads(ln[7:]) for ln in lines if ln.startswith("RESULT ")), None)
        if drv.returncode != 0 or result is None:
            failures.append(f"browser checks (exit {drv.returncode})")
        rc = loop.terminate(plant)
        if rc != 0:
            failures.append(f"aemc-plant exited {rc} on SIGTERM")
        op.stop()
        failures += check_plant_trace(trace)
    finally:
        for p in procs:
            loop.terminate(p)
        broker.stop()
    print("dashboard test: " + ("PASSED" if not failures else "FAILED: " + "; ".join(failures)))
    return 0 if not failures else 1


def check_plant_trace(trace):
    """The plant's own trace: after the plant learned the target, its (noise-free) position
    reaches it within the same tolerance and bound."""
    failures = []
    with open(trace, newline="") as f:
        rows = list(csv.DictReader(f))
    t = [int(r["t_us"]) * 1e-6 for r in rows]
    target = [float(r["target"] or "nan") for r in rows]  # empty before the first target
    pos = [float(r["position"]) for r in rows]
    i0 = next((i for i, r in enumerate(target) if abs(r - TARGET_M) < 1e-9), None)
    if i0 is None:
        return [f"the plant never saw the target {TARGET_M}"]
    i1 = next((i for i in range(i0, len(t)) if abs(pos[i] - TARGET_M) < TOLERANCE_M), None)
    took = t[i1] - t[i0] if i1 is not None else None
    ok = took is not None and took <= BOUND_S
    print(f"  {'ok  ' if ok else 'FAIL'}  plant trace: target {TARGET_M} seen at plant time "
          f"{t[i0]:.2f} s, position within {TOLERANCE_M} m after "
          f"{'never' if took is None else f'{took:.2f} s'} (bound {BOUND_S} s)")
    if not ok:
        failures.append("plant trace did not reach the target in the bound")
        return failures
    worst = max(abs(p - TARGET_M) for p in pos[i1:])
    ok = worst < 5.0
    print(f"  {'ok  ' if ok else 'FAIL'}  plant trace: then within {worst:.2f} m of the target "
          f"to the end at plant time {t[-1]:.1f} s (stability limit 5 m)")
    if not ok:
        failures.append("plant trace left the target by 5 m or more")
    return failures


if __name__ == "__main__":
    sys.exit(main())
