"""The plant-side command buffer: a line-by-line port of aemc::plant::CommandBuffer
(plant/include/aemc/plant/command_buffer.h, plant/src/command_buffer.cpp), so the server's
model of the plant (control::CommandHistory) holds for this plant too.

For a command accepted at arrival time a with reference time r = apply_at_us (or a when
apply_at_us is 0): seq <= the highest accepted is stale; a >= r + valid_us is expired; it takes
effect at max(a, r) unless a higher seq took effect first (superseded); in force: u, then
horizon entry k from r + (k + 1) dt, then the end-of-horizon rule (hold | ramp | safe) from
r + (H + 1) dt, and the safe command from r + valid_us (a fallback) until a newer one. At one
instant a command taking effect wins over the expiry of the previous one. Times are plant
microseconds; a time before the latest one seen acts at the latest one.
"""
import math

NEVER = (1 << 63) - 1
_I64_MIN = -(1 << 63)

END_OF_HORIZON_RULES = ("hold", "ramp", "safe")
STALE, INVALID, EXPIRED, ACCEPTED = "stale", "invalid", "expired", "accepted"


def _sat(v):
    return max(_I64_MIN, min(NEVER, v))


class BufferConfig:
    """As plant::CommandBufferConfig; validate() raises ValueError naming field.member."""

    def __init__(self, nu=1, max_horizon=32, max_pending=16, safe_u=None, end_of_horizon="ramp",
                 ramp_us=200000):
        self.nu = nu
        self.max_horizon = max_horizon
        self.max_pending = max_pending
        self.safe_u = list(safe_u) if safe_u is not None else []
        self.end_of_horizon = end_of_horizon
        self.ramp_us = ramp_us

    def validate(self, field="command_buffer"):
        for name, lo, hi in (("nu", 1, 64), ("max_horizon", 0, 4096), ("max_pending", 1, 1024),
                             ("ramp_us", 0, 3600 * 1000000)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
                raise ValueError("%s.%s: %r must be an integer in [%d, %d]" %
                                 (field, name, v, lo, hi))
        if self.safe_u and len(self.safe_u) != self.nu:
            raise ValueError("%s.safe_u: (size %d) must be empty or have size nu = %d" %
                             (field, len(self.safe_u), self.nu))
        for i, x in enumerate(self.safe_u):
            if not isinstance(x, (int, float)) or isinstance(x, bool) or not math.isfinite(x):
                raise ValueError("%s.safe_u[%d]: %r must be a finite number" % (field, i, x))
        if self.end_of_horizon not in END_OF_HORIZON_RULES:
            raise ValueError("%s.end_of_horizon: %r must be hold, ramp or safe" %
                             (field, self.end_of_horizon))


class Applied:
    """What is in force (plant::AppliedCommand); the plant echoes (seq, t_us) when
    has_command and not fallback."""

    def __init__(self):
        self.has_command = False
        self.seq = 0
        self.t_us = 0
        self.horizon_index = 0
        self.end_step = 0
        self.fallback = True
        self.since_us = 0


class _Slot:
    __slots__ = ("seq", "ref_us", "effect_us", "expiry_us", "dt_us", "horizon_len",
                 "last_index", "late", "pending", "values")

    def __init__(self):
        self.seq = 0
        self.ref_us = self.effect_us = self.expiry_us = self.dt_us = 0
        self.horizon_len = self.last_index = 0
        self.late = self.pending = False
        self.values = []  # u, then the horizon entries (lists of nu)


COUNTERS = ("accepted", "stale", "invalid", "expired", "superseded", "overflow", "late_applied",
            "fallbacks", "horizon_steps_used", "horizon_ends")


class CommandBuffer:
    def __init__(self, config):
        config.validate()
        self.config = config
        self.safe_u = list(config.safe_u) if config.safe_u else [0.0] * config.nu
        self._slots = [_Slot() for _ in range(config.max_pending + 1)]
        self._active = None
        self.current = list(self.safe_u)
        self.applied = Applied()
        self.counters = dict.fromkeys(COUNTERS, 0)
        self.has_accepted = False
        self.highest_seq = 0
        self.now_us = _I64_MIN

    # -- validation -----------------------------------------------------------------------------
    def _valid(self, cmd):
        nu = self.config.nu

        def finite_row(row):
            return len(row) == nu and all(math.isfinite(x) for x in row)

        if not finite_row(cmd.u):
            return False
        if cmd.apply_at_us < 0 or cmd.valid_us <= 0:
            return False
        if len(cmd.horizon_u) > self.config.max_horizon:
            return False
        if cmd.horizon_dt_us < 0 or (cmd.horizon_u and cmd.horizon_dt_us == 0):
            return False
        return all(finite_row(r) for r in cmd.horizon_u)

    # -- schedule -------------------------------------------------------------------------------
    def _end_steps(self, dt_us, horizon_len):
        rule = self.config.end_of_horizon
        if horizon_len == 0 or rule == "hold":
            return 0
        if rule == "safe" or self.config.ramp_us <= dt_us:
            return 1
        return (self.config.ramp_us + dt_us - 1) // dt_us

    @staticmethod
    def _entry_time(s, index):
        return _sat(s.ref_us + index * s.dt_us)

    @staticmethod
    def _index_at(s, t_us):
        if s.horizon_len == 0 or t_us < s.ref_us:
            return 0
        q = (t_us - s.ref_us) // s.dt_us
        return min(q, s.last_index)

    def _set_current(self, s, index):
        entry = min(index, s.horizon_len)
        self.applied.horizon_index = entry
        self.applied.end_step = index - entry
        last = s.values[entry]
        if index == entry:
            self.current = list(last)
            return
        m = index - entry
        if self.config.end_of_horizon == "ramp" and self.config.ramp_us > 0:
            frac = m * s.dt_us / self.config.ramp_us
        else:
            frac = 1.0
        self.current = [l + (safe - l) * frac if frac < 1.0 else safe
                        for l, safe in zip(last, self.safe_u)]

    def next_change_us(self):
        """Plant time of the next change of the value in force by itself (NEVER if none)."""
        nxt = NEVER
        for s in self._slots:
            if s.pending:
                nxt = min(nxt, s.effect_us)
        if self._active is not None and not self.applied.fallback:
            a = self._slots[self._active]
            nxt = min(nxt, a.expiry_us)
            index = self.applied.horizon_index + self.applied.end_step
            if index < a.last_index:
                nxt = min(nxt, self._entry_time(a, index + 1))
        return nxt

    def pending(self):
        return sum(1 for s in self._slots if s.pending)

    def _count_step(self, s, index):
        if 1 <= index <= s.horizon_len:
            self.counters["horizon_steps_used"] += 1
        if index > s.horizon_len and self.applied.end_step == 0:
            self.counters["horizon_ends"] += 1

    def _activate(self, i, t_us):
        self._active = i
        s = self._slots[i]
        k = self._index_at(s, t_us)
        ap = self.applied
        ap.has_command = True
        ap.seq = s.seq
        ap.t_us = t_us
        ap.fallback = False
        ap.since_us = t_us
        ap.end_step = 0
        self._count_step(s, k)
        if s.late:
            self.counters["late_applied"] += 1
        self._set_current(s, k)

    def _process(self, t_us):
        nxt = self.next_change_us()
        while nxt <= t_us and nxt != NEVER:
            while True:
                best = None
                for i, s in enumerate(self._slots):
                    if not s.pending or s.effect_us > nxt:
                        continue
                    b = self._slots[best] if best is not None else None
                    if b is None or s.effect_us < b.effect_us or (
                            s.effect_us == b.effect_us and s.seq < b.seq):
                        best = i
                if best is None:
                    break
                self._slots[best].pending = False
                if self._active is not None and \
                        self._slots[best].seq <= self._slots[self._active].seq:
                    self.counters["superseded"] += 1
                    continue
                self._activate(best, self._slots[best].effect_us)
            if self._active is not None and not self.applied.fallback:
                a = self._slots[self._active]
                index = self.applied.horizon_index + self.applied.end_step
                if nxt >= a.expiry_us:
                    self.applied.fallback = True
                    self.applied.since_us = nxt
                    self.counters["fallbacks"] += 1
                    self.current = list(self.safe_u)
                elif index < a.last_index and nxt >= self._entry_time(a, index + 1):
                    self.applied.since_us = nxt
                    self._count_step(a, index + 1)
                    self._set_current(a, index + 1)
            nxt = self.next_change_us()

    def _advance(self, t_us):
        t_us = max(t_us, self.now_us)
        self._process(t_us)
        self.now_us = t_us

    def at(self, t_us):
        """Advances to plant time t_us and returns the value in force then (a list of nu)."""
        self._advance(t_us)
        return self.current

    def shift_clock(self, delta_us):
        for s in self._slots:
            s.ref_us += delta_us
            s.effect_us += delta_us
            s.expiry_us += delta_us
        self.applied.t_us += delta_us
        self.applied.since_us += delta_us
        if self.now_us != _I64_MIN:
            self.now_us += delta_us

    def echo(self):
        """(seq, t_us) of the command in force, None on the safe command (protocol v1)."""
        ap = self.applied
        return (ap.seq, ap.t_us) if ap.has_command and not ap.fallback else None

    # -- submit ---------------------------------------------------------------------------------
    def submit(self, cmd, arrival_us):
        """Offers a decoded command (codec.Cmd or any object with its fields) that arrived at
        plant time arrival_us; returns "accepted", "stale", "invalid" or "expired"."""
        self._advance(arrival_us)
        if not self._valid(cmd):
            self.counters["invalid"] += 1
            return INVALID
        arrival = self.now_us
        if self.has_accepted and cmd.seq <= self.highest_seq:
            self.counters["stale"] += 1
            return STALE
        ref = cmd.apply_at_us if cmd.apply_at_us != 0 else arrival
        expiry = _sat(ref + cmd.valid_us)
        if arrival >= expiry:
            self.counters["expired"] += 1
            return EXPIRED
        self.counters["accepted"] += 1
        self.has_accepted = True
        self.highest_seq = cmd.seq

        free = None
        if self.pending() >= self.config.max_pending:  # full: drop the least recent waiting
            for i, s in enumerate(self._slots):
                if s.pending and (free is None or s.seq < self._slots[free].seq):
                    free = i
            self.counters["overflow"] += 1
        else:
            for i, s in enumerate(self._slots):
                if i != self._active and not s.pending:
                    free = i
                    break
        s = self._slots[free]
        s.seq = cmd.seq
        s.ref_us = ref
        s.effect_us = max(arrival, ref)
        s.expiry_us = expiry
        s.dt_us = cmd.horizon_dt_us
        s.horizon_len = len(cmd.horizon_u)
        s.last_index = s.horizon_len + self._end_steps(s.dt_us, s.horizon_len)
        s.late = cmd.apply_at_us != 0 and arrival > cmd.apply_at_us
        s.pending = True
        s.values = [list(cmd.u)] + [list(r) for r in cmd.horizon_u]
        self._process(arrival)
        return ACCEPTED
