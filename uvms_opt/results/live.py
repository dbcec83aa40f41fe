"""Live view of the runs of this process in the Foxglove app: :class:`LiveView`, a WebSocket
server of the official ``foxglove-sdk`` (Foxglove's WebSocket protocol) that forwards every
message the result logs of this process write (``--live`` of ``uvms-opt simulate``,
``compare`` and ``run``).

While a view is open it is the :attr:`RunLog.message_sink <uvms_opt.results.writer.RunLog>`
of the process: each message a :class:`~uvms_opt.results.writer.RunLog` writes is sent as
written, so a client sees what the file holds -- the same topics (``/state``, ``/effort``,
``/error``, ..., ``/tf``, ``/scene/*``, ``/robot_description``), each with the file's schema
name, schema bytes, schema encoding and message encoding (``jsonschema``/``json``, and
``protobuf`` for the typed ``/tf`` and ``/scene/*``), the same message bytes, stamped with the
same log time (the simulation or plan time, ns since t = 0, which the app shows as
1970-01-01T00:00:00Z).

* **Where**: bound to ``127.0.0.1`` by default, so that only this machine can connect; another
  host (e.g. ``0.0.0.0``) serves the network without authentication or TLS.
* **Sim time**: the server has the ``time`` capability and broadcasts each new log time, so
  the app's clock is the run's clock.
* **Latching**: when a client subscribes to a topic, the topic's last message is sent again, as
  a ROS 2 transient-local topic of depth 1 would be: the robot, the paths and the URDF are
  written once at the start of a run, usually before the app has subscribed.
* **One session per file**: when a log other than the previous one writes (``compare`` and
  ``run`` write one file per controller, ``run`` the plan first), the server starts a new
  session (the app clears what it holds, as the new file starts at t = 0 again) and
  advertises that file's channels anew as it writes them.
* **Waiting**: with ``wait_s`` > 0 the first message waits (at most ``wait_s`` s) until a
  client has subscribed to a topic, so that a short run is not over before the app connects.
* **Cost** (CPU per message, including the server's threads, on the 2-core development
  machine): about 1 us more than the file alone without a client, about 5 us with one (a
  42-float message costs the file about 5 us once encoded); nothing when no view is open.  A
  client too slow to take the messages loses the oldest ones first (at most :data:`BACKLOG`
  queued per client); the file always holds everything.
* **Known limit** (foxglove-sdk 0.30): the server sends a channel's advertisement before it
  records the channel for the client, so a client answering while the server's thread is
  descheduled (a loaded machine) is refused once ("Unknown channel ID"); subscribing again
  (reconnecting, in the app) gets the topic and its last message.

Example
-------
>>> with LiveView() as view:                                          # doctest: +SKIP
...     print(view.url)                  # ws://127.0.0.1:8765: open it in Foxglove
...     simulate(problem, out="run.mcap")   # the run's messages go to the app as written
"""
from __future__ import annotations

import threading
import time
from typing import Any

from uvms_opt.errors import UVMSError
from uvms_opt.results.writer import Channel, RunLog

DEFAULT_HOST = "127.0.0.1"  #: only this machine can connect
DEFAULT_PORT = 8765  #: the Foxglove app's default for a Foxglove WebSocket connection
BACKLOG = 4096  #: messages queued per client before the oldest are dropped
_WAIT_POLL_S = 0.05  # the wait for a client is cut into short waits, so that Ctrl-C ends it at once
#: s, how long :meth:`LiveView.stop` leaves a subscribed client to receive what is still queued
#: for it: a run far faster than real time hands the server its last messages in a burst, and
#: stopping at once dropped the end of the last run for a client on a loaded machine
STOP_LINGER_S = 1.0


class LiveError(UVMSError):
    """The live view cannot be served (the port is taken, the host unknown, another view open)."""


def _listener(view: LiveView) -> Any:
    """The server's callbacks (run on the server's thread): latching and the wait for a client.
    (``foxglove`` is imported when a view starts, not with this module.)"""
    from foxglove.websocket import ServerListener

    class _Listener(ServerListener):
        def on_subscribe(self, client, channel) -> None:
            view._on_subscribe(channel.id)

    return _Listener()


