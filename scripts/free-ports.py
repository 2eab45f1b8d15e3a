#!/usr/bin/env python3
"""Prints N free loopback TCP ports on one line (bound together, then released): for the scripts
that start servers of their own (regions-walkthrough.sh, region-bus-bytes.sh). A port taken in
between makes that script's server fail to start, not hang."""
import socket
import sys

n = int(sys.argv[1]) if len(sys.argv) > 1 else 1
socks = [socket.socket() for _ in range(n)]
for s in socks:
    s.bind(("127.0.0.1", 0))
print(" ".join(str(s.getsockname()[1]) for s in socks))
for s in socks:
    s.close()
