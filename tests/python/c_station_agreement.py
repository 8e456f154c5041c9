#!/usr/bin/python3
"""The Python station against the C++ plant station (ctest label unit): the same random
command streams (on arrival, scheduled, late, stale, expired, duplicated, payloads the codec
rejects, with horizons of
random length and spacing, short validities, each end-of-horizon rule, small max_pending) fed
to python/aemc_plant's Station and, through ctypes, to libaemc_plant_c (the C API around
loop::PlantStation, plant/src/command_buffer.cpp). After every command and at every sample
and every event time both must agree: the submit verdict, the value in force, the applied
command (seq, effect time, horizon index, end step, fallback, since), the next event time,
the counters and the measurement (seq, stamp, echo).

Usage: c_station_agreement.py --lib PATH/libaemc_plant_c.so [--streams N]
"""
import argparse
import ctypes as C
import json
import os
import random
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "python"))
from aemc_plant import BufferConfig, Station, StationConfig, codec  # noqa: E402
from aemc_plant.buffer import COUNTERS, NEVER  # noqa: E402

RULES = ("hold", "ramp", "safe")  # in the order of aemc_end_of_horizon
RESULTS = ("accepted", "stale", "invalid", "expired")  # aemc_submit_result_name order


class Config(C.Structure):
    _fields_ = [("nu", C.c_size_t), ("ny", C.c_size_t), ("max_horizon", C.c_size_t),
                ("max_pending", C.c_size_t), ("safe_u", C.POINTER(C.c_double)),
                ("end_of_horizon", C.c_int), ("ramp_us", C.c_int64),
                ("plant_clock_offset_us", C.c_int64), ("max_payload_bytes", C.c_size_t)]


class Applied(C.Structure):
    _fields_ = [("has_command", C.c_int), ("fallback", C.c_int), ("seq", C.c_uint64),
                ("t_us", C.c_int64), ("horizon_index", C.c_size_t), ("end_step", C.c_size_t),
                ("since_us", C.c_int64)]


class Counters(C.Structure):
    _fields_ = [(n, C.c_uint64) for n in COUNTERS] + [
        ("decode_rejected", C.c_uint64), ("bad_calls", C.c_uint64), ("samples", C.c_uint64)]


class CStation:
    def __init__(self, lib, nu, max_pending, rule, ramp_us, safe, offset):
        self.lib = lib
        cfg = Config()
        lib.aemc_station_config_init(C.byref(cfg))
        cfg.nu, cfg.ny, cfg.max_pending = nu, 1, max_pending
        self.safe = (C.c_double * nu)(*safe)
        cfg.safe_u = self.safe
        cfg.end_of_horizon = RULES.index(rule)
        cfg.ramp_us = ramp_us
        cfg.plant_clock_offset_us = offset
        self.h = C.c_void_p()
        rc = lib.aemc_station_create(C.byref(cfg), C.byref(self.h))
        assert rc == 0, lib.aemc_last_error()
        self.nu = nu
        self.buf = C.create_string_buffer(lib.aemc_meas_payload_max(1))

    def on_command(self, payload, t):
        res = C.c_int()
        rc = self.lib.aemc_station_on_command(self.h, payload, len(payload), C.c_int64(t),
                                              C.byref(res))
        return RESULTS[res.value] if rc == 0 else "decode:%d" % rc

    def command(self, t):
        u = (C.c_double * self.nu)()
        assert self.lib.aemc_station_command(self.h, C.c_int64(t), u, self.nu) == 0
        return list(u)

    def state(self):
        a, c, n = Applied(), Counters(), C.c_int64()
        self.lib.aemc_station_applied(self.h, C.byref(a))
        self.lib.aemc_station_counters(self.h, C.byref(c))
        self.lib.aemc_station_next_event_us(self.h, C.byref(n))
        return ({k: getattr(a, k) for k, _ in Applied._fields_},
                {k: getattr(c, k) for k in COUNTERS}, n.value)

    def sample(self, t, y):
        ys = (C.c_double * 1)(y)
        n = C.c_size_t()
        assert self.lib.aemc_station_sample(self.h, C.c_int64(t), ys, 1, 0, self.buf,
                                            len(self.buf), C.byref(n)) == 0
        return json.loads(self.buf.value)

    def close(self):
        self.lib.aemc_station_destroy(self.h)


def py_state(st, offset):
    a = st.buffer.applied
    applied = {"has_command": int(a.has_command), "fallback": int(a.fallback), "seq": a.seq,
               "t_us": a.t_us, "horizon_index": a.horizon_index, "end_step": a.end_step,
               "since_us": a.since_us}
    nxt = st.next_event_us()
    return applied, dict(st.buffer.counters), NEVER if nxt == NEVER else nxt - offset


