#!/usr/bin/env python3
"""A TCP relay that adds a fixed delay each way, caps each direction's rate,
and counts the bytes.

deploy/wan/bench puts it between workers on a shaped docker network and a
param-server on this host's loopback: this kernel has neither netem nor ifb,
so the relay is the delay, and the cap on the gradients' way up (tc on the
bridge shapes only what leaves the host toward the containers). Every chunk
read is written `--delay-ms` after it arrived (a queue per connection and
direction, so the delay adds latency, not a cap on throughput). With
`--rate-mbit R`, every direction is a link of R Mbit/s shared by all
connections: a chunk of n bytes holds the link for 8n/R µs after the chunks
before it, as a serialising link would, with a burst of 256 KiB (as the
bench's tbf). The byte counts (`down`: server to
workers, `up`: workers to server) are written to `--stats` as JSON twice a
second.
"""
import argparse
import asyncio
import json
import os
import signal
import time

counts = {"down": 0, "up": 0}


class Link:
    """One direction of a link of `rate` bytes/s, shared by every connection
    (None: no cap), with a burst of `burst` bytes as tc's tbf has: a chunk
    waits only for what the link owes beyond the burst, so the timer's
    overshoot on short sleeps does not lower the rate."""

    def __init__(self, rate, burst=256 * 1024):
        self.rate = rate
        self.burst = burst
        self.free_at = 0.0

    async def send(self, n):
        if self.rate is None:
            return
        now = time.monotonic()
        self.free_at = max(now, self.free_at) + n / self.rate
        # the chunk's last byte leaves at free_at; the burst may run ahead
        wait = self.free_at - now - self.burst / self.rate
        if wait > 0:
            await asyncio.sleep(wait)


async def pump(reader, writer, key, delay, link):
    queue = asyncio.Queue()

    async def read():
        while True:
            data = await reader.read(1 << 18)
            await queue.put((time.monotonic(), data))
            if not data:
                return

    async def write():
        while True:
            t, data = await queue.get()
            if not data:
                writer.close()
                return
            wait = t + delay - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            await link.send(len(data))
            writer.write(data)
            counts[key] += len(data)
            await writer.drain()

    await asyncio.gather(read(), write(), return_exceptions=True)


async def main():
    # stopped by its script: end at once, without asyncio's complaints about
    # the connections still open
    signal.signal(signal.SIGTERM, lambda *_: os._exit(0))
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--listen", required=True, help="HOST:PORT to accept workers on")
    p.add_argument("--to", required=True, help="HOST:PORT of the server")
    p.add_argument("--delay-ms", type=float, default=1.0)
    p.add_argument("--rate-mbit", type=float, default=None,
                   help="cap each direction at this many Mbit/s (default: no cap)")
    p.add_argument("--stats", required=True, help="file the byte counts go to")
    a = p.parse_args()
    lh, lp = a.listen.rsplit(":", 1)
    th, tp = a.to.rsplit(":", 1)
    delay = a.delay_ms / 1000.0
    rate = None if a.rate_mbit is None else a.rate_mbit * 1e6 / 8
    links = {"up": Link(rate), "down": Link(rate)}

    async def handle(r, w):
        try:
            sr, sw = await asyncio.open_connection(th, int(tp))
        except OSError:
            w.close()
            return
        await asyncio.gather(pump(r, sw, "up", delay, links["up"]),
                             pump(sr, w, "down", delay, links["down"]))

    server = await asyncio.start_server(handle, lh, int(lp))

    async def stats():
        while True:
            tmp = a.stats + ".tmp"
            with open(tmp, "w") as f:
                json.dump({"t": time.monotonic(), **counts}, f)
            os.replace(tmp, a.stats)
            await asyncio.sleep(0.5)

    async with server:
        await asyncio.gather(server.serve_forever(), stats())


if __name__ == "__main__":
    asyncio.run(main())
