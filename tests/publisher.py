"""A test publisher process: `python tests/publisher.py ENDPOINT N` publishes N messages on several topics
(link events, schedules, camera frames) after waiting for a named subscriber to be alive."""
import sys
import time

from swarmlight.bus import Bus, BusConfig

endpoint, n = sys.argv[1], int(sys.argv[2])
wait_for = sys.argv[3].split(",") if len(sys.argv) > 3 else []
with Bus(BusConfig(connect=[endpoint], multicast=False, lossless=True), "pub") as bus:
    bus.announce("pub")
    missing = bus.wait_for(wait_for, 20)
    if missing:
        sys.exit(f"never saw {missing}")
    time.sleep(0.3)
    for i in range(n):
        bus.put("swarm/protocol/link", {"stamp_ns": 1000 * i, "robot": i % 7, "command_id": f"c{i}",
                                        "event": "sent", "attempt": 1, "expected": None, "seen": None, "reason": None})
        bus.put("swarm/protocol/schedule", {"stamp_ns": 1000 * i, "based_on_stamp_ns": 1000 * i, "horizon_frame": 2 * i,
                                            "entries": [{"robot": 1, "first_frame": 2 * i, "frames_per_bit": 1,
                                                         "bits": [1, 0, 1], "kind": "packet", "command_id": f"c{i}"}]})
        if i % 10 == 0:
            bus.put("swarm/capture/frame", {"stamp_ns": 1000 * i, "frame_index": i, "width": 64, "height": 48,
                                            "encoding": "mono8", "data": bytes([i % 256]) * (64 * 48)})
    time.sleep(0.5)
print("published", n)
