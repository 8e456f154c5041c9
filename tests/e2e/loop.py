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
    """A mosquitto on a free 127.0.0.1 port, no persistence, anonymous (loopback only)."""

    def __init__(self, workdir, port=None):
        self.port = port or free_port()
        self.workdir = workdir
        self.proc = None

    def start(self):
        conf = os.path.join(self.workdir, "mosquitto.conf")
        with open(conf, "w") as f:
            # As config/mosquitto.conf: no Nagle delay on the broker's sockets.
            f.write(f"listener {self.port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
                    "set_tcp_nodelay true\n")
        exe = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
        self.log = open(os.path.join(self.workdir, "mosquitto.log"), "a")
        self.proc = subprocess.Popen([exe, "-c", conf], stdout=self.log, stderr=subprocess.STDOUT)
        if not wait_port(self.port):
            raise RuntimeError(f"mosquitto did not start on port {self.port}")
        return self

    def stop(self):
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.proc = None

    @property
    def uri(self):
        return f"tcp://127.0.0.1:{self.port}"


class Observer:
    """Subscribes to everything under the prefix; keeps the last state and status payloads and
    a time series of the plant's state (estimate, T_i) for plots."""

    def __init__(self, port, prefix="aemc/v1", host="127.0.0.1"):
        self.prefix = prefix
        self.lock = threading.Lock()
        self.last = {}
        self.states = []
        self.client = mqtt.Client(client_id=f"aemc-observer-{os.getpid()}",
                                  protocol=mqtt.MQTTv5)
        self.client.on_message = self._on_message
        self.client.on_connect = lambda c, u, f, rc, p=None: c.subscribe(prefix + "/#", qos=1)
        self.client.connect(host, port)
        self.client.loop_start()

    def _on_message(self, client, userdata, msg):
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


def start(cmd, log_path, env=None):
    log = open(log_path, "a")
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)


def terminate(proc, timeout_s=10):
    """SIGTERM and wait; returns the exit code (None if it had to be killed)."""
    if proc.poll() is not None:
        return proc.returncode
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
