"""The policy client: numpy arrays in, numpy arrays out, in openpi's websocket protocol (the wire
format of ``pss.remote.wire``). It talks to ``pss serve`` and to any openpi-protocol server whose
policy accepts ``"noise"`` in the observation dict (docs/remote-policies.md), and needs only
numpy, msgpack and websockets, as openpi's ``openpi-client`` does, so a robot computer can use
it without torch.

Habits from openpi's users (docs/remote-policies.md): a connect deadline with backoff (the
server may still be warming up); a receive timeout on every call, tied by the caller to its
control period; keep-alive pings off, so a slow start or a long inference does not kill the
connection; a bounded message size.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from pss.errors import MissingExtraError, PSSError
from pss.remote.faults import InferenceTimeout, PolicyDied
from pss.remote.wire import pack, unpack

MAX_BYTES = 16 << 20
"""Largest message either side accepts by default (16 MiB)."""


def websockets_modules():
    """``(client, server, ConnectionClosed)`` of websockets' sync API, or a one-line error naming
    the extra to install."""
    try:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync import client, server
    except ImportError as e:
        raise MissingExtraError("websockets", "robot", "pss serve and remote policies") from e
    return client, server, ConnectionClosed


def check_server_url(url: str, field: str = "server") -> str:
    """``url`` if it is a websocket address ``ws://HOST:PORT`` (or ``wss://``); otherwise one
    :class:`PSSError` line naming ``field`` (what websockets' InvalidURI traceback said)."""
    from urllib.parse import urlsplit

    expected = "ws://HOST:PORT (or wss://HOST:PORT)"
    try:
        u = urlsplit(url)
        u.port  # noqa: B018 - parsing the port raises on a bad one
    except ValueError as e:
        raise PSSError(f"field '{field}' must be {expected}, got {url!r} ({e})") from None
    if u.scheme not in ("ws", "wss") or not u.hostname:
        raise PSSError(f"field '{field}' must be {expected}, got {url!r}")
    return url


class PolicyClient:
    """A connection to ``pss serve`` at ``url`` (``ws://host:port``).

    ``expect`` (field -> value, e.g. the task's dims or a normalization digest) is checked
    against the fields the server's metadata announces; a mismatch, a timeout or a dead server
    each raise one clear error (:class:`PSSError`, :class:`InferenceTimeout`,
    :class:`PolicyDied`).
    """

    def __init__(
        self,
        url: str,
        expect: dict[str, Any] | None = None,
        timeout_s: float = 2.0,
        connect_timeout_s: float = 10.0,
        max_bytes: int = MAX_BYTES,
    ) -> None:
        check_server_url(url)
        client, _, self._Closed = websockets_modules()
        self.url, self.timeout_s = url, float(timeout_s)
        deadline, delay = time.monotonic() + connect_timeout_s, 0.1
        while True:
            try:
                self._ws = client.connect(
                    url,
                    max_size=max_bytes,
                    open_timeout=max(0.5, deadline - time.monotonic()),
                    ping_interval=None,
                    compression=None,
                    proxy=None,
                )
                break
            except (OSError, TimeoutError) as e:
                if time.monotonic() + delay > deadline:
                    raise PolicyDied(
                        f"no policy server at {url} within {connect_timeout_s:.0f} s "
                        f"({type(e).__name__}: {e})"
                    ) from None
                time.sleep(delay)
                delay = min(2 * delay, 1.0)
        try:  # a refused handshake closes the connection it opened
            self.meta = self._handshake(expect, connect_timeout_s)
        except BaseException:
            self._ws.close()
            raise
        self.state_key = str(self.meta.get("state_key", "state"))
        self.batched = bool(self.meta.get("batched", False))
        """A PSS server decodes many rows per request; an openpi server one at a time."""
        self.last_timing: dict[str, float] = {}
        self._late = 0
        """Replies still owed for requests that timed out: read and dropped before the next
        request is sent, so a late answer is never taken for the next one's."""
        self._lock = threading.Lock()  # one request at a time on the one connection

    def _handshake(self, expect: dict[str, Any] | None, timeout_s: float) -> dict:
        """The server's metadata frame, checked against ``expect``."""
        url = self.url
        try:
            raw = self._ws.recv(timeout=timeout_s)
        except TimeoutError:
            raise PolicyDied(
                f"policy server at {url} sent no metadata within {timeout_s:.0f} s"
            ) from None
        except (self._Closed, OSError) as e:
            raise PolicyDied(
                f"policy server at {url} closed the connection before its metadata "
                f"({type(e).__name__})"
            ) from None
        if isinstance(raw, str):  # a text frame: the server's own refusal (e.g. it is full)
            raise PolicyDied(f"policy server at {url} refused the connection: {raw.strip()}")
        try:
            meta = unpack(raw)
        except PSSError as e:
            raise PSSError(
                f"policy server at {url} sent an unreadable metadata frame ({e})"
            ) from None
        if not isinstance(meta, dict):
            raise PSSError(f"policy server at {url} did not start with its metadata frame")
        # a server that does not announce a field (a stock openpi server announces its own
        # metadata) is not held to it; one that announces a different value is refused
        bad = {k: (v, meta[k]) for k, v in (expect or {}).items() if k in meta and meta[k] != v}
        if bad:
            raise PSSError(
                f"policy server at {url} does not match: "
                + ", ".join(f"{k} expected {v!r}, server has {m!r}" for k, (v, m) in bad.items())
            )
        return meta

    def _recv(self, what: str):
        try:
            return self._ws.recv(timeout=self.timeout_s)
        except TimeoutError:
            raise InferenceTimeout(
                f"policy server at {self.url} did not answer{what} within {self.timeout_s:.2f} s"
            ) from None
        except (self._Closed, OSError) as e:
            raise self._died(e) from None

    def _died(self, e: BaseException) -> PolicyDied:
        return PolicyDied(f"policy server at {self.url} closed the connection ({type(e).__name__})")

    def _call(self, msg: dict) -> dict:
        with self._lock:
            while self._late:  # the answers of timed-out requests come first, in order
                self._recv(" (still busy with a request that timed out before)")
                self._late -= 1
            try:
                self._ws.send(pack(msg))
            except (self._Closed, OSError) as e:
                raise self._died(e) from None
            self._late += 1
            raw = self._recv("")
            self._late -= 1
        if isinstance(raw, str):  # openpi's error frame: text
            raise PSSError(
                f"policy server at {self.url}: {raw.strip().splitlines()[-1] if raw.strip() else 'error'}"
            )
        reply = unpack(raw)
        if not isinstance(reply, dict):
            raise PSSError(f"policy server at {self.url} sent a {type(reply).__name__}, not a map")
        return reply

    def health(self) -> dict:
        return self._call({"type": "health"})

    def infer(
        self,
        obs: np.ndarray,
        noise: np.ndarray,
        extra: dict[str, Any] | None = None,
        features: dict[str, np.ndarray] | None = None,
        noise_shape: tuple[int, ...] | None = None,
    ) -> np.ndarray:
        """``chunk [B, H, A]`` (float32) for normalized ``obs [B, obs_dim]`` and ``noise [B, D]``.

        Sent as openpi observation dicts (``{"state": ..., "noise": noise_shape or [D]}`` plus
        ``extra``, which every row shares, and ``features``, ``{name: [B, ...]}`` such as a
        camera's uint8 frames, each row its own): to a batched (PSS) server as many rows per
        request as its ``max_rows`` allows, one request per row otherwise. ``noise_shape`` is the
        shape the base's policy takes its noise in (the generator's; default: the server's
        announced ``noise_shape``, else ``[D]``).
        """
        features = features or {}
        obs = np.ascontiguousarray(obs, np.float32)
        noise = np.ascontiguousarray(noise, np.float32)
        shape = tuple(noise_shape or self.meta.get("noise_shape") or (noise.shape[-1],))
        if int(np.prod(shape)) != noise.shape[-1]:
            raise PSSError(
                f"noise of width {noise.shape[-1]} cannot take the shape {list(shape)} of the base "
                f"served at {self.url}"
            )

        def shaped(w: np.ndarray) -> np.ndarray:
            return w.reshape(*w.shape[:-1], *shape)

        if self.batched:  # in requests of at most the server's max_rows (a probe asks ~2k)
            step = max(1, int(self.meta.get("max_rows") or len(obs) or 1))
            rows = [
                self._actions(
                    {
                        self.state_key: obs[i : i + step],
                        "noise": shaped(noise[i : i + step]),
                        **(extra or {}),
                        **{k: np.ascontiguousarray(f[i : i + step]) for k, f in features.items()},
                    },
                    True,
                )
                for i in range(0, max(len(obs), 1), step)  # 0 rows: the server says why
            ]
        else:
            rows = [
                self._actions(
                    {
                        self.state_key: o,
                        "noise": shaped(w),
                        **(extra or {}),
                        **{k: np.ascontiguousarray(f[j]) for k, f in features.items()},
                    },
                    False,
                )[None]
                for j, (o, w) in enumerate(zip(obs, noise, strict=True))
            ]
        return np.concatenate(rows, 0)

    def call(self, msg: dict) -> dict:
        """One request (an observation dict in the server's own layout) and its reply map; its
        ``server_timing`` becomes :attr:`last_timing`."""
        reply = self._call(msg)
        self.last_timing = dict(reply.get("server_timing") or {})
        return reply

    def _actions(self, msg: dict, batched: bool) -> np.ndarray:
        reply = self.call(msg)
        if "actions" not in reply:
            raise PSSError(
                f"policy server at {self.url} answered without 'actions' ({sorted(reply)})"
            )
        out = np.array(reply["actions"], np.float32)
        if out.ndim != (3 if batched else 2):
            raise PSSError(
                f"policy server at {self.url} sent actions of shape {list(out.shape)}; expected "
                f"{'[B, H, A]' if batched else '[H, A]'}"
            )
        return out

    def close(self) -> None:
        self._ws.close()
