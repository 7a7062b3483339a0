"""Two simulated drives of a protocol that answers every frame (mit, moteus) and a
recorder, on one python-can virtual channel: the streamer's production path in-process."""

import itertools
import threading
import time

import can

_channels = itertools.count()


class SimRig:
    """``driver_class`` at nodes 1 and 2 (``drivers``: {node: its own keyword arguments}),
    the watchdog off, and ``bus`` for the streamer."""

    def __init__(self, playback, driver_class, drivers=None):
        self.channel = f"simrig{next(_channels)}"
        self.recorder = can.Bus(interface="virtual", channel=self.channel)
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self.stop = threading.Event()
        self.results, self.threads, self.buses = {}, [], []
        for node in (1, 2):
            bus = can.Bus(interface="virtual", channel=self.channel)
            self.buses.append(bus)
            kw = (drivers or {}).get(node, {})
            d = driver_class(bus, node, rate_hz=playback.rate_hz, watchdog_timeout=None, **kw)
            t = threading.Thread(target=self._run, args=(node, d, bus), daemon=True)
            t.start()
            self.threads.append(t)

    def streamer_sends(self) -> list:
        """The list every frame the streamer sends on ``bus`` is appended to, from now."""
        mine, send = [], self.bus.send

        def recording(msg, timeout=None):
            mine.append(msg)
            send(msg, timeout)

        self.bus.send = recording
        return mine

    def interrupt(self, streamer, frame_id: int, count: int) -> None:
        """SIGINT's handler, in the streamer's thread between two ticks: the stop is asked
        for as the ``count``-th frame on ``frame_id`` (0: the first) goes out."""
        sent, seen = self.bus.send, itertools.count()

        def send(msg, timeout=None):
            if msg.arbitration_id == frame_id and next(seen) == count:
                streamer.request_stop("SIGINT", interrupted=True)
            sent(msg, timeout)

        self.bus.send = send

    def _run(self, node, d, bus):
        self.results[node] = d.run(stop=self.stop, timeout=60)
        bus.shutdown()

    def close(self):
        """Once every drive has handled each frame sent to it (its queue is empty: not a
        wall-clock margin), stops them and returns the recorder's frames."""
        end = time.monotonic() + 30  # a bound for a drive that never reads, not a margin
        while any(not b.queue.empty() for b in self.buses) and time.monotonic() < end:
            time.sleep(0.005)
        self.stop.set()  # a drive reads stop only once it has handled the frame in hand
        for t in self.threads:
            t.join(timeout=30)
        frames = []
        while (msg := self.recorder.recv(0)) is not None:
            frames.append(msg)
        self.recorder.shutdown()
        self.bus.shutdown()
        return frames