class LiveView:
    """A Foxglove WebSocket server that forwards every message the result logs of this process
    write, while it is open (see the module docstring); a context manager.

    Parameters
    ----------
    host : str
        Interface to bind (default ``127.0.0.1``: this machine only).
    port : int
        TCP port (default 8765, the Foxglove app's default; 0: any free port, see :attr:`port`).
    wait_s : float
        Seconds the first message waits for a client to subscribe (0: no wait).
    name : str
        The server's name shown by the app.

    Raises
    ------
    LiveError
        At :meth:`start`: the server cannot listen there, or another view of this process is open.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, wait_s: float = 0.0,
                 name: str = "uvms-opt"):
        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise LiveError(f"--port: a TCP port 0-65535, not {port!r}")
        if not wait_s >= 0:
            raise LiveError(f"--live-wait: seconds >= 0, not {wait_s!r}")
        self.host, self.wait_s, self.name = host, float(wait_s), name
        self._port = port
        self._server: Any = None
        self._fox: Any = None  # the foxglove module, once started
        self._context: Any = None
        self._log: RunLog | None = None  # the log of the current session
        self._channels: dict[Channel, Any] = {}  # a log's channel -> its SDK channel
        self._by_id: dict[int, Any] = {}  # SDK channel id -> SDK channel
        self._last: dict[int, tuple[int, bytes]] = {}  # SDK channel id -> (log time ns, data) last sent
        self._time = -1  # the last log time broadcast, ns
        self._subscribed = threading.Event()
        self._waited = False
        self.messages = 0  #: messages forwarded so far
        self.sessions = 0  #: result files served so far
        self.subscriptions = 0  #: subscriptions of clients to topics so far

    # ---- lifetime

    def start(self) -> LiveView:
        """Listen, and become the sink of every result log of this process."""
        if self._server is not None:
            return self
        if RunLog.message_sink is not None:
            raise LiveError("--live: another live view of this process is open")
        import foxglove
        from foxglove.websocket import Capability

        self._fox, self._context = foxglove, foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=self.name, host=self.host, port=self._port, capabilities=[Capability.Time],
                server_listener=_listener(self), context=self._context, message_backlog_size=BACKLOG)
        except RuntimeError as e:  # the SDK reports bind errors as RuntimeError("FoxgloveError: ...")
            raise LiveError(f"--live: cannot serve on {self.host}:{self._port}: "
                            f"{str(e).removeprefix('FoxgloveError: ')}") from None
        RunLog.message_sink = self
        return self

    def stop(self) -> None:
        """Stop forwarding and serving (the port is free again), after :data:`STOP_LINGER_S` if a
        client has subscribed (its queue drains); a second call does nothing."""
        if RunLog.message_sink is self:
            RunLog.message_sink = None
        server, self._server = self._server, None
        if server is not None:
            if self.subscriptions:
                time.sleep(STOP_LINGER_S)
            self._close_channels()
            server.stop()

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.stop()

    @property
    def port(self) -> int:
        """The TCP port listened on (the one chosen when ``port`` was 0)."""
        return self._server.port if self._server is not None else self._port

    @property
    def url(self) -> str:
        """``ws://host:port``, what to open in the Foxglove app (Open connection, Foxglove WebSocket)."""
        return f"ws://{self.host}:{self.port}"

    def app_url(self) -> str | None:
        """A Foxglove web-app link that opens this server (None when stopped)."""
        return self._server.app_url() if self._server is not None else None

    def wait_for_client(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` s until a client has subscribed to a topic; True if one has."""
        end = time.monotonic() + timeout_s
        while not self._subscribed.is_set():
            left = end - time.monotonic()
            if left <= 0:
                return False
            self._subscribed.wait(min(left, _WAIT_POLL_S))
        return True

    # ---- the sink

    def __call__(self, log: RunLog, channel: Channel, ns: int, data: bytes) -> None:
        """Forward one message that ``log`` has written on ``channel`` at ``ns`` (log time, ns)."""
        if log is not self._log:
            self._new_session(log)
        ch = self._channels.get(channel)
        if ch is None:
            ch = self._advertise(channel)
        ch.log(data, log_time=ns)
        self._last[ch.id()] = (ns, data)
        self.messages += 1
        if ns > self._time:
            self._time = ns
            self._server.broadcast_time(ns)

    def _new_session(self, log: RunLog) -> None:
        """A new result file: a new session; the previous file's channels are withdrawn."""
        if self._log is not None:
            self._close_channels()
            self._server.clear_session()
        self._log, self._time = log, -1
        self.sessions += 1

    def _advertise(self, channel: Channel) -> Any:
        """The SDK channel of ``channel`` (same topic, schema and encodings as in the file)."""
        schema = self._fox.Schema(name=channel.schema_name, encoding=channel.schema_encoding,
                                  data=channel.schema_data)
        ch = self._fox.Channel(channel.topic, schema=schema, message_encoding=channel.message_encoding,
                               context=self._context)
        self._channels[channel] = ch
        self._by_id[ch.id()] = ch
        if self.wait_s > 0 and not self._waited:  # the first channel of all: a client may subscribe now
            self._waited = True
            self.wait_for_client(self.wait_s)
        return ch

    def _close_channels(self) -> None:
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()
        self._by_id.clear()
        self._last.clear()

    def _on_subscribe(self, channel_id: int) -> None:
        """A client subscribed: send the channel's last message again (latching).  To every
        subscriber of the channel: the SDK's callback names the client, not the sink to send to
        (another subscriber gets the last message twice)."""
        ch, last = self._by_id.get(channel_id), self._last.get(channel_id)
        if ch is not None and last is not None:
            ch.log(last[1], log_time=last[0])
        self.subscriptions += 1
        self._subscribed.set()

    def __repr__(self):
        state = "serving" if self._server is not None else "stopped"
        return f"LiveView({self.url!r}, {state}, messages={self.messages})"


__all__ = ["LiveView", "LiveError", "DEFAULT_HOST", "DEFAULT_PORT", "BACKLOG"]
