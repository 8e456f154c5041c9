"""Runs a real closed loop on loopback: mosquitto, aemc-server and aemc-plant as separate
processes, an operator that publishes the target, and an observer that records the server's
state and status topics. Shared by the e2e test (tests/e2e/e2e.py) and the demo
(scripts/demo). Debian's /usr/bin/python3 with python3-paho-mqtt.
"""
import json
import os
import shutil
import signal
import socket
import subprocess
import threading
import time

import paho.mqtt.client as mqtt


class Check:
    """A list of named checks: prints ok/FAIL per check and keeps the failures."""

    def __init__(self):
        self.failures = []

    def __call__(self, ok, what):
        print(("  ok    " if ok else "  FAIL  ") + what)
        if not ok:
            self.failures.append(what)

    def exit_code(self, out):
        """Prints the verdict (with where the logs are on failure); 0 if every check passed."""
        if self.failures:
            print(f"FAILED ({len(self.failures)}); logs in {out}")
            return 1
        print("PASSED")
        return 0


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port, timeout_s=10.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


class Broker:
    """A mosquitto on a free 127.0.0.1 port, no persistence, anonymous (loopback only).

    With users ({name: password}) it refuses anonymous clients and checks a password file
    (made with mosquitto_passwd -b); with acl (the text of a mosquitto ACL file) it also
    enforces that; anonymous=True still lets clients without a user name in (the ACL's lines
    before its first `user` line are theirs). websockets=True adds an MQTT-over-WebSockets
    listener on a second free loopback port (ws_port, ws_uri: the dashboard's); mosquitto
    2.0.11 refuses to start with only a websockets listener, so the TCP one always stays. The
    ports stay the same across kill() and start(), so clients reconnect to the same URI;
    stall() and resume() SIGSTOP and SIGCONT it (a broker that hangs)."""

    def __init__(self, workdir, port=None, users=None, acl=None, websockets=False,
                 anonymous=False):
        self.port = port or free_port()
        self.ws_port = None
        if websockets:
            self.ws_port = free_port()
            while self.ws_port == self.port:
                self.ws_port = free_port()
        self.workdir = workdir
        self.users = users
        self.acl = acl
        self.anonymous = anonymous
        self.proc = None

    def _write_auth(self):
        lines = []
        if self.users:
            # mosquitto drops privileges and must read these: the directory 0755, files 0644.
            auth = os.path.join(self.workdir, "broker-auth")
            os.makedirs(auth, exist_ok=True)
            os.chmod(auth, 0o755)
            pw = os.path.join(auth, "passwd")
            if os.path.exists(pw):
                os.remove(pw)
            exe = shutil.which("mosquitto_passwd") or "/usr/bin/mosquitto_passwd"
            for i, (user, password) in enumerate(sorted(self.users.items())):
                flags = ["-b"] if i else ["-c", "-b"]
                subprocess.run([exe] + flags + [pw, user, password], check=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            os.chmod(pw, 0o644)
            lines += [f"allow_anonymous {'true' if self.anonymous else 'false'}",
                      f"password_file {pw}"]
            if self.acl is not None:
                acl = os.path.join(auth, "acl")
                with open(acl, "w") as f:
                    f.write(self.acl)
                os.chmod(acl, 0o644)
                lines.append(f"acl_file {acl}")
        else:
            lines.append("allow_anonymous true")
        return "\n".join(lines) + "\n"

    def start(self):
        conf = os.path.join(self.workdir, "mosquitto.conf")
        with open(conf, "w") as f:
            # As config/mosquitto.conf: no Nagle delay on the broker's sockets.
            f.write(f"listener {self.port} 127.0.0.1\n")
            if self.ws_port:
                # socket_domain ipv4: else mosquitto 2.0.11's websockets listener ignores the
                # address and binds every interface (config/mosquitto.conf).
                f.write(f"listener {self.ws_port} 127.0.0.1\nprotocol websockets\n"
                        "socket_domain ipv4\n")
            f.write(self._write_auth() + "persistence false\nset_tcp_nodelay true\n")
        exe = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        self.log = open(os.path.join(self.workdir, "mosquitto.log"), "a")
        # Its own session: a Ctrl-C at the terminal (the demo) reaches only the script, which
        # stops the clients before the broker.
        self.proc = subprocess.Popen([exe, "-c", conf], stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        for port in (self.port, self.ws_port):
            if port and not wait_port(port):
                raise RuntimeError(f"mosquitto did not start on port {port} "
                                   f"(see {self.workdir}/mosquitto.log)")
        return self

    def kill(self):
        """kill -9: no orderly disconnect, the clients find out from their sockets."""
        if self.proc and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        self.proc = None

    def stall(self):
        self.proc.send_signal(signal.SIGSTOP)

    def resume(self):
        self.proc.send_signal(signal.SIGCONT)

    def stop(self):
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)  # a stalled broker cannot act on SIGTERM
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.proc = None

    @property
    def uri(self):
        return f"tcp://127.0.0.1:{self.port}"

    @property
    def ws_uri(self):
        return f"ws://127.0.0.1:{self.ws_port}" if self.ws_port else None


class Observer:
    """Subscribes to everything under the prefix; keeps the last state and status payloads and
    a time series of the plant's state (estimate, T_i) for plots."""

    def __init__(self, port, prefix="aemc/v1", host="127.0.0.1", username=None, password=None,
                 client_id=None, on_message=None):
        self.prefix = prefix
        self.lock = threading.Lock()
        self.last = {}
        self.states = []
        self.hook = on_message  # called as hook(topic, payload bytes, monotonic time)
        self.client = mqtt.Client(client_id=client_id or f"aemc-observer-{os.getpid()}",
                                  protocol=mqtt.MQTTv5)
        if username:
            self.client.username_pw_set(username, password)
        self.client.reconnect_delay_set(min_delay=1, max_delay=1)
        self.client.on_message = self._on_message
        self.client.on_connect = lambda c, u, f, rc, p=None: c.subscribe(prefix + "/#", qos=1)
        self.client.connect(host, port)
        self.client.loop_start()

    def _on_message(self, client, userdata, msg):
        if self.hook:
            self.hook(msg.topic, msg.payload, time.monotonic())
        try:
            payload = json.loads(msg.payload.decode()) if msg.payload else None
        except ValueError:
            payload = None
        with self.lock:
            self.last[msg.topic] = payload
            if msg.topic.endswith("/state") and payload is not None:
                self.states.append((time.monotonic(), payload))

    def get(self, topic):
        with self.lock:
            return self.last.get(topic)

    def publish(self, topic, payload, qos=0):
        self.client.publish(topic, payload, qos=qos).wait_for_publish(5)

    def publish_target(self, plant_id, r):
        info = self.client.publish(f"{self.prefix}/plant/{plant_id}/target",
                                   json.dumps({"v": 1, "r": float(r)}), qos=1, retain=True)
        info.wait_for_publish(5)

    def clear_target(self, plant_id):
        self.client.publish(f"{self.prefix}/plant/{plant_id}/target", b"", qos=1,
                            retain=True).wait_for_publish(5)

    def stop(self):
        self.client.loop_stop()
        self.client.disconnect()


def check_channel_accounting(check, counters, published, injected=()):
    """Every measurement of every channel accounted for at the server (state counters): for
    channel i, ch<i>_received = published[i] + the payloads in `injected` ((payload, counter)
    pairs, counted for ch i when the counter is ch<i>_*), and ch<i>_received = ch<i>_processed
    + the ch<i>_rejected_* (late replays are among the processed)."""
    for i, pub in enumerate(published):
        received = counters.get(f"ch{i}_received")
        extra = sum(1 for p, name in injected if p.get("ch", 0) == i and name.startswith(f"ch{i}_"))
        check(received == pub + extra,
              f"ch{i}: server received {received} = plant published {pub} + {extra} injected")
        rejected = sum(v for k, v in counters.items() if k.startswith(f"ch{i}_rejected_"))
        processed = counters.get(f"ch{i}_processed", 0)
        late = counters.get(f"ch{i}_late_replayed", 0)
        check(received == processed + rejected,
              f"ch{i}: received {received} = processed {processed} (late replayed {late}) + "
              f"rejected {rejected}")
        check(late <= processed, f"ch{i}: late replayed {late} <= processed {processed}")


def check_plant_channels(check, channels):
    """aemc-plant's own accounting (summary `channels`): each sensor's samples (plus its uplink's
    second copies) = published + dropped by its link + in flight + kept offline at the end."""
    for i, ch in enumerate(channels):
        up = ch["uplink"]
        check(ch["samples"] + up["duplicated"] == ch["published"] + up["dropped_total"] +
              up["pending_at_end"] + up["offline_at_end"],
              f"ch{i}: {ch['samples']} sampled = {ch['published']} published + "
              f"{up['dropped_total']} dropped by its link + {up['pending_at_end']} in flight")


def sim_summary(bindir, config, out, seed, args=()):
    """aemc-sim on `config` with `seed` and extra flags; its summary (also kept in out/)."""
    path = os.path.join(out, f"sim_{seed}.json")
    subprocess.run([os.path.join(bindir, "aemc-sim"), "--config", config, "--seed", str(seed),
                    "--quiet", "--summary-json", path] + list(args),
                   check=True, stdout=subprocess.DEVNULL)
    with open(path) as f:
        return json.load(f)


def start(cmd, log_path, env=None):
    log = open(log_path, "a")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)


