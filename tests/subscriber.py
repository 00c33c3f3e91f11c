"""A test subscriber process: validates every typed topic at the bus boundary, prints JSON counts on SIGTERM."""
import json
import sys
from collections import Counter

from swarmlight.bus import Bus, BusConfig
from swarmlight.messages import TOPICS
from swarmlight.service import Stop

endpoint = sys.argv[1]
stop = Stop().install()
good = Counter()
with Bus(BusConfig(connect=[endpoint], multicast=False), "sub") as bus:
    for t in TOPICS:
        bus.subscribe(t, lambda topic, msg: good.update([topic]))
    bus.announce("sub")
    while not stop:
        stop.wait(0.1)
    print(json.dumps({"good": dict(good), "rejected": dict(bus.rejected)}))
