"""Live stream benchmark, loopback only (127.0.0.1), bounded and self-stopping.

1. Load: a real 38-joint CMU walk (120 fps) streamed at 120 Hz for ``--seconds`` (60 by
   default) to a receiver in another process; reports loss and sender-to-receiver latency
   (capture timestamp taken from the monotonic clock just before ``Streamer.send``, so the
   latency includes building the record, encoding and the socket). Targets: no loss,
   p99 <= 2 ms.
2. Sender cost with nobody listening (ICMP refusals swallowed): median and p99 per
   ``Streamer.send`` for the own binary format and VMC. Target: <= 50 us per frame.

    .venv/bin/python benchmarks/stream.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing
import os
import socket
import sys
import time
from pathlib import Path

import numpy as np
from physcap.exporters import bvh

from physcap.stream.protocol import FrameMessage
from physcap.stream.transport import Receiver, Streamer
from physcap.stream.vmc import CMU_BONES, CMU_TPOSE, VmcMapping

CMU_WALK = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mocap" / "cmu" / "02_01.bvh"
RATE = 120.0


def out(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def receive(port: int, seconds: float, ready: multiprocessing.Event, results: multiprocessing.Queue) -> None:
    """Child process: receive until the sender says it is done (or a hard deadline), then report."""
    latencies = []
    with Receiver(port) as receiver:
        ready.set()
        deadline = time.perf_counter() + seconds + 10.0
        while time.perf_counter() < deadline:
            for message in receiver.receive(0.2):
                if isinstance(message, FrameMessage):
                    latencies.append(time.perf_counter() - message.pose.t)
            if receiver.stats.frames >= int(seconds * RATE):
                break
        stats = receiver.stats
        results.put((np.array(latencies), stats.frames, stats.lost, stats.ignored, stats.skeletons))


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def load_test(clip, seconds: float) -> None:
    port = free_port()
    ready, results = multiprocessing.Event(), multiprocessing.Queue()
    child = multiprocessing.Process(target=receive, args=(port, seconds, ready, results), daemon=True)
    child.start()
    ready.wait(10.0)
    n = int(seconds * RATE)
    costs, cpu = np.zeros(n), np.zeros(n)
    with Streamer(clip.skeleton, "127.0.0.1", port) as streamer:
        start = time.perf_counter()
        for k in range(n):
            delay = start + k / RATE - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            i = k % clip.n_frames
            c, t = time.thread_time(), time.perf_counter()
            streamer.send(t, k, clip.root_positions[i], clip.rotations[i], contacts=None)
            costs[k], cpu[k] = time.perf_counter() - t, time.thread_time() - c
        elapsed = time.perf_counter() - start
    latencies, frames, lost, ignored, skeletons = results.get(timeout=seconds + 20.0)
    child.join(5.0)
    ms = latencies * 1e3
    out(
        f"load: {n} frames of {len(clip.skeleton.names)} joints in {elapsed:.1f} s ({n / elapsed:.1f} Hz), "
        f"{len(streamer_bytes(clip))} bytes per frame datagram"
    )
    out(
        f"  received {frames}, lost {lost} ({100.0 * lost / max(n, 1):.3f} %), sender drops "
        f"{streamer.stats.dropped}, ignored {ignored}, skeleton messages {skeletons}   [target: no loss]"
    )
    out(
        f"  latency ms: median {np.median(ms):.3f}  p90 {np.percentile(ms, 90):.3f}  p99 "
        f"{np.percentile(ms, 99):.3f}  max {ms.max():.3f}   [target p99 <= 2 ms; p99/target "
        f"{np.percentile(ms, 99) / 2.0:.2f}]"
    )
    out(
        f"  sender cost us: wall median {np.median(costs) * 1e6:.1f}  "
        f"p99 {np.percentile(costs, 99) * 1e6:.1f}; "
        f"CPU median {np.median(cpu) * 1e6:.1f}  p99 {np.percentile(cpu, 99) * 1e6:.1f} (wall minus CPU: "
        f"time the sender waited for a core)"
    )


def streamer_bytes(clip) -> bytes:
    from physcap.stream import protocol

    return protocol.encode_frame(protocol.StreamPose.from_clip(clip, 0), 0, 0)


def sender_cost(clip, fmt: str, frames: int = 20000) -> None:
    mapping = VmcMapping(clip.skeleton, CMU_BONES, CMU_TPOSE) if fmt == "vmc" else None
    costs, cpu = np.zeros(frames), np.zeros(frames)
    with Streamer(clip.skeleton, "127.0.0.1", free_port(), fmt, vmc_mapping=mapping) as streamer:
        for k in range(frames):
            i = k % clip.n_frames
            c, t = time.thread_time(), time.perf_counter()
            streamer.send(clip.times[i], k, clip.root_positions[i], clip.rotations[i], contacts=None)
            costs[k], cpu[k] = time.perf_counter() - t, time.thread_time() - c
    us, cpu_us = costs * 1e6, cpu * 1e6
    stats = streamer.stats
    out(
        f"no receiver, {fmt}: {frames} frames, wall median {np.median(us):.1f} us  "
        f"p99 {np.percentile(us, 99):.1f} us, "
        f"CPU median {np.median(cpu_us):.1f} us per send   [target <= 50 us; median/target "
        f"{np.median(us) / 50:.2f}]   (sent {stats.datagrams}, refused {stats.refused}, full {stats.full}, "
        f"failed {stats.failed})"
    )


def main() -> None:
    logging.getLogger("physcap.stream.transport").setLevel(logging.ERROR)  # the expected "nobody listens"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the 120 Hz load test")
    args = parser.parse_args()
    clip = bvh.loads(CMU_WALK.read_text(), metres_per_unit=0.056444)
    out(
        "load average (1, 5, 15 min) before: "
        + " ".join(f"{x:.2f}" for x in os.getloadavg())
        + f" on {os.cpu_count()} cores"
    )
    load_test(clip, args.seconds)
    sender_cost(clip, "own")
    sender_cost(clip, "vmc")
    out("load average after: " + " ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
