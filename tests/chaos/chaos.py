#!/usr/bin/python3
"""Chaos suite (ctest label chaos, issue 11 item 6): a real mosquitto, aemc-server and aemc-plant
as separate processes on loopback, each case with its own broker on a free port, and one fault
per case: broker kill and restart, broker stall, daemon stall, daemon kill and restart, plant
clock steps, a flood of messages for unknown plants, oversized and malformed payloads, wrong
credentials, an ACL-protected broker with per-plant users.

Scenario (fast, so recovery is visible): the Table II plant and controller (config/server.json,
config/plant-cil.json: 50 kg mass, 40 ms periodic control, 1 s validity, horizon 10) with a
0.1 s constant delay each way (--uplink-delay/--downlink-delay, instead of 0.415 s) and the
sensor noise power lowered from 0.1 to 0.001 so that the tracking error shows the faults rather
than the noise; target 1 m from the start, 16 s of plant time, the fault at 7 s.

Figures per case (from the plant's --trace-csv and --summary-json and the server's counters
topic, aemc/v1/server/<id>/counters, published every second here):
  steady max   max |position - target| over [STEADY_FROM_S, fault start)
  excursion    max |position - target| from the fault start to the end
  recovery     from the end of the fault to the first sample at which a command newer than any
               applied before the fault end is in force (fallback off); 40 ms resolution
  accounting   plant published (its summary) against server received (its counters), every
               sample either published or dropped for a named reason
  validity     the plant's applied_after_validity counter is 0

  chaos.py --case broker_kill [--case ...] | --group broker | --all   [--bin-dir, --out]
"""
import argparse
import concurrent.futures
import csv
import io
import json
import os
import re
import subprocess
import sys
import threading
import time
import traceback

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.join(ROOT, "tests", "e2e"))
import loop  # noqa: E402
import paho.mqtt.client as mqtt  # noqa: E402

# ---- scenario -------------------------------------------------------------------------------
DELAY_S = 0.1           # each way
DURATION_S = 16.0       # plant seconds
FAULT_AT_S = 7.0        # plant time of the fault
STEADY_FROM_S = 3.5     # the steady-state window is [STEADY_FROM_S, FAULT_AT_S)
TARGET_M = 1.0
SENSOR_NOISE_POWER = 0.001
VALID_S = 1.0           # config/server.json command.valid_us
SERVER_ID = "aemc1"
PLANT_ID = "cil1"
PREFIX = "aemc/v1"
CONFIG = os.path.join(ROOT, "config")

# ---- thresholds (named so that the lead can tighten or switch them) -------------------------
# broker_kill, from the issue (met since the transport's own reconnect and the plant's offline
# buffer: reconnect measured 0.16-0.28 s, excursion 0.9-1.3x):
BROKER_DOWN_S = 2.0                 # the broker is restarted on the same port after this
RECONNECT_MAX_S = 0.3               # server and plant reconnected within this of its return
BROKER_KILL_EXCURSION_FACTOR = 2.0  # excursion <= this x the steady-state max
BROKER_KILL_MAX_NOT_CONNECTED = 0   # samples dropped as not_connected (the plant buffers them)
BROKER_KILL_MAX_UNRECEIVED = 0      # published by the plant but never received by the server
# Follows from the reconnect target: reconnect, a measurement up, a command down, one sample.
BROKER_KILL_RECOVERY_MAX_S = RECONNECT_MAX_S + 2 * DELAY_S + 0.1
# broker_stall and daemon_stall, from the issue:
BROKER_STALL_S = 3.0
DAEMON_STALL_S = 2.0
STALL_RECOVERY_MAX_S = 0.5
# daemon_restart: the server is down this long; the plant must fall back within the validity
# of the last command (plus the downlink delay and two samples), control must resume within
# DAEMON_RESTART_RECOVERY_MAX_S of the new process's start. Measured 0.35 s (start-up,
# connect, the first measurements, one round trip); 2.5 s leaves room for a loaded machine
# (the e2e restart case allows 8 s with the 0.83 s Table II delay).
DAEMON_DOWN_S = 2.0
DAEMON_RESTART_RECOVERY_MAX_S = 2.5
# The new process starts its estimator from scratch: excursion measured 1.0-3.3x the steady
# max over 7 runs (0.10-0.29 m), so the bound is 5x rather than the suite's 3x.
DAEMON_RESTART_EXCURSION_FACTOR = 5.0
# clock steps: control resumes (a fresh command in force, applied on the new clock) within
# CLOCK_RECOVERY_MAX_S of the step: forward steps measured 0.04-0.28 s, the bound is the
# command validity. Excursion within CLOCK_EXCURSION_FACTOR x the steady max or
# CLOCK_EXCURSION_FLOOR_M, whichever is larger: forward steps measured 0.5x, the fault-free
# cases 0.6-0.9x and the stalls up to 2.2x, so 3x is the suite's "unaffected" bound. Backward
# steps measured 3.6-4.0x while the server took them for a restart and the plant's buffer kept
# the old clock; absorbed like forward steps now, 0.5-0.6x. Their factor stays separate.
CLOCK_RECOVERY_MAX_S = 1.0
CLOCK_EXCURSION_FACTOR = 3.0
CLOCK_BACKWARD_EXCURSION_FACTOR = 3.0
CLOCK_EXCURSION_FLOOR_M = 0.15
# flood_unknown, bad_payloads, acl: control "unaffected": excursion within
# UNAFFECTED_EXCURSION_FACTOR x the steady max or UNAFFECTED_EXCURSION_FLOOR_M (the flood,
# bad-payload and ACL runs measured 0.6-0.8x between the 3.5 s steady window and the 9 s after
# it; the floor is 1.7x the largest steady max seen, 0.09 m, in case
# a steady window happens to be unusually quiet).
FLOOD_N = 20000
BAD_N = 20  # of each kind
UNAFFECTED_EXCURSION_FACTOR = 3.0
UNAFFECTED_EXCURSION_FLOOR_M = 0.15
# stall excursion bound: the plant coasts on the safe command (u = 0) from the end of the last
# command's validity to the fault's end; measured 0.9-1.2x (daemon, 2 s) and 0.8-2.2x (broker,
# 3 s); 3x as for the other cases.
STALL_EXCURSION_FACTOR = 3.0
STALL_EXCURSION_FLOOR_M = 0.15
# wrong_credentials: each refused process exits within this.
REFUSED_EXIT_MAX_S = 20.0

