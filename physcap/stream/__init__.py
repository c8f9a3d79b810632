"""Live UDP stream of poses: the physcap protocol (``protocol``), VMC/OSC (``vmc``), and the
sender and receiver sockets (``transport``). ``docs/stream-protocol.md`` specifies the wire."""
