#!/usr/bin/env python3
"""``live_watch.py URL [--timeout S]``: a Foxglove WebSocket client for ``panda-bench run --live``, in a terminal.

Speaks the Foxglove WebSocket protocol as the Foxglove app does (subprotocol ``foxglove.sdk.v1``: serverInfo
and advertise as JSON, subscribe, binary message data and time), subscribes to every channel and keeps what
arrives until the server closes (the run's end) or ``--timeout``; then prints the channels, what came on each
(count, sim-time span, rate) and the last /tf frame. test_live and bench_live use :func:`watch` as their client.
Needs ``websockets`` (the test extra).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import struct
import sys
from dataclasses import dataclass, field

SUBPROTOCOL = "foxglove.sdk.v1"


@dataclass
class Watched:
    """What one client received: channels as advertised, (log time, payload) per topic, broadcast times."""

    server_info: dict = field(default_factory=dict)
    channels: dict[int, dict] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    times: list[int] = field(default_factory=list)


async def watch_async(url: str, timeout: float, on_subscribed=None) -> Watched:
    import websockets  # lazy: the test extra's client library

    watched = Watched()
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        topics: dict[int, str] = {}
        try:
            async with asyncio.timeout(timeout):
                async for frame in ws:
                    if isinstance(frame, str):
                        msg = json.loads(frame)
                        if msg["op"] == "serverInfo":
                            watched.server_info = msg
                        elif msg["op"] == "advertise":
                            subs = []
                            for ch in msg["channels"]:
                                watched.channels[ch["id"]] = ch
                                topics[ch["id"]] = ch["topic"]
                                subs.append({"id": ch["id"], "channelId": ch["id"]})  # subscription id = channel id
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                            if on_subscribed is not None:
                                on_subscribed()
                    elif frame[0] == 0x01:  # message data: subscription id, log time, payload
                        sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                        watched.messages.setdefault(topics[sub_id], []).append((log_time, bytes(frame[13:])))
                    elif frame[0] == 0x02:  # time
                        watched.times.append(struct.unpack_from("<Q", frame, 1)[0])
        except websockets.ConnectionClosed:
            pass  # the run is over: the server stopped
        except TimeoutError:
            pass
    return watched


def watch(url: str, timeout: float = 600.0, on_subscribed=None) -> Watched:
    """Connect to ``url``, subscribe to every channel, return what arrived until the server closed."""
    return asyncio.run(watch_async(url, timeout, on_subscribed))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("url", help="the live: ws://… URL panda-bench run --live printed")
    parser.add_argument("--timeout", type=float, default=600.0, help="stop after this many seconds (default 600)")
    args = parser.parse_args(argv)
    try:
        watched = watch(args.url, args.timeout)
    except OSError as exc:
        print(f"live_watch: cannot connect to {args.url}: {exc}", file=sys.stderr)
        return 2
    print(f"server: {watched.server_info.get('name')} capabilities {watched.server_info.get('capabilities')}")
    for ch in sorted(watched.channels.values(), key=lambda c: c["topic"]):
        got = watched.messages.get(ch["topic"], [])
        span = (got[-1][0] - got[0][0]) * 1e-9 if len(got) > 1 else 0.0
        rate = f"{(len(got) - 1) / span:6.1f} Hz of sim time" if span > 0 else ""
        first = f"{got[0][0] * 1e-9:7.3f}" if got else "      -"
        last = f"{got[-1][0] * 1e-9:7.3f}" if got else "      -"
        print(f"  {ch['topic']:22s} {ch['schemaName']:38s} {len(got):6d} messages, t {first} .. {last} s {rate}")
    if watched.messages.get("/tf"):
        from rosbags.typesys import Stores, get_typestore  # lazy: only to show the last frame

        stamp, data = watched.messages["/tf"][-1]
        tf = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(data, "tf2_msgs/msg/TFMessage")
        print(f"last /tf frame, t = {stamp * 1e-9:.3f} s:")
        for t in tf.transforms:
            p, r = t.transform.translation, t.transform.rotation
            print(f"  {t.header.frame_id:12s} -> {t.child_frame_id:12s} xyz ({p.x:+.4f}, {p.y:+.4f}, {p.z:+.4f})  "
                  f"xyzw ({r.x:+.4f}, {r.y:+.4f}, {r.z:+.4f}, {r.w:+.4f})")
    if watched.times:
        print(f"sim time broadcast: {len(watched.times)} times, last {watched.times[-1] * 1e-9:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