GROUPS = {
    "broker": ["broker_kill", "broker_stall"],
    "daemon": ["daemon_stall", "daemon_restart"],
    "clock": ["clock_plus3", "clock_minus3", "clock_plus1h", "clock_minus10"],
    "input": ["flood_unknown", "bad_payloads"],
    "auth": ["wrong_credentials", "acl"],
}
CLOCK_STEPS = {"clock_plus3": 3.0, "clock_minus3": -3.0, "clock_plus1h": 3600.0,
               "clock_minus10": -10.0}


class Check:
    def __init__(self, log):
        self.failures = []
        self.log = log

    def __call__(self, ok, what):
        self.log(("  ok    " if ok else "  FAIL  ") + what)
        if not ok:
            self.failures.append(what)
        return ok


def log_time(line):
    """Wall time (time.time()) of a spdlog line '[YYYY-mm-dd HH:MM:SS.mmm] ...' (local time)."""
    m = re.match(r"\[(\d{4})-(\d\d)-(\d\d) (\d\d):(\d\d):(\d\d)\.(\d{3})\]", line)
    if not m:
        return None
    y, mo, d, h, mi, s, ms = (int(x) for x in m.groups())
    return time.mktime((y, mo, d, h, mi, s, 0, 0, -1)) + ms * 1e-3


def connect_times(path):
    with open(path, errors="replace") as f:
        return [log_time(ln) for ln in f if "] connected to " in ln and log_time(ln)]


