"""The emulated camera's own latency: from the world's exposure (each part's X-Timestamp, wall time) to the JPEG's
arrival at a client of the stream, over N frames. Run beside `swarmlight emulate` (and `up`, to see it under the
base station's load):

    .venv/bin/python tools/camera_latency.py http://127.0.0.1:PORT/camera.mjpg --frames 300

Prints the median, p95 and max in ms, and the frames that came without a stamp.
"""
from __future__ import annotations

import argparse
import time
import urllib.request


def parts(url: str, timeout_s: float = 5.0):
    """(arrival wall ns, X-Timestamp s or None, JPEG bytes) of each part of a multipart MJPEG stream."""
    with urllib.request.urlopen(url, timeout=timeout_s) as r:
        while True:
            line = r.readline()
            if not line:
                return
            if not line.startswith(b"--"):
                continue
            headers = {}
            while (h := r.readline().strip()):
                k, _, v = h.decode("latin-1").partition(":")
                headers[k.strip().lower()] = v.strip()
            body = r.read(int(headers.get("content-length", "0")))
            stamp = headers.get("x-timestamp")
            yield time.time_ns(), float(stamp) if stamp else None, body


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("url")
    p.add_argument("--frames", type=int, default=300)
    a = p.parse_args(argv)
    lat, unstamped = [], 0
    for i, (arrived, stamp, _) in enumerate(parts(a.url)):
        if i >= a.frames:
            break
        if stamp is None:
            unstamped += 1
        else:
            lat.append((arrived / 1e9 - stamp) * 1e3)
    if not lat:
        print(f"no stamped frames ({unstamped} without X-Timestamp)")
        return 1
    lat.sort()
    print(f"{len(lat)} frames: exposure -> arrival median {lat[len(lat) // 2]:.1f} ms, p95 "
          f"{lat[int(0.95 * (len(lat) - 1))]:.1f}, max {lat[-1]:.1f} ({unstamped} without X-Timestamp)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
