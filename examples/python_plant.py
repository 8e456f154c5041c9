#!/usr/bin/python3
"""A Python plant on aemc_plant: the user's read_sensors()/write_actuators() wrapped around a
simulated 50 kg mass (the paper's Table II case, config/plant-cil.json), run against a real
aemc-server:

  /usr/bin/python3 examples/python_plant.py --broker tcp://127.0.0.1:1883 --duration 60

On real hardware, replace MassSim's two methods by the sensor read and the actuator write, and
drop the simulated link delays (--uplink-delay 0 --downlink-delay 0).
"""
import argparse
import json
import logging
import math
import os
import random
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "python"))

from aemc_plant import BufferConfig, Plant, PlantConfig, StationConfig  # noqa: E402


class MassSim:
    """m x'' = u + n_a: exact integration of the double integrator for piecewise constant
    force. The actuator noise (power P_na, band-limited: variance P_na / 1 ms) is held for 1 ms
    steps; the sensor noise (variance P_ns / T) is added to each sample, as the C++ mass
    (plant/src/mass.cpp) does. The simulation runs on time.monotonic()."""

    NOISE_STEP_S = 1e-3

    def __init__(self, mass_kg=50.0, actuator_noise_power=1e-4, sensor_noise_power=0.1,
                 period_s=0.04, seed=1):
        self.m = mass_kg
        self.sigma_a = math.sqrt(actuator_noise_power / self.NOISE_STEP_S)
        self.sigma_s = math.sqrt(sensor_noise_power / period_s)
        # Two streams, so that each realisation depends only on the seed and not on how the
        # reads and writes interleave in real time.
        self.rng_actuator = random.Random(2 * seed)
        self.rng_sensor = random.Random(2 * seed + 1)
        self.x = 0.0
        self.v = 0.0
        self.u = 0.0
        self.t = time.monotonic()
        self.noise = 0.0
        self.noise_until = self.t
        self.trace = []  # (monotonic s, true position, measured position, force)

    def _advance(self, t):
        while self.t < t:
            if self.t >= self.noise_until:
                self.noise = (self.sigma_a * self.rng_actuator.gauss(0.0, 1.0)
                              if self.sigma_a else 0.0)
                self.noise_until += self.NOISE_STEP_S * max(
                    1, math.floor((self.t - self.noise_until) / self.NOISE_STEP_S) + 1)
            h = min(t, self.noise_until) - self.t
            a = (self.u + self.noise) / self.m
            self.x += self.v * h + 0.5 * a * h * h
            self.v += a * h
            self.t += h

    # The user's two functions.
    def read_sensors(self):
        t = time.monotonic()
        self._advance(t)
        y = self.x + (self.sigma_s * self.rng_sensor.gauss(0.0, 1.0) if self.sigma_s else 0.0)
        self.trace.append((t, self.x, y, self.u))
        return [y]

    def write_actuators(self, u):
        self._advance(time.monotonic())
        self.u = u[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--broker", default="tcp://127.0.0.1:1883")
    ap.add_argument("--prefix", default="aemc/v1")
    ap.add_argument("--plant-id", default="cil1")
    ap.add_argument("--period-us", type=int, default=40000)
    ap.add_argument("--duration", type=float, default=None, help="seconds (default: until ^C)")
    ap.add_argument("--uplink-delay", type=float, default=0.415, help="simulated, s (Table II)")
    ap.add_argument("--downlink-delay", type=float, default=0.415, help="simulated, s")
    ap.add_argument("--no-noise", action="store_true", help="no actuator or sensor noise")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--clock-offset-us", type=int, default=987654321)
    ap.add_argument("--end-of-horizon", default="ramp", choices=("hold", "ramp", "safe"))
    ap.add_argument("--summary", help="write the counters as JSON here at the end")
    ap.add_argument("--trace", help="write t_monotonic_s,x_true,y_meas,u as CSV here")
    ap.add_argument("--connect-wait", type=float, default=5.0, help="s to wait for the broker")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")

    noise = 0.0 if args.no_noise else 1.0
    sim = MassSim(actuator_noise_power=1e-4 * noise, sensor_noise_power=0.1 * noise,
                  period_s=args.period_us * 1e-6, seed=args.seed)
    config = PlantConfig(
        plant_id=args.plant_id, prefix=args.prefix, broker=args.broker, period_us=args.period_us,
        station=StationConfig(ny=1, nu=1, buffer=BufferConfig(
            nu=1, max_horizon=32, max_pending=64, safe_u=[0.0],
            end_of_horizon=args.end_of_horizon)),
        clock_offset_us=args.clock_offset_us, uplink_delay_s=args.uplink_delay,
        downlink_delay_s=args.downlink_delay)
    try:
        plant = Plant(config, sim.read_sensors, sim.write_actuators)
    except ValueError as e:
        print("python_plant: %s" % e, file=sys.stderr)
        return 2
    plant.start()
    if not plant.wait_connected(args.connect_wait):
        print("python_plant: no connection to %s within %g s (still trying)" %
              (args.broker, args.connect_wait), file=sys.stderr)
    import signal
    signal.signal(signal.SIGTERM, lambda *_: plant.stop())
    try:
        plant.run(duration_s=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        plant.close()
    summary = plant.summary()
    print(json.dumps(summary, sort_keys=True))
    if args.summary:
        with open(args.summary, "w") as f:
            json.dump(summary, f, sort_keys=True, indent=1)
    if args.trace:
        with open(args.trace, "w") as f:
            f.write("t_monotonic_s,x_true,y_meas,u\n")
            for row in sim.trace:
                f.write("%.6f,%.9g,%.9g,%.9g\n" % row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