class Run:
    """One case's loop: its own broker, an observer, aemc-server and aemc-plant."""

    def __init__(self, name, bindir, out_root, users=None, acl=None, server_user=None,
                 plant_user=None, observer_user=None, plant_args=()):
        self.name = name
        self.bindir = bindir
        self.out = os.path.join(out_root, name)
        os.makedirs(self.out, exist_ok=True)
        for f in os.listdir(self.out):
            p = os.path.join(self.out, f)
            if os.path.isfile(p):
                os.remove(p)
        self.users = users or {}
        self.broker = loop.Broker(self.out, users=users, acl=acl)
        self.server_user = server_user
        self.plant_user = plant_user
        self.observer_user = observer_user
        self.plant_args = list(plant_args)
        self.lock = threading.Lock()
        self.counters = []  # (monotonic, payload dict)
        self.first_meas = None  # (monotonic, stamp_us)
        self.plant_t0 = None  # monotonic time of plant time 0
        self.server_log = os.path.join(self.out, "server.log")
        self.plant_log = os.path.join(self.out, "plant.log")
        self.summary_path = os.path.join(self.out, "plant.json")
        self.trace_path = os.path.join(self.out, "plant.csv")
        with open(os.path.join(CONFIG, "plant-cil.json")) as f:
            pc = json.load(f)
        self.clock_offset_us = pc["plant_clock_offset_us"]

    def _secret(self, user, password=None):
        path = os.path.join(self.out, f"{user}.secret")
        with open(path, "w") as f:
            f.write((password if password is not None else self.users[user]) + "\n")
        return path

    def write_configs(self, server_password=None, plant_password=None):
        with open(os.path.join(CONFIG, "server.json")) as f:
            sc = json.load(f)
        sc["counters_log_period_s"] = 1
        if self.server_user:
            sc["broker"]["username"] = self.server_user
            sc["broker"]["password_file"] = self._secret(self.server_user, server_password)
        self.server_config = os.path.join(self.out, "server.json")
        with open(self.server_config, "w") as f:
            json.dump(sc, f, indent=2)
        with open(os.path.join(CONFIG, "plant-cil.json")) as f:
            pc = json.load(f)
        pc["plant"]["mass"]["sensor_noise_power"] = SENSOR_NOISE_POWER
        if self.plant_user:
            pc["broker"]["username"] = self.plant_user
            pc["broker"]["password_file"] = self._secret(self.plant_user, plant_password)
        self.plant_config = os.path.join(self.out, "plant.config.json")
        with open(self.plant_config, "w") as f:
            json.dump(pc, f, indent=2)

    def _on_message(self, topic, payload, at):
        if topic.endswith("/counters"):
            try:
                c = json.loads(payload.decode())
            except ValueError:
                return
            with self.lock:
                self.counters.append((at, c))
        elif topic == f"{PREFIX}/plant/{PLANT_ID}/meas" and self.first_meas is None:
            try:
                m = json.loads(payload.decode())
                self.first_meas = (at, int(m["t_us"]))
            except (ValueError, KeyError, TypeError, UnicodeDecodeError):
                pass

    def server_cmd(self, extra=()):
        return [os.path.join(self.bindir, "aemc-server"), "--config", self.server_config,
                "--broker", self.broker.uri, "--client-id", f"chaos-{self.name}",
                "--log-level", "info"] + list(extra)

    def plant_cmd(self, duration=DURATION_S):
        return [os.path.join(self.bindir, "aemc-plant"), "--config", self.plant_config,
                "--broker", self.broker.uri, "--duration", str(duration), "--no-status",
                "--uplink-delay", str(DELAY_S), "--downlink-delay", str(DELAY_S),
                "--summary-json", self.summary_path, "--trace-csv", self.trace_path
                ] + self.plant_args

    def start(self):
        self.write_configs()
        self.broker.start()
        pw = self.users.get(self.observer_user) if self.observer_user else None
        self.obs = loop.Observer(self.broker.port, username=self.observer_user, password=pw,
                                 client_id=f"chaos-observer-{self.name}-{os.getpid()}",
                                 on_message=self._on_message)
        self.obs.publish_target(PLANT_ID, TARGET_M)
        self.server = loop.start(self.server_cmd(), self.server_log)
        time.sleep(0.5)
        self.spawned = time.monotonic()
        self.plant = loop.start(self.plant_cmd(), self.plant_log)
        # Plant time 0 from the first measurement: published at its stamp + the uplink delay.
        deadline = time.monotonic() + 10
        while self.first_meas is None and time.monotonic() < deadline:
            time.sleep(0.01)
        if self.first_meas is None:
            raise RuntimeError("no measurement from the plant within 10 s")
        at, stamp = self.first_meas
        self.plant_t0 = at - (stamp - self.clock_offset_us) * 1e-6 - DELAY_S
        return self

    def now(self):
        """Plant time [s] (pace 1)."""
        return time.monotonic() - self.plant_t0

    def wait_until(self, plant_s):
        while self.now() < plant_s:
            time.sleep(min(0.01, max(0.0, plant_s - self.now())))

    def latest_counters(self, before=None):
        with self.lock:
            cs = [c for at, c in self.counters if before is None or at <= before]
        return cs[-1] if cs else None

    def finish(self, check):
        try:
            rc = self.plant.wait(DURATION_S + 30)
        except subprocess.TimeoutExpired:
            self.plant.kill()
            rc = None
        check(rc == 0, f"aemc-plant exited 0 (got {rc})")
        time.sleep(0.3)
        n_before = len(self.counters)
        rc = loop.terminate(self.server)
        check(rc == 0, f"aemc-server exited 0 on SIGTERM (got {rc})")
        deadline = time.monotonic() + 3
        while len(self.counters) == n_before and time.monotonic() < deadline:
            time.sleep(0.02)  # the counters published at shutdown
        self.obs.stop()
        self.broker.stop()
        with open(self.summary_path) as f:
            self.ps = json.load(f)
        with open(self.trace_path) as f:
            # (t [s], position, applied seq or None, fallback, echo consistent: the command in
            # force was applied at or before this sample on the plant's clock)
            self.rows = [(int(r["t_us"]) * 1e-6, float(r["position"]),
                          int(r["applied_seq"]) if r["applied_seq"] else None,
                          r["fallback"] == "1",
                          bool(r["applied_t_us"]) and int(r["applied_t_us"]) <= int(r["clock_us"]))
                         for r in csv.DictReader(f)]
        with open(self.trace_path + ".publish.csv") as f:
            self.pubs = [(int(r["t_us"]) * 1e-6, r["result"]) for r in csv.DictReader(f)]

    def stop_all(self):
        for p in (getattr(self, "plant", None), getattr(self, "server", None)):
            if p is not None and p.poll() is None:
                loop.resume(p)
                p.kill()
                p.wait()
        if getattr(self, "obs", None):
            try:
                self.obs.stop()
            except Exception:  # noqa: BLE001 - best effort cleanup
                pass
        self.broker.stop()


