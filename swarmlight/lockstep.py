"""What a lockstep core shares: the latest input stamp answered again.

The lockstep loop heals a stall (a message lost to a restart, or a machine so loaded that nothing moved for the
arena's stall_s) by sending its latest camera frame again. A core that sees its latest stamp again answers with
exactly what it answered before (the answer may be what was lost), and ignores anything older. Simulated time
only moves forward, so `swarmlight diff` can leave such re-sent messages out (compare.without_resends)."""
from __future__ import annotations


class LatestAnswer:
    def __init__(self) -> None:
        self.stamp: int | None = None
        self.out: list = []

    def again(self, stamp: int) -> list | None:
        """What to answer an input stamped `stamp` that was answered already (the same as before if it is the
        latest, nothing if older), or None for a new stamp."""
        if self.stamp is None or stamp > self.stamp:
            return None
        return list(self.out) if stamp == self.stamp else []

    def answered(self, stamp: int, out: list) -> list:
        self.stamp, self.out = stamp, list(out)
        return out