def random_stream(rng, nu, offset):
    """(host time, payload) pairs: a server sending every ~40 ms, with random faults."""
    t = rng.randrange(0, 100000)
    seq = rng.randrange(1, 1 << 40)
    out = []
    for _ in range(rng.randrange(20, 60)):
        t += rng.choice((0, 1, 5000, 20000, 40000, 40000, 80000, 300000))
        seq += rng.choice((1, 1, 1, 1, 1, 2, 0, -1, -3))
        seq = max(seq, 0)
        mode = rng.random()
        if mode < 0.25:
            apply_at = 0
        else:  # scheduled: ahead of arrival, or late, in plant time
            apply_at = max(0, t + offset + rng.choice((-60000, -1, 0, 1, 10000, 40000, 200000)))
        d = {"v": 1, "seq": seq, "in_reply_to": 1, "t_us": 0, "apply_at_us": apply_at,
             "u": [round(rng.uniform(-500, 500), 3) for _ in range(nu)],
             "valid_us": rng.choice((1, 1000, 40000, 100000, 300000, 1000000))}
        if rng.random() < 0.7:
            d["horizon"] = {"dt_us": rng.choice((1, 7, 10000, 40000)),
                            "u": [[round(rng.uniform(-500, 500), 3) for _ in range(nu)]
                                  for _ in range(rng.randrange(1, 33))]}
        bad = rng.random()
        if bad < 0.03:  # rejected by the codec on both sides (C: AEMC_ERR_DECODE = 3)
            d["u"] = d["u"] + [1.0]
        elif bad < 0.06:
            d["horizon"] = {"dt_us": 10, "u": [[0.0] * nu] * 33}
        out.append((t, codec._dumps(d).encode()))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lib", required=True)
    ap.add_argument("--streams", type=int, default=60)
    args = ap.parse_args()
    lib = C.CDLL(args.lib)
    lib.aemc_last_error.restype = C.c_char_p
    lib.aemc_meas_payload_max.restype = C.c_size_t
    rng = random.Random(20261215)
    checks = fails = 0
    first = []
    totals = {}
    for k in range(args.streams):
        nu = rng.choice((1, 1, 2, 3))
        max_pending = rng.choice((1, 2, 16))
        rule = rng.choice(RULES)
        ramp_us = rng.choice((0, 5000, 200000))
        safe = [rng.choice((0.0, -1.5)) for _ in range(nu)]
        offset = rng.choice((0, 987654321))
        cs = CStation(lib, nu, max_pending, rule, ramp_us, safe, offset)
        ps = Station(StationConfig(ny=1, nu=nu, buffer=BufferConfig(
            nu=nu, max_horizon=32, max_pending=max_pending, safe_u=safe, end_of_horizon=rule,
            ramp_us=ramp_us)))

        def compare(what, a, b):
            nonlocal checks, fails
            checks += 1
            if a != b:
                fails += 1
                if len(first) < 10:
                    first.append("stream %d (nu %d, pending %d, %s %d): %s: C %r, Python %r" %
                                 (k, nu, max_pending, rule, ramp_us, what, a, b))

        last = 0
        for t, payload in random_stream(rng, nu, offset):
            # Every event between the commands, and a sample at each (host time, plant time).
            for _ in range(40):  # a 1 us ramp step has 200000 events: the first 40 of them
                nxt = cs.state()[2]
                if nxt == NEVER or nxt >= t:
                    break
                compare("u at event %d" % nxt, cs.command(nxt), ps.advance(nxt + offset))
                compare("state at event %d" % nxt, cs.state(), py_state(ps, offset))
            sample_t = max(last, t - rng.randrange(0, 20000))
            mc = cs.sample(sample_t, 0.25)
            mp = json.loads(codec.encode_meas(ps.sample(sample_t + offset, [0.25])))
            compare("meas at %d" % sample_t, mc, mp)
            verdict = ps.on_payload(payload, t + offset)
            compare("verdict at %d" % t, cs.on_command(payload, t),
                    verdict if verdict in RESULTS else "decode:3")
            compare("u after command at %d" % t, cs.command(t), ps.advance(t + offset))
            compare("state after command at %d" % t, cs.state(), py_state(ps, offset))
            last = t
        for name, v in cs.state()[1].items():
            totals[name] = totals.get(name, 0) + v
        cs.close()
    print("%d comparisons over %d streams, %d differ" % (checks, args.streams, fails))
    for f in first:
        print("DIFFER " + f)
    print("buffer counters over all streams: %s" % totals)
    # The buffer's own "invalid" cannot happen through payloads: the codec rejects first.
    unseen = [n for n in COUNTERS if not totals.get(n) and n != "invalid"]
    if unseen:
        print("FAIL: the streams never exercised %s" % unseen)
        return 1
    if fails or checks < 1000 * (args.streams // 100 or 1):
        print("FAIL")
        return 1
    print("OK: the Python station agrees with the C++ station")
    return 0


if __name__ == "__main__":
    sys.exit(main())