# ---- figures --------------------------------------------------------------------------------

def err_max(rows, t0, t1):
    e = [abs(r[1] - TARGET_M) for r in rows if t0 <= r[0] < t1]
    return max(e) if e else None


def recovery(rows, fault_end):
    """Seconds from fault_end to the first sample with a command newer than any applied before
    fault_end in force (fallback off), applied at or before the sample on the plant's clock (after
    a backward clock step the buffer keeps the old clock's apply time, in the future of the new
    clock, and the server cannot use the echo); None if that never happens."""
    before = [r[2] for r in rows if r[0] < fault_end and r[2] is not None]
    last = max(before) if before else 0
    for t, _, s, fb, consistent in rows:
        if t >= fault_end and s is not None and s > last and not fb and consistent:
            return t - fault_end
    return None


def plant_counters(c):
    return (c or {}).get("plants", {}).get(PLANT_ID, {})


def server_counters(c):
    return (c or {}).get("server", {})


def accounting(run, check, received, max_unreceived=0, what="server received"):
    """Every sample published or dropped for a named reason; published = received + at most
    max_unreceived (a named loss window)."""
    ps = run.ps
    up = ps["uplink"]
    link = sum(v for k, v in up["dropped"].items() if k.startswith("loss_"))
    check(ps["samples"] == up["submitted"] and
          up["submitted"] == link + (up["delivered"] - up["duplicated"]) + up["pending_at_end"],
          f"plant: {ps['samples']} samples = {link} dropped by the injected link loss + "
          f"{up['delivered'] - up['duplicated']} delivered + {up['pending_at_end']} in flight")
    check(ps["published"] + sum(up["dropped"].get(k, 0) for k in
                                ("not_connected", "backpressure", "error")) == up["delivered"],
          f"plant: delivered {up['delivered']} = published {ps['published']} + refused by the "
          f"transport {({k: v for k, v in up['dropped'].items() if v and not k.startswith('loss_')})}")
    missing = ps["published"] - (received or 0)
    check(received is not None and 0 <= missing <= max_unreceived,
          f"{what} {received} = plant published {ps['published']} - {missing} "
          f"(allowed <= {max_unreceived})")
    return missing


def handled_check(check, pc):
    rejected = sum(v for k, v in pc.items() if k.startswith("rejected_"))
    handled = pc.get("processed", 0) + rejected + pc.get("duplicates", 0)
    check(handled == pc.get("received"),
          f"server: processed {pc.get('processed')} + rejected {rejected} + duplicates "
          f"{pc.get('duplicates', 0)} = received {pc.get('received')}")


def validity_check(check, ps):
    check(ps["applied_after_validity"] == 0,
          f"no command applied after its validity (applied_after_validity "
          f"{ps['applied_after_validity']})")


# ---- cases ----------------------------------------------------------------------------------

def case_broker_kill(run, check, fig):
    run.start()
    run.wait_until(FAULT_AT_S)
    run.broker.kill()
    fault = run.now()
    time.sleep(BROKER_DOWN_S)
    back_wall = time.time()
    run.broker.start()
    back = run.now()
    run.finish(check)
    fig.update(fault_s=fault, fault_end_s=back)
    for who, path in (("aemc-server", run.server_log), ("aemc-plant", run.plant_log)):
        later = [t - back_wall for t in connect_times(path) if t >= back_wall - 0.05]
        dt = min(later) if later else None
        fig[f"reconnect_{who.split('-')[1]}_s"] = dt
        check(dt is not None and dt <= RECONNECT_MAX_S,
              f"{who} reconnected {dt if dt is None else round(dt, 3)} s after the broker's "
              f"return (<= {RECONNECT_MAX_S} s)")
    common(run, check, fig, fault, back, excursion_factor=BROKER_KILL_EXCURSION_FACTOR,
           floor=0.0, recovery_max=BROKER_KILL_RECOVERY_MAX_S)
    nc = run.ps["uplink"]["dropped"].get("not_connected", 0)
    fig["dropped_not_connected"] = nc
    check(nc <= BROKER_KILL_MAX_NOT_CONNECTED,
          f"samples dropped as not_connected while the broker was down: {nc} "
          f"(<= {BROKER_KILL_MAX_NOT_CONNECTED}: the plant keeps them and sends them later)")
    pc = plant_counters(run.latest_counters())
    fig["unreceived"] = accounting(run, check, pc.get("received"), BROKER_KILL_MAX_UNRECEIVED)


