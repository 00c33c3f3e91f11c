"""Several detect workers sharing the camera frames over zenoh: 1 vs N `swarmlight service detect --worker K/N`
processes fed the same frames by this process, and the throughput (frames answered a second, wall clock) and
latency (frame published -> its detections received) each count sustains on this machine.

The frames are the scaling section's scene (services.detect.synth, moving tags), raw bgr8 as `swarmlight service
capture` publishes them by default, on a lossless bus (every frame answered: the lockstep mode); this process is
the camera and the zenoh router. It keeps at most `window` frames a worker in flight (a camera cannot run ahead
of the detections without frames being skipped), so the figure is the rate the workers sustain, not a queue
filling. OpenCV and numpy's BLAS run single-threaded in each worker (OPENCV_FOR_THREADS_NUM=1,
OPENBLAS_NUM_THREADS=1), so N workers use N cores at most.
"""
from __future__ import annotations

import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from swarmlight.frames import decode_frame, encode_frame
from swarmlight.bus import Bus, BusConfig

from .common import CAMERA_PERIOD_MS, scene
from .. import topics

ROOT = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scene_frames(sc, encoding: str) -> list[dict]:
    """The scene's camera frames in this encoding (bgr8 as they are; jpeg re-encoded once, quality 90)."""
    if encoding == "bgr8":
        return list(sc.messages)
    return [encode_frame(decode_frame(m), 0, k, encoding) for k, m in enumerate(sc.messages)]


