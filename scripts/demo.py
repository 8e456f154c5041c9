#!/usr/bin/python3
"""The main job: a cloud-in-the-loop run on this machine.

Starts a mosquitto on a free loopback port (or uses --broker), aemc-server and aemc-plant with
the Table II configs (or the rotary case with --rotary), changes the target once, early, in about
30 s of real time, prints a summary, writes the Fig. 4 / Fig. 5 plots as PNG, and stops
everything it started. Run through ./scripts/demo, which sets up and builds first.

By default both links carry the e2e scenario's impairments (tests/e2e/e2e.py): up to 10 ms of
uniform jitter and 20 % Gilbert-Elliott bursty loss, so T_i varies as in the paper's Fig. 5 and
the summary counts the drops; --clean runs the unimpaired link (a flat 40 ms T_i).

The embedded broker also listens for MQTT over WebSockets on a second loopback port, and the
live dashboard (dashboard/, served by Debian's python http.server on loopback) is printed as a
URL and stays live while the demo runs; --dashboard runs the plant until Ctrl-C.
"""
import argparse
import csv
import json
import os
import select
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests", "e2e"))
import loop  # noqa: E402

# The e2e scenario's impairments (tests/e2e/e2e.py IMPAIR), on both links.
IMPAIR = ["--jitter", "0.01", "--burst-loss", "0.2"]
DASHBOARD = os.path.join(ROOT, "dashboard")
VENDORED = [os.path.join(DASHBOARD, "node_modules", p) for p in
            ("mqtt/dist/mqtt.min.js", "uplot/dist/uPlot.iife.min.js")]


