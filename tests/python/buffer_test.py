#!/usr/bin/python3
"""Unit tests of python/aemc_plant's command buffer and station on scripted command streams
(ctest label unit). Every expected value follows from the rules in docs/protocol.md ("The
plant's command buffer", "After the horizon") and plant/include/aemc/plant/command_buffer.h,
worked out by hand in the comments; the times are plant microseconds."""
import copy
import json
import os
import sys
import unittest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "python"))
from aemc_plant import BufferConfig, Cmd, CommandBuffer, Station, StationConfig  # noqa: E402
from aemc_plant import Pacer, codec  # noqa: E402
from aemc_plant.buffer import NEVER  # noqa: E402


def cmd(seq, u, apply_at=0, valid=1000000, dt=0, horizon=()):
    return Cmd(seq=seq, in_reply_to=seq, t_us=0, apply_at_us=apply_at, u=u, horizon_dt_us=dt,
               horizon_u=horizon, valid_us=valid)


def buf(**kw):
    kw.setdefault("nu", 1)
    return CommandBuffer(BufferConfig(**kw))


def snapshot(b):
    return (list(b.current), vars(b.applied).copy(), dict(b.counters), b.highest_seq,
            b.has_accepted, b.pending(), b.next_change_us())


class BufferTest(unittest.TestCase):
    def test_safe_before_the_first_command(self):
        b = buf(safe_u=[-1.5])
        self.assertEqual(b.at(0), [-1.5])
        self.assertIsNone(b.echo())
        self.assertTrue(b.applied.fallback)
        self.assertEqual(b.next_change_us(), NEVER)

    def test_on_arrival_then_validity_then_safe(self):
        b = buf()
        # apply_at 0: takes effect on arrival (1000), expires at 1000 + 500.
        self.assertEqual(b.submit(cmd(7, [2.0], valid=500), 1000), "accepted")
        self.assertEqual(b.at(1000), [2.0])
        self.assertEqual(b.echo(), (7, 1000))
        self.assertEqual(b.next_change_us(), 1500)
        self.assertEqual(b.at(1499), [2.0])
        self.assertEqual(b.at(1500), [0.0])
        self.assertIsNone(b.echo())  # fallback: no command in force, no echo
        self.assertEqual(b.counters["fallbacks"], 1)

    def test_scheduled_command_waits_for_its_apply_time(self):
        b = buf()
        b.submit(cmd(1, [3.0], apply_at=5000, valid=2000), 1000)
        self.assertEqual(b.next_change_us(), 5000)
        self.assertEqual(b.at(4999), [0.0])
        self.assertIsNone(b.echo())
        self.assertEqual(b.at(5000), [3.0])
        self.assertEqual(b.echo(), (1, 5000))
        self.assertEqual(b.at(6999), [3.0])
        self.assertEqual(b.at(7000), [0.0])  # apply_at + valid_us
        self.assertEqual(b.counters["late_applied"], 0)

    def test_horizon_then_hold(self):
        b = buf(end_of_horizon="hold")
        b.submit(cmd(1, [1.0], apply_at=10000, valid=10000, dt=100, horizon=[[2.0], [3.0]]), 0)
        # u from 10000, entry k from 10000 + (k + 1) 100, then the last entry held.
        for t, v in ((10000, 1.0), (10099, 1.0), (10100, 2.0), (10199, 2.0), (10200, 3.0),
                     (19999, 3.0), (20000, 0.0)):
            self.assertEqual(b.at(t), [v], t)
        self.assertEqual(b.counters["horizon_steps_used"], 2)
        self.assertEqual(b.counters["horizon_ends"], 0)
        self.assertEqual(b.counters["fallbacks"], 1)

    def test_horizon_then_ramp_default_200ms(self):
        b = buf(safe_u=[0.0])  # ramp, 200 ms
        self.assertEqual(b.config.end_of_horizon, "ramp")
        self.assertEqual(b.config.ramp_us, 200000)
        # H = 2, dt = 40 ms: horizon ends at E = r + 3 dt = 120 ms; ramp step m from
        # E + (m - 1) dt applies 4 + (0 - 4) min(1, m 40 / 200): 3.2, 2.4, 1.6, 0.8, 0.
        b.submit(cmd(1, [1.0], apply_at=1000000, valid=1000000, dt=40000,
                     horizon=[[2.0], [4.0]]), 0)
        expect = ((1000000, 1.0), (1040000, 2.0), (1080000, 4.0), (1120000, 3.2),
                  (1160000, 2.4), (1200000, 1.6), (1240000, 0.8), (1280000, 0.0),
                  (1999999, 0.0))
        for t, v in expect:
            self.assertAlmostEqual(b.at(t)[0], v, places=12, msg=t)
            self.assertEqual(b.echo(), (1, 1000000), t)  # the rule is not a fallback
        self.assertEqual(b.counters["horizon_ends"], 1)
        self.assertEqual(b.at(2000000), [0.0])
        self.assertIsNone(b.echo())
        self.assertEqual(b.counters["fallbacks"], 1)

    def test_horizon_then_safe_rule(self):
        b = buf(end_of_horizon="safe", safe_u=[-1.0])
        b.submit(cmd(1, [1.0], apply_at=100, valid=10000, dt=100, horizon=[[2.0]]), 0)
        self.assertEqual(b.at(299), [2.0])
        self.assertEqual(b.at(300), [-1.0])  # E = 100 + 2 * 100
        self.assertEqual(b.echo(), (1, 100))

    def test_late_command_starts_at_the_entry_due(self):
        b = buf(end_of_horizon="hold")
        # apply_at 1000, arrives 1250: effect 1250, entry index (1250 - 1000) // 100 = 2.
        b.submit(cmd(1, [1.0], apply_at=1000, valid=5000, dt=100,
                     horizon=[[2.0], [3.0], [4.0]]), 1250)
        self.assertEqual(b.current, [3.0])
        self.assertEqual(b.echo(), (1, 1250))
        self.assertEqual(b.counters["late_applied"], 1)
        self.assertEqual(b.at(1300), [4.0])
        self.assertEqual(b.at(5999), [4.0])
        self.assertEqual(b.at(6000), [0.0])  # validity counts from apply_at, not arrival

    def test_stale_expired_invalid_leave_state_untouched(self):
        b = buf(max_horizon=2)
        b.submit(cmd(10, [1.0], apply_at=2000, valid=1000), 1000)
        b.at(1500)
        before = snapshot(b)
        cases = [
            (cmd(10, [5.0]), "stale"), (cmd(9, [5.0]), "stale"),
            (cmd(11, [5.0], apply_at=100, valid=1000), "expired"),  # 1500 >= 100 + 1000
            (cmd(11, [5.0, 6.0]), "invalid"), (cmd(11, [float("nan")]), "invalid"),
            (cmd(11, [5.0], valid=0), "invalid"), (cmd(11, [5.0], apply_at=-1), "invalid"),
            (cmd(11, [5.0], dt=0, horizon=[[1.0]]), "invalid"),
            (cmd(11, [5.0], dt=10, horizon=[[1.0]] * 3), "invalid"),
            (cmd(11, [5.0], dt=10, horizon=[[float("inf")]]), "invalid"),
        ]
        for c, verdict in cases:
            self.assertEqual(b.submit(c, 1500), verdict)
        after = snapshot(b)
        counters = after[2]
        self.assertEqual((counters["stale"], counters["expired"], counters["invalid"]), (2, 1, 7))
        self.assertEqual(before[:2], after[:2])
        self.assertEqual(before[3:], after[3:])
        self.assertEqual(b.at(2000), [1.0])  # the accepted one still takes effect

    def test_superseded_and_tie_at_expiry(self):
        b = buf()
        b.submit(cmd(1, [1.0], apply_at=5000, valid=1000), 0)
        b.submit(cmd(2, [2.0], apply_at=3000, valid=2000), 0)
        self.assertEqual(b.at(3000), [2.0])
        self.assertEqual(b.at(5000), [0.0])  # seq 2 expires at 5000; seq 1 is superseded
        self.assertEqual(b.counters["superseded"], 1)
        # A command taking effect at the previous one's expiry instant wins: no fallback.
        b.submit(cmd(3, [3.0], apply_at=6000, valid=1000), 5500)
        b.submit(cmd(4, [4.0], apply_at=7000, valid=1000), 5600)
        fallbacks = b.counters["fallbacks"]
        self.assertEqual(b.at(7000), [4.0])
        self.assertEqual(b.counters["fallbacks"], fallbacks)
        self.assertEqual(b.echo(), (4, 7000))

    def test_overflow_drops_the_lowest_pending_seq(self):
        b = buf(max_pending=2)
        for seq in (1, 2, 3):
            b.submit(cmd(seq, [float(seq)], apply_at=1000 * seq, valid=100), 0)
        self.assertEqual(b.counters["overflow"], 1)
        self.assertEqual(b.at(1050), [0.0])  # seq 1 was dropped
        self.assertEqual(b.at(2000), [2.0])

    def test_time_is_monotone(self):
        b = buf()
        b.submit(cmd(1, [1.0], valid=100), 1000)
        b.at(1200)
        self.assertEqual(b.at(500), [0.0])  # acts at 1200
        self.assertEqual(b.now_us, 1200)

    def test_config_errors_name_the_field(self):
        for kw, field in ((dict(nu=0), "command_buffer.nu"),
                          (dict(safe_u=[1.0, 2.0]), "command_buffer.safe_u"),
                          (dict(safe_u=[float("nan")]), "command_buffer.safe_u[0]"),
                          (dict(end_of_horizon="coast"), "command_buffer.end_of_horizon"),
                          (dict(ramp_us=-1), "command_buffer.ramp_us"),
                          (dict(max_pending=0), "command_buffer.max_pending")):
            with self.assertRaises(ValueError) as e:
                buf(**kw)
            self.assertIn(field, str(e.exception))