def common(run, check, fig, fault, fault_end, excursion_factor, floor, recovery_max):
    steady = err_max(run.rows, STEADY_FROM_S, fault)
    exc = err_max(run.rows, fault, DURATION_S + 1)
    rec = recovery(run.rows, fault_end)
    bound = max(excursion_factor * (steady or 0), floor)
    fig.update(steady_max_m=steady, excursion_m=exc, recovery_s=rec,
               excursion_bound_m=bound, fallbacks=run.ps["fallback"]["count"],
               applied_after_validity=run.ps["applied_after_validity"],
               published=run.ps["published"])
    check(steady is not None and steady < 0.5, f"steady before the fault: max |p - r| "
          f"{steady if steady is None else round(steady, 4)} m < 0.5 m")
    check(exc is not None and exc <= bound,
          f"excursion {exc if exc is None else round(exc, 4)} m <= {bound:.4f} m "
          f"({excursion_factor} x steady max" + (f", floor {floor} m)" if floor else ")"))
    if recovery_max is not None:
        check(rec is not None and rec <= recovery_max,
              f"recovery {rec if rec is None else round(rec, 3)} s <= {recovery_max} s")
    else:
        check(rec is not None, f"control resumed ({rec if rec is None else round(rec, 3)} s "
                               "after the fault's end)")
    validity_check(check, run.ps)


def case_stall(stall, resume, seconds):
    """A process stopped (SIGSTOP) for `seconds`, then resumed: stall(run) and resume(run)."""
    def case(run, check, fig):
        run.start()
        run.wait_until(FAULT_AT_S)
        stall(run)
        fault = run.now()
        time.sleep(seconds)
        resume(run)
        end = run.now()
        run.finish(check)
        fig.update(fault_s=fault, fault_end_s=end)
        common(run, check, fig, fault, end, STALL_EXCURSION_FACTOR, STALL_EXCURSION_FLOOR_M,
               STALL_RECOVERY_MAX_S)
        pc = plant_counters(run.latest_counters())
        handled_check(check, pc)
        fig["unreceived"] = accounting(run, check, pc.get("received"))
    return case


case_broker_stall = case_stall(lambda run: run.broker.stall(), lambda run: run.broker.resume(),
                               BROKER_STALL_S)
case_daemon_stall = case_stall(lambda run: loop.stall(run.server),
                               lambda run: loop.resume(run.server), DAEMON_STALL_S)


def case_daemon_restart(run, check, fig):
    run.start()
    run.wait_until(FAULT_AT_S)
    run.server.kill()  # a crash: no orderly offline, no counters at shutdown
    run.server.wait()
    kill_mono = time.monotonic()
    fault = run.now()
    time.sleep(0.2)
    status = loop.retained_status(run.broker.port, f"{PREFIX}/server/{SERVER_ID}/status", 1.5)
    check(status is not None and status.get("state") == "offline",
          f"killed server: its last will left 'offline' retained (got {status})")
    time.sleep(max(0.0, kill_mono + DAEMON_DOWN_S - time.monotonic()))
    run.server = loop.start(run.server_cmd(), run.server_log)
    restart = run.now()
    run.finish(check)
    fig.update(fault_s=fault, fault_end_s=restart)
    first_fb = next((r[0] for r in run.rows if r[3] and r[0] > fault), None)
    limit = fault + DELAY_S + VALID_S + 2 * DELAY_S + 0.1
    fig["fallback_after_kill_s"] = None if first_fb is None else first_fb - fault
    check(first_fb is not None and first_fb <= limit,
          f"plant fell back {fmt(fig['fallback_after_kill_s'])} s after the kill (<= downlink delay "
          f"+ validity + the command's lead + 0.1 s = {limit - fault:.2f} s)")
    common(run, check, fig, fault, restart, DAEMON_RESTART_EXCURSION_FACTOR,
           UNAFFECTED_EXCURSION_FLOOR_M, DAEMON_RESTART_RECOVERY_MAX_S)
    # Accounting across the crash: the first process's last counters (published every 1 s)
    # and the second's; what the plant published between those last counters and the second
    # process's subscription is the named loss (no subscriber; QoS 0 without a session).
    first = plant_counters(run.latest_counters(before=kill_mono))
    second = plant_counters(run.latest_counters())
    last_first = max((at for at, _ in run.counters if at <= kill_mono), default=kill_mono)
    up_s = [t for t in connect_times(run.server_log)]
    reconnect_pt = (max(up_s) - time.time() + time.monotonic() - run.plant_t0) if up_s else \
        DURATION_S
    window = (last_first - run.plant_t0, reconnect_pt + 0.05)
    lost = sum(1 for t, r in run.pubs if r == "ok" and window[0] <= t <= window[1])
    fig["loss_window_s"] = [round(window[0], 3), round(window[1], 3)]
    received = first.get("received", 0) + second.get("received", 0)
    fig["unreceived"] = accounting(run, check, received, lost,
                                   "server received (both processes)")


