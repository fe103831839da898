"""The policy client: numpy arrays in, numpy arrays out, over websockets + msgpack (the wire
format of ``pss.robot.wire``). It needs only numpy, msgpack and websockets, as openpi's
``openpi-client`` does, so a robot computer can talk to ``pss serve`` without torch.

Habits from openpi's users (docs/remote-policies.md): a connect deadline with backoff (the
server may still be warming up); a receive timeout on every call, tied by the caller to its
control period; keep-alive pings off, so a slow start or a long inference does not kill the
connection; a bounded message size.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from pss.errors import MissingExtraError, PSSError
from pss.robot.faults import InferenceTimeout, PolicyDied
from pss.robot.wire import pack, unpack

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


class PolicyClient:
    """A connection to ``pss serve`` at ``url`` (``ws://host:port``).

    ``expect`` (field -> value, e.g. the task's dims or a normalization digest) is checked
    against the server's metadata; a mismatch, a timeout or a dead server each raise one clear
    error (:class:`PSSError`, :class:`InferenceTimeout`, :class:`PolicyDied`).
    """

    def __init__(
        self,
        url: str,
        expect: dict[str, Any] | None = None,
        timeout_s: float = 2.0,
        connect_timeout_s: float = 10.0,
        max_bytes: int = MAX_BYTES,
    ) -> None:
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
        try:
            meta = unpack(self._ws.recv(timeout=connect_timeout_s))
        except TimeoutError:
            raise PolicyDied(
                f"policy server at {url} sent no metadata within {connect_timeout_s:.0f} s"
            ) from None
        if not isinstance(meta, dict) or meta.get("type") != "metadata":
            raise PSSError(f"policy server at {url} did not start with its metadata frame")
        self.meta = meta
        bad = {k: (v, meta.get(k)) for k, v in (expect or {}).items() if meta.get(k) != v}
        if bad:
            raise PSSError(
                f"policy server at {url} does not match: "
                + ", ".join(f"{k} expected {v!r}, server has {m!r}" for k, (v, m) in bad.items())
            )
        self._id = 0
        self.last_timing: dict[str, float] = {}

    def _call(self, msg: dict) -> dict:
        try:
            self._ws.send(pack(msg))
            reply = unpack(self._ws.recv(timeout=self.timeout_s))
        except TimeoutError:
            raise InferenceTimeout(
                f"policy server at {self.url} did not answer within {self.timeout_s:.2f} s"
            ) from None
        except (self._Closed, OSError) as e:
            raise PolicyDied(
                f"policy server at {self.url} closed the connection ({type(e).__name__})"
            ) from None
        if not isinstance(reply, dict):
            raise PSSError(f"policy server at {self.url} sent a {type(reply).__name__}, not a map")
        if reply.get("type") == "error":
            raise PSSError(f"policy server at {self.url}: {reply.get('message')}")
        return reply

    def health(self) -> dict:
        return self._call({"type": "health"})

    def infer(self, obs: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """``chunk [B, H, A]`` (float32) for ``obs [B, obs_dim]`` and ``noise [B, D]``."""
        self._id += 1
        reply = self._call(
            {
                "type": "infer",
                "id": self._id,
                "obs": np.ascontiguousarray(obs, np.float32),
                "noise": np.ascontiguousarray(noise, np.float32),
            }
        )
        if reply.get("id") != self._id:
            raise PSSError(
                f"policy server at {self.url} answered request {reply.get('id')}, not {self._id}"
            )
        self.last_timing = reply.get("timing", {})
        return np.array(reply["chunk"], np.float32)

    def close(self) -> None:
        self._ws.close()