class StationTest(unittest.TestCase):
    def station(self):
        return Station(StationConfig(ny=1, nu=1, buffer=BufferConfig(nu=1, max_horizon=4)))

    def test_seq_stamp_and_echo(self):
        s = self.station()
        m1 = s.sample(100, [0.5])
        self.assertEqual((m1.seq, m1.t_us, m1.applied), (1, 100, None))
        payload = codec._dumps({"v": 1, "seq": 42, "in_reply_to": 1, "t_us": -5,
                                "apply_at_us": 200, "u": [9.0], "valid_us": 1000})
        self.assertEqual(s.on_payload(payload.encode(), 150), "accepted")
        self.assertEqual(s.sample(199, [0.5]).applied, None)
        m3 = s.sample(250, [0.5])
        self.assertEqual((m3.seq, m3.applied), (3, (42, 200)))
        self.assertEqual(json.loads(codec.encode_meas(m3)),
                         {"v": 1, "seq": 3, "t_us": 250, "y": [0.5],
                          "applied": {"seq": 42, "t_us": 200}})
        self.assertEqual(s.sample(1200, [0.5]).applied, None)  # validity over

    def test_bad_payloads_counted_by_reason_state_untouched(self):
        s = self.station()
        ok = {"v": 1, "seq": 5, "in_reply_to": 1, "t_us": 0, "apply_at_us": 0, "u": [1.0],
              "valid_us": 100000}
        s.on_payload(codec._dumps(ok).encode(), 1000)
        before = snapshot(s.buffer)
        seq_before = s.next_seq

        def variant(**changes):
            d = copy.deepcopy(ok)
            d["seq"] = 6  # above 5: only the change makes it bad
            d.update(changes)
            return codec._dumps(d).encode()

        bad = [
            (b"x" * 4097, "too_large"), (b'{"v":1,', "malformed_json"),
            (b'{"v":1,"v":1}', "malformed_json"), (b"[1]", "not_object"),
            (variant(v=2), "wrong_version"), (variant(z=1), "unknown_field"),
            (variant(u=[1.0, 2.0]), "wrong_size"), (variant(u=[]), "wrong_size"),
            (variant(horizon={"dt_us": 10, "u": [[1.0]] * 5}), "wrong_size"),
            (variant(valid_us=0), "out_of_range"), (variant(seq=-1), "out_of_range"),
            (variant(apply_at_us=1.0), "wrong_type"), (variant(u=["1"]), "wrong_type"),
            (b'{"v":1,"seq":6,"in_reply_to":1,"t_us":0,"apply_at_us":0,"u":[1e999],'
             b'"valid_us":1}', "non_finite"),
            (b'{"v":1,"seq":6}', "missing_field"),
        ]
        for payload, reason in bad:
            self.assertEqual(s.on_payload(payload, 2000), reason, payload[:80])
        expected = {}
        for _, reason in bad:
            expected[reason] = expected.get(reason, 0) + 1
        self.assertEqual({k: v for k, v in s.rejected.items() if v}, expected)
        self.assertEqual(snapshot(s.buffer), before)
        self.assertEqual(s.next_seq, seq_before)
        # Stale (a decoded, valid command with an old seq) is the buffer's verdict.
        self.assertEqual(s.on_payload(codec._dumps(ok).encode(), 2000), "stale")

    def test_cluster_seqs_fence_an_older_claim(self):
        # docs/protocol.md, "Command seqs in a cluster": seq = (epoch + 4096) * 2^40 + n. The
        # plant's rule is unchanged (above every seq accepted); the payloads go through the codec,
        # so seqs beyond 2^53 must be parsed exactly (epoch 8000000: n = 1 and n = 2 differ by 1).
        def seq(epoch, n):
            return ((epoch + 4096) << 40) + n

        s = self.station()

        def offer(q, at):
            c = {"v": 1, "seq": q, "in_reply_to": 1, "t_us": 0, "apply_at_us": 0, "u": [1.0],
                 "valid_us": 100000}
            return s.on_payload(codec._dumps(c).encode(), at)

        self.assertEqual(offer(seq(7, 1), 1000), "accepted")
        self.assertEqual(offer(seq(7, 2), 1100), "accepted")
        self.assertEqual(offer(seq(9, 1), 1200), "accepted")    # the next owner's claim
        self.assertEqual(offer(seq(7, 3), 1300), "stale")       # the old owner, too late
        self.assertEqual(offer(seq(8000000, 1), 1400), "accepted")
        self.assertEqual(offer(seq(8000000, 2), 1500), "accepted")
        self.assertGreater(seq(8000000, 2), 2 ** 53)
        self.assertEqual(s.buffer.highest_seq, seq(8000000, 2))

    def test_bad_samples_do_not_consume_a_seq(self):
        s = self.station()
        for y in ([float("nan")], [1.0, 2.0], ["1"], [True]):
            with self.assertRaises(ValueError):
                s.sample(10, y)
        self.assertEqual(s.sample(10, [1.0]).seq, 1)
        self.assertEqual(s.bad_samples, 4)