def case_clock(step_s):
    def case(run, check, fig):
        run.plant_args += ["--clock-step", f"{FAULT_AT_S}:{step_s}"]
        run.start()
        run.finish(check)
        fig.update(fault_s=FAULT_AT_S, fault_end_s=FAULT_AT_S, step_s=step_s)
        factor = CLOCK_EXCURSION_FACTOR if step_s > 0 else CLOCK_BACKWARD_EXCURSION_FACTOR
        common(run, check, fig, FAULT_AT_S, FAULT_AT_S, factor, CLOCK_EXCURSION_FLOOR_M,
               CLOCK_RECOVERY_MAX_S)
        pc = plant_counters(run.latest_counters())
        fig["server_clock_steps"] = pc.get("clock_steps")
        fig["rejected"] = {k: v for k, v in pc.items() if k.startswith("rejected_") and v}
        fig["resyncs"] = pc.get("resyncs")
        # Echoes the server could not use (a command's apply time after the sample's stamp):
        # the estimator runs without them, which is what a backward step costs today.
        fig["echo_refused"] = sum(v for k, v in pc.items() if k.startswith("echo_refused_"))
        handled_check(check, pc)
        fig["unreceived"] = accounting(run, check, pc.get("received"))
    return case


def burst_publish(port, topics_payloads, username=None, password=None, qos=0):
    """Publishes (topic, payload) pairs from one client, bounded to 60 s; returns how many were
    handed to the broker (QoS 0) or acknowledged (QoS 1)."""
    c = mqtt.Client(client_id=f"chaos-pub-{os.getpid()}-{time.monotonic_ns()}",
                    protocol=mqtt.MQTTv5)
    if username:
        c.username_pw_set(username, password)
    c.max_queued_messages_set(0)
    c.max_inflight_messages_set(1000)
    c.connect("127.0.0.1", port)
    c.loop_start()
    deadline = time.monotonic() + 60
    infos = []
    for topic, payload in topics_payloads:
        infos.append(c.publish(topic, payload, qos=qos))
        if time.monotonic() > deadline:
            break
    for i in infos:
        i.wait_for_publish(max(0.1, deadline - time.monotonic()))
    ok = sum(1 for i in infos if i.is_published())
    c.loop_stop()
    c.disconnect()
    return ok


def case_flood_unknown(run, check, fig):
    run.start()
    run.wait_until(FAULT_AT_S)
    before = server_counters(run.latest_counters()).get("unknown_plant", 0)
    fault = run.now()
    meas = json.dumps({"v": 1, "seq": 1, "t_us": 1, "y": [0.0]})
    sent = burst_publish(run.broker.port, ((f"{PREFIX}/plant/ghost{i}/meas", meas)
                                           for i in range(FLOOD_N)))
    end = run.now()
    run.finish(check)
    fig.update(fault_s=fault, fault_end_s=end, flood_sent=sent, flood_s=end - fault)
    check(sent == FLOOD_N, f"flood: {sent} of {FLOOD_N} messages handed to the broker in "
                           f"{end - fault:.2f} s")
    common(run, check, fig, fault, end, UNAFFECTED_EXCURSION_FACTOR,
           UNAFFECTED_EXCURSION_FLOOR_M, None)
    check(run.ps["fallback"]["count"] == 0, f"no fallback during the flood "
                                            f"({run.ps['fallback']['count']})")
    final = run.latest_counters()
    unknown = server_counters(final).get("unknown_plant", 0) - before
    fig["unknown_plant"] = unknown
    fig["flood_seen_by_server"] = ("counted as unknown_plant" if unknown == FLOOD_N else
                                   "not received (per-plant subscriptions)" if unknown == 0 else
                                   f"partly: {unknown}")
    check(unknown in (FLOOD_N, 0),
          f"server unknown_plant +{unknown}: all {FLOOD_N} counted, or none received")
    pc = plant_counters(final)
    handled_check(check, pc)
    fig["unreceived"] = accounting(run, check, pc.get("received"))


