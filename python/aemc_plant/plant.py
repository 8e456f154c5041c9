"""The MQTT binding: a plant on protocol v1 around the user's read_sensors() and
write_actuators(u) callbacks, paced in real time.

Threads: paho's network thread only queues the command payloads it receives (with their
arrival time on the plant clock) and tracks the connection; everything else (decoding, the
command buffer, the user's callbacks, publishing) runs on the thread that calls run(), which
sleeps until the next event: a sample deadline, a change of the value in force (a command's
apply time, a horizon step, an expiry) or a queued message.
"""
import heapq
import itertools
import logging
import threading
import time
from collections import deque
from urllib.parse import urlparse

import paho.mqtt.client as mqtt

from . import codec
from .station import PlantClock, Pacer, Station, StationConfig

__version__ = "0.1.0"
VERSION = "aemc_plant-py/" + __version__
log = logging.getLogger("aemc_plant")

# paho-mqtt 2.x requires the callback API version as the Client's first argument; 1.x has no
# CallbackAPIVersion. With VERSION2 the callbacks below get the same arguments as 1.x's MQTT 5
# callbacks, except on_disconnect (2.x adds disconnect flags before the reason code).
_PAHO2 = hasattr(mqtt, "CallbackAPIVersion")


def _new_client(client_id):
    if _PAHO2:
        return mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id,
                           protocol=mqtt.MQTTv5)
    return mqtt.Client(client_id=client_id, protocol=mqtt.MQTTv5)


def _rc_value(rc):
    """An MQTT 5 reason code (1.6's ReasonCodes, 2.x's ReasonCode) or an int, as an int."""
    return int(getattr(rc, "value", rc))


def parse_broker(uri):
    """tcp://host:port (the C++ side's broker.uri) -> (host, port); ValueError naming it."""
    u = urlparse(uri)
    if u.scheme not in ("tcp", "mqtt") or not u.hostname:
        raise ValueError("broker: %r must be tcp://host[:port]" % (uri,))
    try:
        port = u.port or 1883
    except ValueError:
        raise ValueError("broker: %r has an invalid port" % (uri,)) from None
    return u.hostname, port


class PlantConfig:
    """What a plant needs besides its callbacks. Times in microseconds unless named _s.

    uplink_delay_s / downlink_delay_s delay each measurement before it is published and each
    command payload before it reaches the buffer: a simulation of a slow network (Table II's
    0.415 s) for examples and tests, 0 on a real plant."""

    def __init__(self, plant_id="cil1", prefix="aemc/v1", broker="tcp://127.0.0.1:1883",
                 period_us=40000, station=None, clock_offset_us=0, keepalive_s=10,
                 reconnect_min_s=0.05, reconnect_max_s=0.2, offline_buffer=256,
                 offline_flush_wait_s=0.5, uplink_delay_s=0.0, downlink_delay_s=0.0,
                 client_id=None):
        self.plant_id = plant_id
        self.prefix = prefix
        self.broker = broker
        self.period_us = period_us
        self.station = station or StationConfig()
        self.clock_offset_us = clock_offset_us
        self.keepalive_s = keepalive_s
        self.reconnect_min_s = reconnect_min_s
        self.reconnect_max_s = reconnect_max_s
        self.offline_buffer = offline_buffer
        self.offline_flush_wait_s = offline_flush_wait_s
        self.uplink_delay_s = uplink_delay_s
        self.downlink_delay_s = downlink_delay_s
        self.client_id = client_id or "aemc-plant-py-%s" % plant_id

    def validate(self):
        import re
        if not isinstance(self.plant_id, str) or not re.fullmatch(r"[A-Za-z0-9_-]{1,64}",
                                                                  self.plant_id):
            raise ValueError("plant_id: %r must match [A-Za-z0-9_-]{1,64}" % (self.plant_id,))
        if not isinstance(self.prefix, str) or not re.fullmatch(
                r"[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*", self.prefix):
            raise ValueError("prefix: %r must be levels of [A-Za-z0-9_.-] separated by /" %
                             (self.prefix,))
        parse_broker(self.broker)
        for name, lo, hi in (("keepalive_s", 1, 3600), ("reconnect_min_s", 0.001, 60),
                             ("reconnect_max_s", 0.001, 600), ("offline_flush_wait_s", 0, 60),
                             ("uplink_delay_s", 0, 60), ("downlink_delay_s", 0, 60)):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not lo <= v <= hi:
                raise ValueError("%s: %r must be a number in [%g, %g]" % (name, v, lo, hi))
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s: %r must be >= reconnect_min_s = %r" %
                             (self.reconnect_max_s, self.reconnect_min_s))
        if not isinstance(self.offline_buffer, int) or not 0 <= self.offline_buffer <= 1000000:
            raise ValueError("offline_buffer: %r must be an integer in [0, 1000000]" %
                             (self.offline_buffer,))
        Pacer(self.period_us, clock=PlantClock(self.clock_offset_us))  # checks both
        self.station.validate()