class PacerTest(unittest.TestCase):
    class Clock:
        def __init__(self):
            self.t = 0

        def now_us(self):
            return self.t

    def test_deadlines_and_skipped_overruns(self):
        c = self.Clock()
        p = Pacer(40000, clock=c, start_us=0)
        self.assertTrue(p.due(0))
        p.advance(0)
        self.assertEqual(p.next_us, 40000)
        self.assertFalse(p.due(39999))
        p.advance(130000)  # handled at 130 ms: 40 and 80 ms were missed and are skipped
        self.assertEqual(p.next_us, 160000)
        self.assertEqual(p.overruns, 2)
        with self.assertRaises(ValueError):
            Pacer(0, clock=c)


class PlantConfigTest(unittest.TestCase):
    """Bad configuration is refused naming the field and the value (no broker needed)."""

    def test_bad_fields_named(self):
        from aemc_plant.plant import PlantConfig
        PlantConfig().validate()  # the defaults are valid
        cases = [
            (dict(plant_id="bad id"), "plant_id"), (dict(plant_id=""), "plant_id"),
            (dict(prefix="aemc//v1"), "prefix"), (dict(prefix="a+b"), "prefix"),
            (dict(broker="ws://host:1"), "broker"), (dict(broker="tcp://h:99999"), "broker"),
            (dict(period_us=0), "period_us"), (dict(period_us=0.5), "period_us"),
            (dict(reconnect_min_s=0), "reconnect_min_s"),
            (dict(reconnect_min_s=1.0, reconnect_max_s=0.5), "reconnect_max_s"),
            (dict(uplink_delay_s=-1), "uplink_delay_s"), (dict(offline_buffer=-1),
                                                          "offline_buffer"),
            (dict(clock_offset_us=1.5), "clock_offset_us"),
            (dict(station=StationConfig(nu=2, buffer=BufferConfig(nu=1))),
             "command_buffer.nu"),
            (dict(station=StationConfig(channel=16)), "channel"),
        ]
        for kw, field in cases:
            with self.assertRaises(ValueError, msg=kw) as e:
                PlantConfig(**kw).validate()
            self.assertTrue(str(e.exception).startswith(field), (field, str(e.exception)))


