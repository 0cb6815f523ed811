"""The live view: the log's channels, decimated, on a Foxglove WebSocket server (127.0.0.1).

`open_live(port)` starts the foxglove SDK's server; `attach(recorder)` taps the recorder: every
channel the recorder writes is advertised with the same schema and encoding, and each channel's
messages are forwarded at most ``[live] rate_hz`` per second of log time
(tools/foxglove/foxglove.toml).
The tap hands bytes to the SDK, whose server thread does the network I/O: in `wheelleg deploy`
the recorder writes in the cycle's slack, so the live view is outside the real-time path too.

A run waits up to ``wait_for_client_s`` for a viewer to subscribe (a simulation may otherwise be
over before Foxglove connects); a channel a viewer subscribes to later gets its latest message at
once, and at the end the server lingers ``linger_s`` so late subscribers still get one.

Known SDK behaviour (foxglove-sdk 0.30): a channel created while a viewer is connected is
advertised a moment before the server accepts subscriptions to it; a client that subscribes at
once gets the status "Unknown channel ID" and must subscribe again.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

import foxglove

from tools.errors import UsageError
from tools.foxglove.view_config import ViewConfig, load_view_config


class LiveView:
    """A Foxglove WebSocket server fed from a recorder's tap (see the module docstring)."""

    def __init__(self, port: int, config: ViewConfig | None = None) -> None:
        self.cfg = config or load_view_config()
        self.step_ns = round(1e9 / self.cfg.live_rate_hz)
        self._ctx = foxglove.Context()
        self._lock = threading.Lock()
        self._subscribed = threading.Event()
        self._resend: set[int] = set()  # SDK channel ids a client just subscribed to
        self._channels: dict[int, Any] = {}  # recorder channel id -> SDK channel
        self._by_sdk: dict[int, int] = {}
        self._due: dict[int, int] = {}
        self._latest: dict[int, tuple[int, bytes]] = {}
        self._subs: set[int] = set()
        try:
            self.server = foxglove.start_server(
                name="wheelleg", host="127.0.0.1", port=port, context=self._ctx,
                server_listener=self,
            )
        except Exception as e:  # the SDK reports a busy port as a RuntimeError
            raise UsageError(f"--live-port {port}: cannot serve: {e}") from None
        self.port = self.server.port

    # -- ServerListener (called from the server's thread) ----------------------------------
    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self._resend.add(channel.id)
            self._subs.add(channel.id)
        self._subscribed.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self._lock:
            self._subs.discard(channel.id)

    # -- the recorder's tap -----------------------------------------------------------------
    def declare(self, cid: int, meta: Any) -> None:
        schema = foxglove.Schema(name=meta.schema_name, encoding=meta.schema_encoding,
                                 data=meta.schema_data)
        ch = foxglove.Channel(meta.topic, schema=schema, message_encoding=meta.message_encoding,
                              context=self._ctx)
        self._channels[cid] = ch
        self._by_sdk[ch.id()] = cid
        self._due[cid] = 0

    def tap(self, cid: int, log_time: int, data: bytes) -> None:
        self._latest[cid] = (log_time, data)
        if self._resend:
            self._flush_resend()
        if log_time >= self._due[cid]:
            self._due[cid] = log_time + self.step_ns
            self._channels[cid].log(data, log_time=log_time)

    def _flush_resend(self) -> None:
        with self._lock:
            ids, self._resend = self._resend, set()
        later = set()
        for sdk_id in ids:
            cid = self._by_sdk.get(sdk_id)
            if cid is None or cid not in self._latest:
                continue
            ch = self._channels[cid]
            if not ch.has_sinks():  # the listener hears of a subscription before it is live
                later.add(sdk_id)
                continue
            t, data = self._latest[cid]
            ch.log(data, log_time=t)
        if later:
            with self._lock:
                self._resend |= later

    def wait_for_client(self) -> bool:
        """Block until a viewer subscribes (or the configured wait ends); True if one did."""
        if self.cfg.wait_for_client_s <= 0:
            return False
        print(f"live: waiting up to {self.cfg.wait_for_client_s:g} s for a Foxglove client on "
              f"ws://127.0.0.1:{self.port}", file=sys.stderr)
        return self._subscribed.wait(self.cfg.wait_for_client_s)

    def attach(self, recorder: Any) -> None:
        """Serve what `recorder` writes: its channels now, later ones when they appear."""
        known: set[int] = set()

        def tap(cid: int, log_time: int, data: bytes) -> None:
            if cid not in known:
                known.add(cid)
                self.declare(cid, recorder.channel_meta[cid])
            self.tap(cid, log_time, data)

        for cid, meta in enumerate(recorder.channel_meta):
            if meta is not None:
                known.add(cid)
                self.declare(cid, meta)
        recorder.add_tap(tap)

    def close(self) -> None:
        """Serve late subscribers their channels' last messages for a while, then stop."""
        end = time.monotonic() + (self.cfg.linger_s if self._subscribed.is_set() else 0.0)
        while time.monotonic() < end:
            self._flush_resend()
            time.sleep(0.02)
        self._flush_resend()
        self.server.stop()


def open_live(port: int | None) -> LiveView | None:
    """Start the live view's server on `port` (None: no live view). Before the log file is
    created, so a busy port leaves nothing behind; then `attach` it to the recorder."""
    return None if port is None else LiveView(port)
