"""Stream a capture live to a VMC receiver (VSeeFace, a VRM avatar in Unity) and count what arrives.

    python examples/stream_to_vmc.py [SOURCE] [--frames N]

A python-osc server on a free local port stands in for the receiver: the capture streams the
VMC protocol's OSC messages to it (/VMC/Ext/Root/Pos, /VMC/Ext/Bone/Pos per bone), paced at the
source's frame rate as a camera would be, and the script prints how many bundles of each address
it received. Point --stream at a real receiver (e.g. 127.0.0.1:39539) with `physcap capture`.
"""

from __future__ import annotations

import argparse
import threading
from collections import Counter
from pathlib import Path

from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import ThreadingOSCUDPServer

from physcap.capture import CaptureOptions, capture

SAMPLE = Path(__file__).resolve().parents[1] / "assets" / "samples" / "cmu_09_12_keypoints.npz"


def main(argv: list[str] | None = None) -> Counter[str]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", nargs="?", type=Path, default=SAMPLE)
    parser.add_argument("--frames", type=int, default=60, help="frames to stream")
    args = parser.parse_args(argv)
    received: Counter[str] = Counter()
    lock = threading.Lock()

    def count(address: str, *_: object) -> None:
        with lock:
            received[address] += 1

    dispatcher = Dispatcher()
    dispatcher.set_default_handler(count)
    server = ThreadingOSCUDPServer(("127.0.0.1", 0), dispatcher)
    listening = threading.Thread(target=server.serve_forever, daemon=True)
    listening.start()
    try:
        host, port = server.server_address
        options = CaptureOptions(
            stream=f"{host}:{port}", stream_format="vmc", live=True, max_frames=args.frames
        )
        result = capture(str(args.source), options)
    finally:
        server.shutdown()
        server.server_close()
    print(f"sent {result.report['stream']['frames']} frames; received:")
    for address, n in sorted(received.items()):
        print(f"  {address}: {n}")
    return received


if __name__ == "__main__":
    main()
