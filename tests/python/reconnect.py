#!/usr/bin/python3
"""The Python plant's connection handling against a real mosquitto (ctest label integration,
about 10 s): retained status online on connect; the broker killed and restarted on the same
port: the plant reconnects by itself, keeps the measurements it could not publish and
publishes them after the connect (no server: after offline_flush_wait_s), re-publishes
online; at close() the retained status is offline; and a plant process killed with SIGKILL
leaves offline retained through its last will.

Usage: reconnect.py --out DIR
"""
import argparse
import os
import signal
import sys
import threading
import time

from common import EXAMPLE, STATUS, Check, loop, verdict
from aemc_plant import Plant, PlantConfig


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    check = Check()
    broker = loop.Broker(args.out).start()
    proc = None
    try:
        writes = []
        plant = Plant(PlantConfig(broker=broker.uri, period_us=40000),
                      lambda: [0.0], writes.append)
        plant.start()
        check(plant.wait_connected(5), "connected")
        runner = threading.Thread(target=plant.run, kwargs={"duration_s": 6.0})
        runner.start()
        time.sleep(0.5)
        st = loop.retained_status(broker.port, STATUS)
        check(st is not None and st.get("state") == "online", "retained online (got %s)" % st)
        time.sleep(1.0)
        broker.kill()
        time.sleep(1.0)  # ~25 samples with no broker
        broker.start()
        deadline = time.monotonic() + 3.0
        while plant.counters["connects"] < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        check(plant.counters["connects"] == 2, "reconnected by itself within 3 s of the restart")
        time.sleep(0.3)
        st = loop.retained_status(broker.port, STATUS)
        check(st is not None and st.get("state") == "online",
              "online again after the restart (got %s)" % st)
        runner.join(10)
        plant.close()
        s = plant.summary()
        print("  plant summary: %s" % s)
        check(s["connection_losses"] == 1, "one connection loss (%d)" % s["connection_losses"])
        check(s["offline_flushed"] >= 15,
              "%d kept measurements published after the reconnect" % s["offline_flushed"])
        check(s["samples"] == s["published"] + s["kept_offline"] + s["not_connected"] +
              s["publish_failed"] and s["not_connected"] == 0 and s["kept_offline"] == 0,
              "samples %d = published %d (none dropped, none left)" % (s["samples"],
                                                                       s["published"]))
        check(writes == [[0.0]], "only the safe command written without a server (%s)" %
              writes[:3])
        st = loop.retained_status(broker.port, STATUS)
        check(st is not None and st.get("state") == "offline",
              "close() left offline retained (got %s)" % st)

        proc = loop.start(["/usr/bin/python3", EXAMPLE,
                           "--broker", broker.uri, "--duration", "20"],
                          os.path.join(args.out, "plant.log"))
        deadline = time.monotonic() + 5.0
        st = None
        while time.monotonic() < deadline:
            st = loop.retained_status(broker.port, STATUS, timeout_s=0.5)
            if st and st.get("state") == "online":
                break
        check(st is not None and st.get("state") == "online", "example plant online")
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        time.sleep(0.5)
        st = loop.retained_status(broker.port, STATUS)
        check(st is not None and st.get("state") == "offline",
              "SIGKILL: the last will left offline retained (got %s)" % st)
    finally:
        if proc:
            loop.terminate(proc)
        broker.stop()
    return verdict(check)


if __name__ == "__main__":
    sys.exit(main())
