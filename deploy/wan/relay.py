#!/usr/bin/env python3
"""A TCP relay that adds a fixed delay each way and counts the bytes.

deploy/wan/bench puts it between workers on a shaped docker network and a
param-server on this host's loopback: this kernel has no netem, so the relay
is the delay. Every chunk read is written `--delay-ms` after it arrived (a
queue per direction, so the delay adds latency, not a cap on throughput).
The byte counts (`down`: server to workers, `up`: workers to server) are
written to `--stats` as JSON twice a second.
"""
import argparse
import asyncio
import json
import os
import time

counts = {"down": 0, "up": 0}


async def pump(reader, writer, key, delay):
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
            writer.write(data)
            counts[key] += len(data)
            await writer.drain()

    await asyncio.gather(read(), write(), return_exceptions=True)


async def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--listen", required=True, help="HOST:PORT to accept workers on")
    p.add_argument("--to", required=True, help="HOST:PORT of the server")
    p.add_argument("--delay-ms", type=float, default=1.0)
    p.add_argument("--stats", required=True, help="file the byte counts go to")
    a = p.parse_args()
    lh, lp = a.listen.rsplit(":", 1)
    th, tp = a.to.rsplit(":", 1)
    delay = a.delay_ms / 1000.0

    async def handle(r, w):
        try:
            sr, sw = await asyncio.open_connection(th, int(tp))
        except OSError:
            w.close()
            return
        await asyncio.gather(pump(r, sw, "up", delay), pump(sr, w, "down", delay))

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