def open_screenshot(url, png, out):
    """Headless Chromium on the dashboard (tests/dashboard/screenshot.js), opened before the
    loop starts so the page sees all of it; returns the process once the page is connected,
    None if it could not connect in 30 s."""
    log = open(os.path.join(out, "screenshot.log"), "w")
    proc = subprocess.Popen(["node", os.path.join(ROOT, "tests", "dashboard", "screenshot.js"),
                             url + "&window=60", os.path.abspath(png)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=log, text=True, start_new_session=True)
    ready = select.select([proc.stdout], [], [], 30.0)[0] and proc.stdout.readline().strip()
    if ready == "ready":
        return proc
    loop.terminate(proc)
    print(f"[demo] no screenshot: the page did not connect (see {out}/screenshot.log)")
    return None


def take_screenshot(proc, png):
    """Tells the page to take its screenshot now and waits for it; returns None."""
    try:
        proc.stdin.write("shot\n")
        proc.stdin.flush()
        proc.wait(30)
    except (OSError, subprocess.TimeoutExpired):
        loop.terminate(proc)
    print(f"\n[demo] dashboard screenshot: {png}" if proc.returncode == 0 else
          "\n[demo] no screenshot (see screenshot.log)")
    return None


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--broker", help="use this broker (tcp://host:port) instead of starting one")
    ap.add_argument("--rotary", action="store_true", help="the rotary case (Table I)")
    ap.add_argument("--duration", type=float, default=30.0, help="real-time seconds (30)")
    ap.add_argument("--bin-dir", default=os.path.join(ROOT, "build", "bin"))
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "demo"))
    ap.add_argument("--plant-args", default="", help="extra aemc-plant flags, e.g. '--loss 0.2'")
    ap.add_argument("--clean", action="store_true",
                    help="no injected jitter or loss (default: 10 ms jitter, 20 %% bursty loss)")
    ap.add_argument("--dashboard", action="store_true",
                    help="keep the loop and the live dashboard running until Ctrl-C")
    ap.add_argument("--ws-broker", metavar="ws://HOST:PORT",
                    help="with --broker: its MQTT WebSockets listener, for the dashboard")
    ap.add_argument("--screenshot", metavar="PNG",
                    help="a screenshot of the live dashboard in headless Chromium, opened at the "
                         "start and taken 3 s before the end (40 s with --dashboard): the "
                         "README's docs/figures/dashboard.png")
    a = ap.parse_args()
    if a.ws_broker and not a.ws_broker.startswith(("ws://", "wss://")):
        ap.error(f"--ws-broker: \"{a.ws_broker}\" is not a ws:// or wss:// URL")
    impair = [] if a.clean else IMPAIR
    duration = 0.0 if a.dashboard else a.duration
    os.makedirs(a.out, exist_ok=True)
    case = "rotary" if a.rotary else "cil"
    server_cfg = os.path.join(ROOT, "config", "server-rotary.json" if a.rotary else "server.json")
    plant_cfg = os.path.join(ROOT, "config", "plant-rotary.json" if a.rotary else "plant-cil.json")
    with open(server_cfg) as f:
        server_json = json.load(f)
    plant_id = server_json["plants"][0]["id"]
    sid = server_json["server_id"]

    broker = web = shot = dashboard_url = None
    if a.broker:
        uri = a.broker
        host, port = uri.split("://", 1)[-1].rsplit(":", 1)
        port = int(port)
        ws_uri = a.ws_broker
    else:
        broker = loop.Broker(a.out, websockets=True).start()
        uri, host, port, ws_uri = broker.uri, "127.0.0.1", broker.port, broker.ws_uri
    print(f"[demo] broker {uri}; logs, traces and plots in {a.out}")
    print("[demo] link: " + ("clean (no injected jitter or loss)" if a.clean else
                             "10 ms jitter and 20 % bursty loss on both links (--clean: none)"))
    missing = [p for p in VENDORED if not os.path.exists(p)]
    if missing:
        print(f"[demo] no dashboard: {missing[0]} is missing (scripts/setup installs it)")
    elif not ws_uri:
        print("[demo] no dashboard: give --ws-broker, the broker's MQTT WebSockets listener")
    else:
        web, web_port = loop.serve_static(DASHBOARD, os.path.join(a.out, "http.log"))
        dashboard_url = f"http://127.0.0.1:{web_port}/index.html?broker={ws_uri}"
        print(f"[demo] live dashboard: {dashboard_url}"
              + (" (Ctrl-C ends the demo)" if a.dashboard else
                 f" (live for the run's {a.duration:.0f} s; --dashboard keeps it until Ctrl-C)"))
    if a.screenshot and dashboard_url:
        shot = open_screenshot(dashboard_url, a.screenshot, a.out)
    shot_at = 40.0 if a.dashboard else a.duration - 3.0
    obs = loop.Observer(port, host=host)
    server = loop.start([os.path.join(a.bin_dir, "aemc-server"), "--config", server_cfg,
                         "--broker", uri, "--client-id", f"aemc-demo-server-{os.getpid()}"],
                        os.path.join(a.out, "server.log"))
    time.sleep(0.5)
    trace = os.path.join(a.out, "plant.csv")
    summary = os.path.join(a.out, "plant.json")
    plant = loop.start([os.path.join(a.bin_dir, "aemc-plant"), "--config", plant_cfg,
                        "--broker", uri, "--duration", str(duration), "--no-status",
                        "--summary-json", summary, "--trace-csv", trace] + impair +
                       a.plant_args.split(),
                       os.path.join(a.out, "plant.log"))
    # One target change early, so the plant's tracking window (settle_after_s after the last
    # change, 15 s for Table II) falls inside the run.
    if a.rotary:
        steps = [(1.0, {"v": 1, "r": 20.0, "mode": "velocity"})]
    else:
        steps = [(2.0, {"v": 1, "r": 10.0})]
    obs.client.publish(f"aemc/v1/plant/{plant_id}/target",
                       json.dumps({"v": 1, "r": 0.0, **({"mode": "velocity"} if a.rotary else {})}),
                       qos=1, retain=True).wait_for_publish(5)
    t0 = time.monotonic()
    rc = None
    try:
        for at, payload in steps:
            while time.monotonic() - t0 < at and plant.poll() is None:
                time.sleep(0.1)
            obs.client.publish(f"aemc/v1/plant/{plant_id}/target", json.dumps(payload), qos=1,
                               retain=True).wait_for_publish(5)
            print(f"[demo] t = {time.monotonic() - t0:5.1f} s: target {payload['r']}")
        while plant.poll() is None and (a.dashboard or time.monotonic() - t0 < a.duration + 30):
            time.sleep(0.2)
            if shot and time.monotonic() - t0 > shot_at:
                shot = take_screenshot(shot, a.screenshot)
            st = obs.get(f"aemc/v1/plant/{plant_id}/state")
            if st and sys.stdout.isatty():
                print(f"\r[demo] t = {time.monotonic() - t0:5.1f} s  x_hat = "
                      f"{st.get('x_hat', [0])[0]:8.3f}  T_i = {1e3 * st.get('T_s', 0):6.1f} ms  "
                      f"delay = {st.get('delay_s') or 0:.3f} s", end="", flush=True)
        rc = plant.wait(10)
    except KeyboardInterrupt:
        print("\n[demo] Ctrl-C: stopping the plant (it writes its summary)")
        rc = loop.terminate(plant)
    finally:
        if shot:
            take_screenshot(shot, a.screenshot)
        if plant.poll() is None:
            loop.terminate(plant)
        time.sleep(0.5)
        state = obs.get(f"aemc/v1/plant/{plant_id}/state") or {}
        states = list(obs.states)
        src = loop.terminate(server)
        obs.clear_target(plant_id)
        obs.stop()
        if web:
            loop.terminate(web)
        if broker:
            broker.stop()
    print()
    if rc != 0 or not os.path.exists(summary):
        print(f"[demo] aemc-plant failed (exit {rc}); see {a.out}/plant.log")
        return 1
    with open(summary) as f:
        ps = json.load(f)
    tr, ti = ps["tracking"], ps["T_i"]["published"]
    c = state.get("counters", {})
    print("[demo] summary")
    print(f"  plant {plant_id} ({case}), {ps['duration_s']:.1f} s, {ps['samples']} samples, link "
          + ("clean" if a.clean else "with 10 ms jitter and 20 % bursty loss"))
    unit = "rad/s" if a.rotary else "m"
    print(f"  tracking error after settling: rms {tr['rms']:.3f} {unit}, max {tr['max']:.3f} {unit}"
          if tr.get("rms") is not None else "  tracking error: no settled window")
    if ti.get("mean_s") is not None:
        print(f"  T_i seen by the server: mean {1e3 * ti['mean_s']:.1f} ms, std "
              f"{1e3 * ti['std_s']:.1f} ms, max {1e3 * ti['max_s']:.1f} ms")
    print(f"  uplink dropped {ps['uplink']['dropped_total']}, downlink dropped "
          f"{ps['downlink']['dropped_total']}, fallbacks {ps['fallback']['count']}, "
          f"commands applied after validity {ps['applied_after_validity']}")
    print(f"  server: received {c.get('received')}, processed {c.get('processed')}, commands "
          f"sent {c.get('commands_sent')}, delay learned from the echo "
          + (f"{state['delay_s']:.3f} s" if state.get("delay_s") is not None else "none")
          + f"; exit code {src}")
    # Plots: Fig. 4 (position, estimate, target) and Fig. 5 (T_i) from the plant trace and the
    # estimates the server published.
    with open(os.path.join(a.out, "states.jsonl"), "w") as f:
        for _, s in states:
            f.write(json.dumps(s) + "\n")
    subprocess.run(["/usr/bin/python3", os.path.join(ROOT, "scripts", "plot.py"), "loop",
                    trace, a.out], check=False)
    for name in ("fig4_position.png", "fig5_Ti.png"):
        print(f"  plot: {os.path.join(a.out, name)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