def serve_static(directory, log_path):
    """The dashboard's static files: Debian's python http.server on a free loopback port.
    Returns (process, port); stop it with terminate()."""
    port = free_port()
    proc = start(["/usr/bin/python3", "-m", "http.server", "--bind", "127.0.0.1",
                  "--directory", directory, str(port)], log_path)
    if not wait_port(port):
        terminate(proc)
        raise RuntimeError(f"http.server did not start on port {port} (see {log_path})")
    return proc, port


def stall(proc):
    """SIGSTOP: the process hangs (its sockets stay open, nothing is read or written)."""
    proc.send_signal(signal.SIGSTOP)


def resume(proc):
    proc.send_signal(signal.SIGCONT)


def terminate(proc, timeout_s=10):
    """SIGTERM and wait; returns the exit code (None if it had to be killed)."""
    if proc.poll() is not None:
        return proc.returncode
    proc.send_signal(signal.SIGCONT)  # harmless unless stalled; a stopped process ignores TERM
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return None


def retained_status(port, topic, timeout_s=3.0):
    """Reads a retained message with a fresh client (what a newcomer would see)."""
    got = {}
    ev = threading.Event()
    c = mqtt.Client(client_id=f"aemc-probe-{os.getpid()}-{time.monotonic_ns()}",
                    protocol=mqtt.MQTTv5)

    def on_message(client, userdata, msg):
        if msg.topic == topic:
            got["payload"] = json.loads(msg.payload.decode()) if msg.payload else None
            ev.set()

    c.on_message = on_message
    c.on_connect = lambda cl, u, f, rc, p=None: cl.subscribe(topic, qos=1)
    c.connect("127.0.0.1", port)
    c.loop_start()
    ev.wait(timeout_s)
    c.loop_stop()
    c.disconnect()
    return got.get("payload")