class Plant:
    """Protocol v1 plant. read_sensors() -> list of ny floats, called at each sample deadline;
    write_actuators(u), called with the value in force (list of nu floats) whenever it changes
    (and once with the safe command at start). Both run on run()'s thread."""

    def __init__(self, config, read_sensors, write_actuators):
        config.validate()
        self.config = config
        self.read_sensors = read_sensors
        self.write_actuators = write_actuators
        self.clock = PlantClock(config.clock_offset_us)
        self.station = Station(config.station)
        base = "%s/plant/%s/" % (config.prefix, config.plant_id)
        self.meas_topic, self.cmd_topic, self.status_topic = (base + "meas", base + "cmd",
                                                              base + "status")
        self.counters = dict.fromkeys(
            ("published", "not_connected", "publish_failed", "connects", "connection_losses",
             "cmd_received", "offline_flushed"), 0)
        self._lock = threading.Condition()
        self._inbox = []  # heap of (due plant us, n, payload)
        self._outbox = []  # heap of (due plant us, n, payload): the simulated uplink delay
        self._offline = deque()
        self._n = itertools.count()
        self._connected = False
        self._connected_at = None  # plant us of the latest connect, until the flush
        self._cmd_since_connect = False
        self._stop = threading.Event()
        self._closing = False
        self._last_written = None
        self.on_measurement = None  # optional hook(meas) for logging, on run()'s thread

        host, port = parse_broker(config.broker)
        c = _new_client(config.client_id)
        c.will_set(self.status_topic, codec.encode_status(False, VERSION), qos=1, retain=True)
        c.reconnect_delay_set(min_delay=config.reconnect_min_s, max_delay=config.reconnect_max_s)
        c.on_connect = self._on_connect
        c.on_disconnect = self._on_disconnect
        c.on_message = self._on_message
        self._client = c
        self._host, self._port = host, port

    # -- paho's thread ----------------------------------------------------------------------------
    def _on_connect(self, client, userdata, flags, rc, properties=None):
        if _rc_value(rc) != 0:
            log.warning("connect to %s refused: %s", self.config.broker, rc)
            return
        client.subscribe(self.cmd_topic, qos=0)
        client.publish(self.status_topic, codec.encode_status(True, VERSION), qos=1, retain=True)
        with self._lock:
            self._connected = True
            self._connected_at = self.clock.now_us()
            self._cmd_since_connect = False
            self.counters["connects"] += 1
            self._lock.notify()
        log.info("connected to %s; status online", self.config.broker)

    def _on_disconnect(self, client, userdata, *args):
        with self._lock:
            if self._connected and not self._closing:
                self.counters["connection_losses"] += 1
            self._connected = False

    def _on_message(self, client, userdata, msg):
        if msg.topic != self.cmd_topic:
            return
        arrival = self.clock.now_us()
        due = arrival + int(self.config.downlink_delay_s * 1e6)
        with self._lock:
            self.counters["cmd_received"] += 1
            self._cmd_since_connect = True
            heapq.heappush(self._inbox, (due, next(self._n), bytes(msg.payload)))
            self._lock.notify()

    # -- run()'s thread ---------------------------------------------------------------------------
    def _write(self, u):
        if u != self._last_written:
            self._last_written = list(u)
            self.write_actuators(list(u))

    def _publish(self, payload):
        with self._lock:
            connected = self._connected
            flushing = bool(self._offline)
        if connected and not flushing:
            info = self._client.publish(self.meas_topic, payload, qos=0)
            if info.rc == mqtt.MQTT_ERR_SUCCESS:
                self.counters["published"] += 1
                return
            if info.rc != mqtt.MQTT_ERR_NO_CONN:
                self.counters["publish_failed"] += 1
                return
        self._keep(payload)

    def _keep(self, payload):
        if self.config.offline_buffer == 0:
            self.counters["not_connected"] += 1
            return
        if len(self._offline) >= self.config.offline_buffer:
            self._offline.popleft()
            self.counters["not_connected"] += 1
        self._offline.append(payload)

    def _flush(self, now):
        """Kept measurements go out once the server listens again: the first command after
        the connect, or offline_flush_wait_s after it."""
        with self._lock:
            if not self._offline or not self._connected:
                return
            wait_us = int(self.config.offline_flush_wait_s * 1e6)
            if not self._cmd_since_connect and now < self._connected_at + wait_us:
                return
        while self._offline:
            info = self._client.publish(self.meas_topic, self._offline[0], qos=0)
            if info.rc != mqtt.MQTT_ERR_SUCCESS:
                return
            self._offline.popleft()
            self.counters["published"] += 1
            self.counters["offline_flushed"] += 1

    def _step(self, pacer):
        """One pass: commands due, the value in force, the sample, the outbox. Returns the
        plant time of the next event."""
        now = self.clock.now_us()
        while True:
            with self._lock:
                if not self._inbox or self._inbox[0][0] > now:
                    break
                due, _, payload = heapq.heappop(self._inbox)
            verdict = self.station.on_payload(payload, due)
            if verdict != "accepted":
                log.debug("command rejected: %s", self.station.last_reject or verdict)
        self._write(self.station.advance(now))
        if pacer.due(now):
            t = self.clock.now_us()
            y = self.read_sensors()
            meas = self.station.sample(t, y)
            self._write(self.station.advance(t))
            if self.on_measurement:
                self.on_measurement(meas)
            payload = codec.encode_meas(meas)
            delay = int(self.config.uplink_delay_s * 1e6)
            if delay:
                heapq.heappush(self._outbox, (t + delay, next(self._n), payload))
            else:
                self._publish(payload)
            pacer.advance(self.clock.now_us())
        now = self.clock.now_us()
        while self._outbox and self._outbox[0][0] <= now:
            self._publish(heapq.heappop(self._outbox)[2])
        self._flush(now)
        nxt = min(pacer.next_us, self.station.next_event_us())
        if self._outbox:
            nxt = min(nxt, self._outbox[0][0])
        with self._lock:
            if self._inbox:  # a command waiting out the simulated downlink delay
                nxt = min(nxt, self._inbox[0][0])
        if self._offline:
            nxt = min(nxt, now + 10000)
        return nxt

    def start(self):
        """Connects in the background (paho's thread reconnects on its own)."""
        self._client.connect_async(self._host, self._port, keepalive=self.config.keepalive_s)
        self._client.loop_start()

    def wait_connected(self, timeout_s):
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while not self._connected:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._lock.wait(left)
        return True

    def run(self, duration_s=None):
        """Paces the loop until stop() or duration_s (None: for ever). Writes the safe command
        first. Call start() before (run() does if it was not)."""
        if not self._client.is_connected() and self.counters["connects"] == 0:
            self.start()
        self._write(self.station.advance(self.clock.now_us()))
        pacer = Pacer(self.config.period_us, clock=self.clock)
        end = None if duration_s is None else self.clock.now_us() + int(duration_s * 1e6)
        while not self._stop.is_set():
            nxt = self._step(pacer)
            now = self.clock.now_us()
            if end is not None:
                if now >= end:
                    break
                nxt = min(nxt, end)
            if nxt > now:
                with self._lock:
                    if not self._inbox or self._inbox[0][0] > now:
                        self._lock.wait(min(nxt - now, 1000000) * 1e-6)
        self.overruns = pacer.overruns

    def stop(self):
        """Ends run() (from any thread)."""
        self._stop.set()
        with self._lock:
            self._lock.notify()

    def close(self, timeout_s=2.0):
        """Retained status offline, then disconnect (the will covers a crash)."""
        self._closing = True
        try:
            if self._client.is_connected():
                info = self._client.publish(self.status_topic, codec.encode_status(False, VERSION),
                                            qos=1, retain=True)
                info.wait_for_publish(timeout_s)
        finally:
            self._client.disconnect()
            self._client.loop_stop()

    def summary(self):
        s = dict(self.counters)
        s.update(self.station.counters())
        s["kept_offline"] = len(self._offline)
        s["in_flight"] = len(self._outbox)  # in the simulated uplink delay at the end
        s["overruns"] = getattr(self, "overruns", 0)
        return s