def process_cpu_s(pid: int) -> float:
    """utime + stime of a process (Linux /proc), seconds."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_workers(n_workers: int, n_tags: int, size: tuple[int, int], frames: int, warm: int = 4, window: int = 2,
                sets: list[str] | None = None, encoding: str = "bgr8", start_timeout_s: float = 90.0,
                stall_s: float = 10.0) -> dict:
    """n_workers detect processes on frames of n_tags at size: throughput and latency over `frames` frames
    after `warm` (the first full searches). A frame not answered while nothing else happens for stall_s is
    counted lost (`lost`: it should be none on a lossless bus) and the run goes on without it."""
    sc = scene(n_tags, size[0], size[1])
    msgs = scene_frames(sc, encoding)
    ep = f"tcp/127.0.0.1:{_free_port()}"
    answered: dict[int, float] = {}
    lock = threading.Lock()

    def on_det(topic: str, msg: dict) -> None:
        with lock:
            if msg["frame_index"] in answered:
                answered[-1 - msg["frame_index"]] = time.perf_counter()   # a second answer: counted below
            else:
                answered[msg["frame_index"]] = time.perf_counter()

    sets = ["detect.tracking=true", f"detect.dictionary={sc.dictionary}", *(sets or [])]
    env = dict(os.environ, OPENCV_FOR_THREADS_NUM="1", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               PYTHONUNBUFFERED="1")
    procs: list[subprocess.Popen] = []
    log = tempfile.TemporaryFile()                             # the workers' stderr, shown if one fails
    with Bus(BusConfig(mode="router", listen=[ep], multicast=False, lossless=True), "bench") as bus:
        bus.subscribe(topics.DETECT_MARKERS, on_det)
        try:
            for k in range(n_workers):
                argv = [sys.executable, "-m", "swarmlight.cli", "service", "detect", "--worker", f"{k}/{n_workers}",
                        "--lossless", "--mode", "peer", "--connect", ep, "--no-multicast"]
                for s in sets:
                    argv += ["--set", s]
                procs.append(subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                              stderr=log, start_new_session=True))
            deadline = time.monotonic() + start_timeout_s
            while sum(r["service"] == "detect" for r in bus.alive(0.3)) < n_workers:
                if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                    raise RuntimeError(f"bench workers: {n_workers} detect workers did not start")
                time.sleep(0.1)
            time.sleep(0.5)                                    # the subscriptions reach the router
            total = warm + frames
            published: dict[int, float] = {}
            lost: set[int] = set()

            def last_progress() -> float:
                with lock:
                    return max([published[max(published)]] + [v for i, v in answered.items() if i >= 0]) \
                        if published else time.perf_counter()
            t_start = None
            for k in range(total):
                while True:                                    # at most `window` frames a worker in flight
                    with lock:
                        done = sum(1 for i in answered if i >= 0)
                    if k - done - len(lost) < window * n_workers:
                        break
                    if any(p.poll() is not None for p in procs):
                        raise RuntimeError("bench workers: a detect worker stopped")
                    if time.perf_counter() - last_progress() > stall_s:   # an answer that will not come
                        lost.update(i for i in range(k) if i not in answered and i not in lost)
                    time.sleep(0.0005)
                if k == warm:        # time from the first timed frame, once every warm-up frame is answered
                    while sum(1 for i in list(answered) if 0 <= i < warm) + len(lost) < warm:
                        if time.perf_counter() - last_progress() > stall_s:
                            lost.update(i for i in range(warm) if i not in answered)
                        time.sleep(0.0005)
                    t_start = time.perf_counter()
                    cpu0 = [process_cpu_s(p.pid) for p in procs], time.process_time()
                published[k] = time.perf_counter()
                bus.put(topics.CAPTURE_FRAME, {**msgs[k % len(msgs)], "stamp_ns": int(round(k * 1e9 / 30.0)),
                                               "frame_index": k})
            while sum(1 for i in list(answered) if i >= 0) + len(lost) < total:
                if any(p.poll() is not None for p in procs):
                    raise RuntimeError("bench workers: a detect worker stopped")
                if time.perf_counter() - last_progress() > stall_s:
                    lost.update(i for i in range(total) if i not in answered)
                time.sleep(0.001)
            cpu1 = [process_cpu_s(p.pid) for p in procs], time.process_time()
            time.sleep(0.3)
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    log.seek(0)
    errors = log.read().decode(errors="replace")[-2000:]
    timed = [k for k in range(warm, total) if k in answered]
    t_end = max(answered[k] for k in timed)
    wall = t_end - t_start
    lat = sorted((answered[k] - published[k]) * 1e3 for k in timed)
    fps = len(timed) / wall
    return {"workers": n_workers, "encoding": encoding, "window": window, "markers": n_tags, "size": list(size),
            "frames": frames, "wall_s": round(wall, 3),
            "frames_per_s": round(fps, 2), "ms_per_frame": round(1e3 / fps, 2),
            "latency_ms": {"median": round(statistics.median(lat), 2), "p90": round(lat[int(0.9 * (len(lat) - 1))], 2),
                           "max": round(lat[-1], 2)},
            "answered_twice": sum(1 for i in answered if i < 0), "lost": sorted(lost),
            "worker_stderr": errors if lost else "",
            # CPU a timed frame: each worker (its own frames + receiving everyone's), and this process (the camera
            # publishing the frames and the router forwarding them to every worker)
            "worker_cpu_ms_per_frame": [round((b - a) * 1e3 / frames, 2) for a, b in zip(cpu0[0], cpu1[0])],
            "camera_router_cpu_ms_per_frame": round((cpu1[1] - cpu0[1]) * 1e3 / frames, 2),
            "keeps_up_camera": bool(1e3 / fps <= CAMERA_PERIOD_MS)}


def run(counts=(1, 2), n_tags: int = 256, size=(1920, 1080), frames: int = 60, sets: list[str] | None = None) -> dict:
    rows = [run_workers(n, n_tags, tuple(size), frames, sets=sets) for n in counts]
    one = rows[0]["frames_per_s"]
    for r in rows:
        r["speedup"] = round(r["frames_per_s"] / one, 2) if one else None
    return {"rows": rows, "cpus": os.cpu_count(), "camera_fps": round(1e3 / CAMERA_PERIOD_MS, 2)}


def print_table(w: dict) -> None:
    print(f"\nDetect workers over zenoh ({w['cpus']} CPUs; each worker single-threaded OpenCV; lossless, raw bgr8)")
    print(f"{'workers':>7} {'tags':>5} {'size':>9} {'frames':>6} {'wall s':>7} {'frames/s':>8} {'ms/frame':>8} "
          f"{'lat med':>7} {'lat p90':>7} {'speedup':>7} keeps up 30 fps | CPU ms a frame: workers, camera + router")
    for r in w["rows"]:
        print(f"{r['workers']:7d} {r['markers']:5d} {r['size'][0]:4d}x{r['size'][1]:<4d} {r['frames']:6d} "
              f"{r['wall_s']:7.2f} {r['frames_per_s']:8.2f} {r['ms_per_frame']:8.2f} {r['latency_ms']['median']:7.1f} "
              f"{r['latency_ms']['p90']:7.1f} {r['speedup']:7.2f} {'yes' if r['keeps_up_camera'] else 'no':>3} | "
              f"{r['worker_cpu_ms_per_frame']} {r['camera_router_cpu_ms_per_frame']}")
