"""QUIC clients without a certificate, against a Zenoh QUIC listener: the attacks of
tests/stall.rs, made with aioquic (a QUIC stack the rig did not write).

    quic_stall.py half-open HOST PORT N   N connections that each send their first
                                          flight (the Initial packet) and then nothing
    quic_stall.py no-cert HOST PORT N     rounds of N handshakes at once, each without
                                          a client certificate, until killed

Each prints one line per step on stdout ("half-open: N sent, M answered"; "no-cert:
round K: N started", then "no-cert: round K: L linked, H handshaken then refused, F
failed"), so the test knows the attack is under way and what it got.
"""

import asyncio
import socket
import ssl
import sys
import time

from aioquic.asyncio import connect
from aioquic.quic.configuration import QuicConfiguration
from aioquic.quic.connection import QuicConnection

# Zenoh's QUIC ALPN protocols (zenoh-link-commons, quic/utils.rs).
ALPN = ["zenoh-ms-mr", "zenoh-ms", "zenoh-mr", "zenoh", "hq-29"]


def configuration():
    c = QuicConfiguration(is_client=True, alpn_protocols=ALPN)
    c.verify_mode = ssl.CERT_NONE
    c.server_name = "router"
    return c


def half_open(host, port, n):
    held = []
    for _ in range(n):
        conn = QuicConnection(configuration=configuration())
        conn.connect((host, port), now=time.time())
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("0.0.0.0", 0))
        for data, addr in conn.datagrams_to_send(now=time.time()):
            s.sendto(data, (host, port))
        held.append((conn, s))
    # The server's first answer is read (it took the Initial and began a handshake),
    # and then nothing more: its handshake goes unanswered.
    answered = 0
    for _, s in held:
        s.settimeout(5)
        try:
            s.recv(65536)
            answered += 1
        except OSError:
            pass
    print(f"half-open: {n} sent, {answered} answered", flush=True)
    while True:
        time.sleep(3600)


async def one_without_certificate(host, port):
    """'linked' (a ping answered), 'handshaken' (the server finished its side of the
    handshake and then refused the client) or 'failed'."""
    handshaken = False
    try:
        async with connect(host, port, configuration=configuration(), wait_connected=True) as client:
            handshaken = True
            await asyncio.wait_for(client.ping(), 5)
            return "linked"
    except Exception:
        return "handshaken" if handshaken else "failed"


async def no_certificate(host, port, n):
    k = 0
    while True:
        k += 1
        tries = [asyncio.wait_for(one_without_certificate(host, port), 10) for _ in range(n)]
        print(f"no-cert: round {k}: {n} started", flush=True)
        results = await asyncio.gather(*tries, return_exceptions=True)
        linked = sum(1 for r in results if r == "linked")
        handshaken = sum(1 for r in results if r == "handshaken")
        print(f"no-cert: round {k}: {linked} linked, {handshaken} handshaken then refused, "
              f"{n - linked - handshaken} failed", flush=True)


def main():
    mode, host, port, n = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    if mode == "half-open":
        half_open(host, port, n)
    elif mode == "no-cert":
        asyncio.run(no_certificate(host, port, n))
    else:
        sys.exit(f"unknown mode {mode}")


if __name__ == "__main__":
    main()
