"""``pss serve``: any Generator over websockets, for robots and for :class:`~pss.robot.remote.
RemoteGenerator`, which steers a remote frozen policy (a large VLA on a GPU box) exactly like a
local base: the caller supplies the noise. The client side lives in ``pss.robot.client``.

Protocol (msgpack frames, ``pss.robot.wire``):

- server -> client, first frame after the warm-up decode: ``{"type": "metadata", obs_dim,
  noise_dim, horizon, action_dim, nfe, family, checkpoint_hash, normalization_hash}``;
- client -> server ``{"type": "infer", "id", "obs" [B, obs_dim], "noise" [B, D]}`` ->
  ``{"type": "result", "id", "chunk" [B, H, A], "timing": {"server_ms"}}``;
- ``{"type": "health"}`` -> ``{"type": "health", "ok", "uptime_s", "served"}``; plain HTTP
  ``GET /healthz`` answers ``ok`` too;
- a bad request gets ``{"type": "error", "message"}`` and the connection stays open.

Habits from openpi's users: bounded ``max_size``; a receive timeout on every client call (tied
to the control period by the caller); a connect deadline with backoff; keep-alive pings off so a
long inference or slow start does not kill the connection; the loopback address by default.
The sync server runs each connection on its own thread, so inference never blocks others.
"""

from __future__ import annotations

import http
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pss.errors import PSSError
from pss.generators.base import check_decode_inputs
from pss.robot.client import MAX_BYTES, websockets_modules
from pss.robot.wire import WireError, pack, unpack

MAX_ROWS = 256
"""Default upper bound on observations per request."""


def normalization_hash(norm) -> str:
    """The normalization digest a server announces ("" without statistics)."""
    return "" if norm is None else norm.digest()


def metadata_of(gen) -> dict[str, Any]:
    return {
        "type": "metadata",
        "obs_dim": int(gen.obs_dim),
        "noise_dim": int(gen.noise_dim),
        "horizon": int(gen.horizon),
        "action_dim": int(gen.action_dim),
        "nfe": int(getattr(gen, "nfe", 0) or 0),
        "family": getattr(gen, "family", "?"),
        "checkpoint_hash": (getattr(gen, "metadata", {}) or {}).get("checkpoint_hash", ""),
        "normalization_hash": normalization_hash(getattr(gen, "normalization", None)),
    }