class PahoApiTest(unittest.TestCase):
    """The paho 2.x code path against a stand-in module with 2.x's constructor signature
    (paho-mqtt 2.x is not installed here): the callback API version is passed first, as
    VERSION2, and the 2.x disconnect callback's extra argument is accepted."""

    def test_client_made_with_callback_api_version2(self):
        import importlib
        import types
        made = []

        class FakeClient:
            def __init__(self, *args, **kw):
                made.append((args, kw))

            def __getattr__(self, name):
                return lambda *a, **k: None

        fake = types.ModuleType("paho.mqtt.client")
        fake.CallbackAPIVersion = types.SimpleNamespace(VERSION1="v1", VERSION2="v2")
        fake.Client = FakeClient
        fake.MQTTv5 = 5
        fake.MQTT_ERR_SUCCESS, fake.MQTT_ERR_NO_CONN = 0, 4
        import aemc_plant.plant as plant_mod
        real = sys.modules["paho.mqtt.client"]
        sys.modules["paho.mqtt.client"] = fake
        try:
            sys.modules["paho.mqtt"].client = fake
            mod = importlib.reload(plant_mod)
            self.assertTrue(mod._PAHO2)
            p = mod.Plant(mod.PlantConfig(), lambda: [0.0], lambda u: None)
            self.assertEqual(made[0][0], ("v2",))
            self.assertEqual(made[0][1]["protocol"], 5)
            p._connected = True
            p._on_disconnect(None, None, {"flags": 0}, 0, None)  # 2.x: flags, reason, props
            p._on_disconnect(None, None, 0, None)  # 1.x MQTT 5: reason, props
            self.assertEqual(p.counters["connection_losses"], 1)
        finally:
            sys.modules["paho.mqtt.client"] = real
            sys.modules["paho.mqtt"].client = real
            importlib.reload(plant_mod)
        self.assertEqual(plant_mod._PAHO2, hasattr(real, "CallbackAPIVersion"))  # back to real


if __name__ == "__main__":
    unittest.main()