def case_bad_payloads(run, check, fig):
    run.start()
    run.wait_until(FAULT_AT_S)
    fault = run.now()
    meas, target = f"{PREFIX}/plant/{PLANT_ID}/meas", f"{PREFIX}/plant/{PLANT_ID}/target"
    big = b'{"v":1,"seq":1,"t_us":1,"y":[0.0],"pad":"' + b"x" * 60000 + b'"}'
    kinds = {"too_large": big, "malformed_json": b'{"v":1,"seq":', "not_object": b"[1,2,3]",
             "wrong_version": b'{"v":99,"seq":5,"t_us":5,"y":[0.0]}'}
    msgs = [(meas, p) for p in kinds.values() for _ in range(BAD_N)]
    msgs += [(target, p) for p in (big, b'{"v":1,"r":') for _ in range(BAD_N)]
    sent = burst_publish(run.broker.port, msgs, qos=1)
    end = run.now()
    run.finish(check)
    fig.update(fault_s=fault, fault_end_s=end, bad_sent=sent)
    check(sent == len(msgs), f"{sent} of {len(msgs)} bad payloads acknowledged by the broker")
    common(run, check, fig, fault, end, UNAFFECTED_EXCURSION_FACTOR,
           UNAFFECTED_EXCURSION_FLOOR_M, None)
    check(run.ps["fallback"]["count"] == 0, f"no fallback ({run.ps['fallback']['count']})")
    pc = plant_counters(run.latest_counters())
    fig["rejected"] = {k: v for k, v in pc.items() if k.startswith("rejected_") and v}
    fig["targets_rejected"] = pc.get("targets_rejected")
    for reason in kinds:
        got = pc.get(f"rejected_{reason}", 0)
        check(got == BAD_N, f"server rejected_{reason} = {got} (sent {BAD_N})")
    check(pc.get("targets_rejected") == 2 * BAD_N,
          f"server targets_rejected = {pc.get('targets_rejected')} (sent {2 * BAD_N}: oversized "
          f"and malformed)")
    handled_check(check, pc)
    fig["unreceived"] = accounting(run, check, (pc.get("received") or 0) - len(kinds) * BAD_N,
                                   0, "server received - injected")


USERS = {"aemc-server": "srv-pw", "cil1": "cil1-pw", "cil2": "cil2-pw", "observer": "obs-pw"}
ACL = f"""# chaos acl: each plant user may publish only its own meas and status, read its cmd
# and target; the server and the observer everything under the prefix.
user aemc-server
topic readwrite {PREFIX}/#
user observer
topic readwrite {PREFIX}/#
""" + "".join(f"""user {p}
topic write {PREFIX}/plant/{p}/meas
topic write {PREFIX}/plant/{p}/status
topic read {PREFIX}/plant/{p}/cmd
topic read {PREFIX}/plant/{p}/target
""" for p in ("cil1", "cil2"))


def run_refused(cmd, log_path):
    t0 = time.monotonic()
    p = loop.start(cmd, log_path)
    try:
        rc = p.wait(REFUSED_EXIT_MAX_S)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        rc = None
    with open(log_path, errors="replace") as f:
        text = f.read()
    return rc, time.monotonic() - t0, text


def case_wrong_credentials(run, check, fig):
    run.write_configs()
    run.broker.start()
    try:
        for label, user, pw, codes in (("wrong password", "aemc-server", "nope", ("134", "135")),
                                       ("no credentials", None, None, ("135", "134"))):
            run.server_user = user
            run.write_configs(server_password=pw)
            log = os.path.join(run.out, f"server-{label.replace(' ', '-')}.log")
            rc, dt, text = run_refused(run.server_cmd(["--require-broker"]), log)
            m = re.search(r"reason code (\d+) \(([^)]*)\)", text)
            fig[f"server_{label.replace(' ', '_')}"] = {"rc": rc, "s": round(dt, 2),
                                                        "reason": m.group(0) if m else None}
            check(rc not in (None, 0) and m is not None and m.group(1) in codes and
                  "refused" in text,
                  f"aemc-server, {label}, --require-broker: exit {rc} after {dt:.1f} s, "
                  f"'{m.group(0) if m else 'no reason code in the log'}'")
        run.server_user = None
        run.plant_user = "cil1"
        run.write_configs(plant_password="nope")
        log = os.path.join(run.out, "plant-wrong-password.log")
        cmd = run.plant_cmd(duration=1.0)
        rc, dt, text = run_refused(cmd, log)
        m = re.search(r"reason code (\d+) \(([^)]*)\)", text)
        fig["plant_wrong_password"] = {"rc": rc, "s": round(dt, 2),
                                       "reason": m.group(0) if m else None}
        check(rc == 4 and "refused" in text and "credentials" in text,
              f"aemc-plant, wrong password: exit {rc} (4) after {dt:.1f} s, says the broker "
              f"refused the credentials ('{m.group(0) if m else 'no reason code'}')")
    finally:
        run.broker.stop()