class PolicyServer:
    """Serve ``gen`` on ``host:port`` (port 0: any free port; see :attr:`port`)."""

    def __init__(
        self,
        gen,
        host: str = "127.0.0.1",
        port: int = 8765,
        max_bytes: int = MAX_BYTES,
        max_rows: int = MAX_ROWS,
    ) -> None:
        _, server, self._Closed = websockets_modules()
        if max_rows < 1:
            raise PSSError(f"field 'max_rows' must be an integer >= 1, got {max_rows}")
        self.gen, self.max_bytes, self.max_rows = gen, max_bytes, int(max_rows)
        # warm-up before the handshake: the first decode allocates and picks kernels
        with torch.no_grad():
            gen.decode(torch.zeros(1, gen.obs_dim), torch.zeros(1, gen.noise_dim))
        self.meta = metadata_of(gen)
        self.started = time.time()
        self.served = 0
        self._lock = threading.Lock()
        if not 0 <= int(port) <= 65535:
            raise PSSError(f"field 'port' must be in 0..65535 (0: any free port), got {port}")
        try:
            self._srv = server.serve(
                self._handle,
                host,
                port,
                max_size=max_bytes,
                process_request=self._http,
                ping_interval=None,
                compression=None,
            )
        except OSError as e:
            raise PSSError(
                f"cannot serve on {host}:{port} ({e.strerror or e}); choose another --port or --host"
            ) from None
        self.host, self.port = self._srv.socket.getsockname()[:2]
        self._thread: threading.Thread | None = None

    def _http(self, connection, request):
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "ok\n")
        return None

    def _reply(self, msg: Any) -> dict:
        if not isinstance(msg, dict):
            return {
                "type": "error",
                "message": f"a request must be a map, got a {type(msg).__name__}",
            }
        kind = msg.get("type")
        if kind == "health":
            return {
                "type": "health",
                "ok": True,
                "uptime_s": time.time() - self.started,
                "served": self.served,
            }
        if kind != "infer":
            return {
                "type": "error",
                "message": f"unknown request type {kind!r}; expected infer or health",
            }
        t0 = time.perf_counter()
        try:
            # the unpacked arrays are read-only views of the frame: copy, never change in place
            obs, noise = (
                np.array(msg[k]) if isinstance(msg.get(k), np.ndarray) else msg.get(k)
                for k in ("obs", "noise")
            )
            rows = int(np.shape(obs)[0]) if np.ndim(obs) else 0
            if rows > self.max_rows:
                # refused before the decode lock: a large request never starves a small one
                raise PSSError(
                    f"request has {rows} rows; this server decodes at most {self.max_rows} per "
                    "request (pss serve --max-rows)"
                )
            obs, noise = check_decode_inputs(self.gen, obs, noise)
            with torch.no_grad(), self._lock:  # one decode at a time on this generator
                chunk = self.gen.decode(obs, noise).cpu().numpy().astype(np.float32)
        except PSSError as e:
            return {"type": "error", "id": msg.get("id"), "message": str(e)}
        self.served += 1
        return {
            "type": "result",
            "id": msg.get("id"),
            "chunk": chunk,
            "timing": {"server_ms": 1e3 * (time.perf_counter() - t0)},
        }

    def _handle(self, ws) -> None:
        ws.send(pack(self.meta))
        try:
            for frame in ws:
                try:
                    reply = self._reply(unpack(frame, self.max_bytes))
                except WireError as e:
                    reply = {"type": "error", "message": str(e)}
                ws.send(pack(reply))
        except self._Closed:
            pass

    def serve_forever(self) -> None:
        self._srv.serve_forever()

    def start(self) -> PolicyServer:
        """Serve on a background thread (tests, notebooks)."""
        self._thread = threading.Thread(
            target=self._srv.serve_forever, name="pss-serve", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        self._srv.shutdown()
        if self._thread is not None:
            self._thread.join(timeout=5)


@dataclass
class ServeArgs:
    """Serve a frozen generator over websockets (msgpack, never pickle) for robots and clients."""

    checkpoint: Path | None = None
    """Generator checkpoint (PSS or DPPO format); default: the built-in base of --task."""
    task: str | None = None
    family: str = "diffusion"
    host: str = "127.0.0.1"
    """Address to bind (loopback by default; bind 0.0.0.0 only on a trusted network)."""
    port: int = 8765
    device: str = "cpu"
    max_bytes: int = MAX_BYTES
    """Largest message accepted."""
    max_rows: int = 256
    """Most observations one request may ask to decode (a robot sends one); larger requests are
    refused before they take the decode lock, so they cannot delay anyone's control loop."""


def run_serve(args: ServeArgs) -> None:
    from pss.generators.bases import load_frozen_base
    from pss.utils.common import resolve_device

    if not 0 <= args.port <= 65535:
        raise PSSError(f"field 'port' must be in 0..65535 (0: any free port), got {args.port}")
    gen, ck, task = load_frozen_base(
        args.task, args.checkpoint, args.family, None, resolve_device(args.device)
    )
    srv = PolicyServer(gen, args.host, args.port, args.max_bytes, args.max_rows)
    m = srv.meta
    print(
        f"serving {ck.name} ({m['family']}, {task}: obs {m['obs_dim']}, noise {m['noise_dim']}, "
        f"chunk {m['horizon']}x{m['action_dim']}, {m['nfe']} NFE) on ws://{srv.host}:{srv.port} "
        f"(health: http://{srv.host}:{srv.port}/healthz); Ctrl-C stops",
        flush=True,
    )
    srv.serve_forever()
