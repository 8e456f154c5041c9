"""The plant station (pure, no MQTT, no clock of its own) and the real-time pacing helper.

Station is the Python counterpart of aemc::loop::PlantStation: the command buffer, the
measurement seq (from 1) and the echo, plus the decoding of command payloads with every
rejection counted by reason and the state left untouched. Times are plant microseconds.
"""
import math
import time

from . import codec
from .buffer import BufferConfig, CommandBuffer, ACCEPTED


class PlantClock:
    """Monotonic plant clock: time.monotonic_ns() in microseconds plus offset_us (any epoch,
    never steps; the protocol asks for stamps >= 0)."""

    def __init__(self, offset_us=0):
        if not isinstance(offset_us, int) or isinstance(offset_us, bool):
            raise ValueError("clock_offset_us: %r must be an integer" % (offset_us,))
        self.offset_us = offset_us
        if self.now_us() < 0:
            raise ValueError("clock_offset_us: %d makes the plant clock negative" % offset_us)

    def now_us(self):
        return time.monotonic_ns() // 1000 + self.offset_us

    def host_s(self, plant_us):
        """The time.monotonic() value of a plant time."""
        return (plant_us - self.offset_us) * 1e-6


class Pacer:
    """Real-time pacing: deadlines every period_us on a clock (PlantClock by default). A
    deadline already missed by more than a period is skipped (counted in overruns), never
    caught up in a burst."""

    def __init__(self, period_us, clock=None, start_us=None):
        if not isinstance(period_us, int) or isinstance(period_us, bool) or period_us <= 0:
            raise ValueError("period_us: %r must be a positive integer" % (period_us,))
        self.period_us = period_us
        self.clock = clock or PlantClock()
        self.next_us = self.clock.now_us() if start_us is None else start_us
        self.overruns = 0

    def due(self, now_us):
        return now_us >= self.next_us

    def advance(self, now_us):
        """Moves to the next deadline after a tick handled at now_us."""
        self.next_us += self.period_us
        if now_us >= self.next_us:  # a whole period late: skip the missed ticks
            missed = (now_us - self.next_us) // self.period_us + 1
            self.overruns += missed
            self.next_us += missed * self.period_us

    def wait(self):
        """Sleeps until the next deadline and returns its time (for loops of one's own)."""
        while True:
            now = self.clock.now_us()
            if now >= self.next_us:
                t = self.next_us
                self.advance(now)
                return t
            time.sleep((self.next_us - now) * 1e-6)


class StationConfig:
    """ny, nu (sizes), the command buffer and the payload limit."""

    def __init__(self, ny=1, nu=1, buffer=None, max_payload_bytes=4096, channel=0):
        self.ny = ny
        self.nu = nu
        self.buffer = buffer or BufferConfig(nu=nu)
        self.max_payload_bytes = max_payload_bytes
        self.channel = channel

    def validate(self):
        if self.buffer.nu != self.nu:
            raise ValueError("command_buffer.nu: %r must equal nu = %r" % (self.buffer.nu,
                                                                           self.nu))
        if not isinstance(self.channel, int) or not 0 <= self.channel <= 15:
            raise ValueError("channel: %r must be an integer in [0, 15]" % (self.channel,))
        self.buffer.validate()
        self.limits()  # raises naming the field

    def limits(self):
        return codec.Limits(ny=self.ny, nu=self.nu, max_horizon=self.buffer.max_horizon,
                            max_payload_bytes=self.max_payload_bytes)


class Station:
    """Single-threaded: the caller serialises on_payload(), advance() and sample()."""

    def __init__(self, config):
        config.validate()
        self.config = config
        self.limits = config.limits()
        self.buffer = CommandBuffer(config.buffer)
        self.next_seq = 1
        self.rejected = dict.fromkeys(codec.REASONS, 0)  # decode rejections by reason
        self.bad_samples = 0
        self.last_reject = None

    def on_payload(self, payload, arrival_us):
        """A cmd payload (bytes) arrived at plant time arrival_us: decoded, validated and
        offered to the buffer. Returns "accepted", a buffer verdict (stale, invalid, expired)
        or the codec's reason; anything but "accepted" leaves the state untouched."""
        cmd, rej = codec.decode_cmd(payload, self.limits)
        if rej is not None:
            self.rejected[rej.reason] += 1
            self.last_reject = rej
            return rej.reason
        return self.submit(cmd, arrival_us)

    def submit(self, cmd, arrival_us):
        return self.buffer.submit(cmd, arrival_us)

    def advance(self, t_us):
        """Advances the buffer to t_us; returns the value in force (list of nu)."""
        return self.buffer.at(t_us)

    def next_event_us(self):
        return self.buffer.next_change_us()

    def sample(self, t_us, y):
        """The measurement of outputs y sampled at plant time t_us (advances first): next seq,
        stamp, channel and the echo of the command in force. Raises ValueError (seq not
        consumed) if y is not ny finite numbers."""
        if len(y) != self.config.ny or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in y):
            self.bad_samples += 1
            raise ValueError("read_sensors(): %r must be %d finite numbers" % (y, self.config.ny))
        self.buffer.at(t_us)
        # Stamped at the station's time: a t_us before the latest one seen acts at the latest
        # (stamps never go back), as loop::PlantStation::Sample.
        m = codec.Meas(seq=self.next_seq, t_us=self.buffer.now_us, y=[float(v) for v in y],
                       ch=self.config.channel, applied=self.buffer.echo())
        self.next_seq += 1
        return m

    def counters(self):
        c = {"rejected_" + k: v for k, v in self.rejected.items()}
        c.update(("buffer_" + k, v) for k, v in self.buffer.counters.items())
        c["bad_samples"] = self.bad_samples
        c["samples"] = self.next_seq - 1
        return c


__all__ = ["PlantClock", "Pacer", "StationConfig", "Station", "ACCEPTED"]
