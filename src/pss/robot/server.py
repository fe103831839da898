"""``pss serve``: any Generator over websockets, and :class:`RemoteGenerator`, the client that
implements the Generator protocol so a remote frozen policy (a large VLA on a GPU box) is
steered exactly like a local base: the caller supplies the noise.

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

import hashlib
import http
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pss.errors import MissingExtraError, PSSError
from pss.generators.base import check_decode_inputs
from pss.robot.policy import InferenceTimeout
from pss.robot.sim_robot import PolicyDied
from pss.robot.wire import WireError, pack, unpack

MAX_BYTES = 16 << 20


def _websockets():
    try:
        from websockets.exceptions import ConnectionClosed
        from websockets.sync import client, server
    except ImportError as e:
        raise MissingExtraError("websockets", "robot", "pss serve and remote generators") from e
    return client, server, ConnectionClosed


def normalization_hash(norm) -> str:
    if norm is None:
        return ""
    h = hashlib.sha256()
    for k in ("obs_min", "obs_max", "action_min", "action_max"):
        h.update(np.ascontiguousarray(getattr(norm, k), np.float64).tobytes())
    return h.hexdigest()[:16]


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
        self, gen, host: str = "127.0.0.1", port: int = 8765, max_bytes: int = MAX_BYTES
    ) -> None:
        _, server, self._Closed = _websockets()
        self.gen, self.max_bytes = gen, max_bytes
        # warm-up before the handshake: the first decode allocates and picks kernels
        with torch.no_grad():
            gen.decode(torch.zeros(1, gen.obs_dim), torch.zeros(1, gen.noise_dim))
        self.meta = metadata_of(gen)
        self.started = time.time()
        self.served = 0
        self._lock = threading.Lock()
        self._srv = server.serve(
            self._handle,
            host,
            port,
            max_size=max_bytes,
            process_request=self._http,
            ping_interval=None,
            compression=None,
        )
        self.host, self.port = self._srv.socket.getsockname()[:2]
        self._thread: threading.Thread | None = None

    def _http(self, connection, request):
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "ok\n")
        return None

    def _reply(self, msg: dict) -> dict:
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


class RemoteGenerator:
    """A Generator whose decode runs in ``pss serve`` at ``url`` (``ws://host:port``).

    ``expect`` (field -> value, e.g. the task's dims or a normalization hash) is checked against
    the server's metadata; a mismatch, a timeout or a dead server each raise one clear error.
    """

    family = "remote"

    def __init__(
        self,
        url: str,
        expect: dict[str, Any] | None = None,
        timeout_s: float = 2.0,
        connect_timeout_s: float = 10.0,
        max_bytes: int = MAX_BYTES,
    ) -> None:
        client, _, self._Closed = _websockets()
        self.url, self.timeout_s = url, float(timeout_s)
        deadline, delay, last = time.monotonic() + connect_timeout_s, 0.1, None
        while True:  # a connect deadline with backoff (the server may still be warming up)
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
                last = e
                if time.monotonic() + delay > deadline:
                    raise PolicyDied(
                        f"no policy server at {url} within {connect_timeout_s:.0f} s ({type(last).__name__}: {last})"
                    ) from None
                time.sleep(delay)
                delay = min(2 * delay, 1.0)
        try:
            meta = unpack(self._ws.recv(timeout=connect_timeout_s))
        except TimeoutError:
            raise PolicyDied(
                f"policy server at {url} sent no metadata within {connect_timeout_s:.0f} s"
            ) from None
        if meta.get("type") != "metadata":
            raise PSSError(f"policy server at {url} did not start with its metadata frame")
        self.meta = meta
        bad = {k: (v, meta.get(k)) for k, v in (expect or {}).items() if meta.get(k) != v}
        if bad:
            raise PSSError(
                f"policy server at {url} does not match: "
                + ", ".join(f"{k} expected {v!r}, server has {m!r}" for k, (v, m) in bad.items())
            )
        self.obs_dim, self.noise_dim = int(meta["obs_dim"]), int(meta["noise_dim"])
        self.horizon, self.action_dim = int(meta["horizon"]), int(meta["action_dim"])
        self.device = torch.device("cpu")
        self.metadata = {"checkpoint_hash": meta.get("checkpoint_hash", ""), "server": url}
        self.normalization = None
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
        if reply.get("type") == "error":
            raise PSSError(f"policy server at {self.url}: {reply.get('message')}")
        return reply

    def health(self) -> dict:
        return self._call({"type": "health"})

    def decode(self, obs, noise) -> torch.Tensor:
        o, w = check_decode_inputs(self, obs, noise)
        self._id += 1
        reply = self._call(
            {"type": "infer", "id": self._id, "obs": o.cpu().numpy(), "noise": w.cpu().numpy()}
        )
        if reply.get("id") != self._id:
            raise PSSError(
                f"policy server at {self.url} answered request {reply.get('id')}, not {self._id}"
            )
        self.last_timing = reply.get("timing", {})
        return torch.from_numpy(np.array(reply["chunk"], np.float32))

    def sample(self, obs, generator: torch.Generator | None = None) -> torch.Tensor:
        o = torch.as_tensor(np.asarray(obs, np.float32))
        return self.decode(o, torch.randn(o.shape[0], self.noise_dim, generator=generator))

    def close(self) -> None:
        self._ws.close()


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


def run_serve(args: ServeArgs) -> None:
    from pss.experiments.bases import load_frozen_base
    from pss.utils.common import resolve_device

    gen, ck, task = load_frozen_base(
        args.task, args.checkpoint, args.family, None, resolve_device(args.device)
    )
    srv = PolicyServer(gen, args.host, args.port, args.max_bytes)
    m = srv.meta
    print(
        f"serving {ck.name} ({m['family']}, {task}: obs {m['obs_dim']}, noise {m['noise_dim']}, "
        f"chunk {m['horizon']}x{m['action_dim']}, {m['nfe']} NFE) on ws://{srv.host}:{srv.port} "
        f"(health: http://{srv.host}:{srv.port}/healthz); Ctrl-C stops",
        flush=True,
    )
    srv.serve_forever()