def case_acl(run, check, fig):
    run.start()
    run.wait_until(FAULT_AT_S)
    fault = run.now()
    before = server_counters(run.latest_counters()).get("unknown_plant", 0)
    forged = json.dumps({"v": 1, "seq": 10 ** 9, "t_us": 10 ** 15, "y": [123.0]})
    own = burst_publish(run.broker.port, [(f"{PREFIX}/plant/cil2/meas", forged)] * 50,
                        username="cil2", password=USERS["cil2"])
    burst_publish(run.broker.port, [(f"{PREFIX}/plant/cil1/meas", forged)] * 200,
                  username="cil2", password=USERS["cil2"])
    end = run.now()
    run.finish(check)
    fig.update(fault_s=fault, fault_end_s=end)
    common(run, check, fig, fault, end, UNAFFECTED_EXCURSION_FACTOR,
           UNAFFECTED_EXCURSION_FLOOR_M, None)
    final = run.latest_counters()
    unknown = server_counters(final).get("unknown_plant", 0) - before
    fig["intruder_own_topic_unknown_plant"] = unknown
    check(own == 50 and unknown in (50, 0),
          f"user cil2 on its own meas topic: {own} published, server unknown_plant +{unknown} "
          "(50 if the server subscribes to every plant, 0 with per-plant subscriptions)")
    pc = plant_counters(final)
    handled_check(check, pc)
    fig["unreceived"] = accounting(run, check, pc.get("received"), 0,
                                   "server received for cil1 (200 forged by user cil2 refused "
                                   "by the ACL)")


CASES = {
    "broker_kill": case_broker_kill,
    "broker_stall": case_broker_stall,
    "daemon_stall": case_daemon_stall,
    "daemon_restart": case_daemon_restart,
    "flood_unknown": case_flood_unknown,
    "bad_payloads": case_bad_payloads,
    "wrong_credentials": case_wrong_credentials,
    "acl": case_acl,
}
CASES.update({name: case_clock(step) for name, step in CLOCK_STEPS.items()})


def run_case(name, bindir, out_root):
    buf = io.StringIO()

    def log(s):
        buf.write(s + "\n")

    check = Check(log)
    fig = {}
    kw = {}
    if name == "acl":
        kw = dict(users=USERS, acl=ACL, server_user="aemc-server", plant_user="cil1",
                  observer_user="observer")
    elif name == "wrong_credentials":
        kw = dict(users=USERS)
    run = Run(name, bindir, out_root, **kw)
    t0 = time.monotonic()
    try:
        CASES[name](run, check, fig)
    except Exception as e:  # noqa: BLE001 - a case that cannot run is a failed case
        check(False, f"case raised {type(e).__name__}: {e}")
        log(traceback.format_exc())
    finally:
        run.stop_all()
    fig["wall_s"] = round(time.monotonic() - t0, 1)
    result = {"case": name, "passed": not check.failures, "failures": check.failures,
              "figures": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in
                          fig.items()}, "out": run.out}
    with open(os.path.join(run.out, "result.json"), "w") as f:
        json.dump(result, f, indent=2)
    return result, buf.getvalue()


def fmt(v, unit=""):
    return "-" if v is None else (f"{v:.3f}{unit}" if isinstance(v, float) else f"{v}{unit}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin-dir", default=os.path.join(ROOT, "build/bin"))
    ap.add_argument("--case", action="append", choices=sorted(CASES), default=[])
    ap.add_argument("--group", action="append", choices=sorted(GROUPS), default=[])
    ap.add_argument("--all", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--serial", action="store_true", help="one case at a time")
    a = ap.parse_args()
    names = list(a.case)
    for g in (GROUPS if a.all else a.group):
        names += [n for n in GROUPS[g] if n not in names]
    if not names:
        ap.error("give --case, --group or --all")
    out = a.out or os.path.join("/tmp", f"aemc-chaos-{os.getpid()}")
    os.makedirs(out, exist_ok=True)
    print(f"chaos: {', '.join(names)}; logs, traces and results in {out}", flush=True)
    t0 = time.monotonic()
    results = []
    workers = 1 if a.serial else len(names)
    with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as ex:
        futs = [ex.submit(run_case, n, a.bin_dir, out) for n in names]
        for fut in futs:
            r, text = fut.result()
            results.append(r)
            f = r["figures"]
            print(f"chaos {r['case']}: {'PASSED' if r['passed'] else 'FAILED'}  "
                  f"recovery {fmt(f.get('recovery_s'), ' s')}  excursion "
                  f"{fmt(f.get('excursion_m'), ' m')}  steady max {fmt(f.get('steady_max_m'), ' m')}"
                  f"  published {fmt(f.get('published'))}  unreceived {fmt(f.get('unreceived'))}"
                  f"  fallbacks {fmt(f.get('fallbacks'))}  wall {f['wall_s']} s")
            print(text, end="", flush=True)
    summary = {"cases": results, "wall_s": round(time.monotonic() - t0, 1),
               "passed": all(r["passed"] for r in results)}
    path = os.path.join(out, "chaos-summary.json")
    with open(path, "w") as f:
        json.dump(summary, f, indent=2)
    failed = [r["case"] for r in results if not r["passed"]]
    print(f"chaos: {len(results) - len(failed)} of {len(results)} passed in "
          f"{summary['wall_s']} s{'; FAILED: ' + ', '.join(failed) if failed else ''}; {path}")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
