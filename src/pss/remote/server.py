"""``pss serve``: any Generator over websockets, speaking openpi's policy protocol, for robots,
for openpi clients (``openpi_client.websocket_client_policy.WebsocketClientPolicy``) and for
:class:`~pss.remote.generator.RemoteGenerator`, which steers a remote frozen policy exactly like a
local base: the caller supplies the noise. The client side lives in ``pss.remote.client``.

Protocol (msgpack frames with openpi's array encoding, ``pss.remote.wire``; docs/remote-policies.md):

- first frame, after a warm-up decode: the metadata ``{obs_dim, noise_dim, noise_shape,
  horizon, action_horizon, action_dim, nfe, family, task, checkpoint_hash, normalization (the
  four statistics, or None), normalization_hash, state_key: "state", max_rows, noise_batch,
  batched: True,
  protocol: "openpi"}``;
- a request is an observation dict: ``{"state": [obs_dim], "noise": [H, A] or [D]}`` ->
  ``{"actions": [H, A], "server_timing": {"infer_ms"}}``. Without ``"noise"`` the server draws
  from the prior. A leading batch dimension (``state [B, obs_dim]``, ``noise [B, H, A]`` or
  ``[B, D]``) gives ``actions [B, H, A]``, and so do N noises for one state (``state
  [obs_dim]``, ``noise [N, H, A]``: a probe's rows of one state in one request, at most
  ``noise_batch`` of them). A base that reads a camera (a visual base) takes its
  frame beside the state, ``"image.<camera>": uint8 [S, S, 3]`` (``[B, S, S, 3]`` batched, as
  the metadata's ``observation_spec`` announces); other keys (a prompt) are ignored;
- ``{"type": "health"}`` -> ``{"type": "health", "ok", "uptime_s", "served"}``; plain HTTP
  ``GET /healthz`` answers ``ok`` too;
- an error is a *text* frame holding its message (what openpi clients expect); the connection
  stays open, so the next request on it is answered.

Habits from openpi's users: bounded ``max_size`` and rows per request; keep-alive pings off so a
long inference or slow start does not kill the connection; the loopback address by default;
each connection on its own thread, decodes one at a time under a lock.
"""

from __future__ import annotations

import http
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from pss.errors import PSSError
from pss.generators.base import Generator, check_decode_inputs, observation_spec_of
from pss.remote.client import MAX_BYTES, websockets_modules
from pss.remote.wire import WireError, pack, unpack
from pss.utils.fields import ranged

MAX_ROWS = 256
MAX_CONNECTIONS = 64
"""Default upper bound on observations per request."""
STATE_KEY = "state"
"""The observation dict's key of the normalized state vector."""


def normalization_hash(norm) -> str:
    """The normalization digest a server announces ("" without statistics)."""
    return "" if norm is None else norm.digest()


def metadata_of(
    gen: Generator, max_rows: int = MAX_ROWS, task: str | None = None
) -> dict[str, Any]:
    """The first frame a client receives: everything it needs of the base (its widths, noise
    shape, family, provenance and normalization) and of this server (its row bound)."""
    import pss

    norm = gen.normalization
    return {
        "obs_dim": int(gen.obs_dim),
        # the base's features (pss.observation); the request's "state" is their vector part
        "observation_spec": observation_spec_of(gen).to_json(),
        "noise_dim": int(gen.noise_dim),
        "noise_shape": [int(s) for s in gen.noise_shape],
        "horizon": int(gen.horizon),
        "action_dim": int(gen.action_dim),
        "nfe": int(gen.nfe or 0),
        "family": gen.family,
        "task": str(task or gen.metadata.get("task") or ""),
        "checkpoint_hash": str(gen.metadata.get("checkpoint_hash") or ""),
        # the statistics themselves, so a client needs no local copy of the base to normalize
        # its observations and unnormalize the chunks (checked against the digest)
        "normalization": None if norm is None else norm.to_dict(),
        "normalization_hash": normalization_hash(norm),
        "state_key": STATE_KEY,
        "max_rows": int(max_rows),
        "action_horizon": int(gen.horizon),
        "noise_batch": int(max_rows),
        "batched": True,
        "protocol": "openpi",
        "server": f"pss {pss.__version__}",
    }


class RequestError(PSSError):
    """A request the server answers with an error frame."""


ECHO_KEYS, ECHO_CHARS = 8, 40
"""An error frame names at most this many of a request's keys, each cut to this many characters:
the reply to a 15 MB request with a million keys stays a line."""


def _keys_text(msg: dict) -> str:
    keys = sorted(str(k)[:ECHO_CHARS] for k in list(msg)[: 10 * ECHO_KEYS])[:ECHO_KEYS]
    more = len(msg) - len(keys)
    return ", ".join(repr(k) for k in keys) + (f" and {more} more" if more > 0 else "")


def observation_arrays(msg: Any, gen, max_rows: int) -> tuple[np.ndarray, np.ndarray | None, bool]:
    """``(state [B, obs_dim], noise [B or N, D] or None, batched)`` of an observation dict
    (``N`` noises for one unbatched state: the caller repeats the observation)."""
    if not isinstance(msg, dict):
        raise RequestError(
            f"a request must be a map (an observation dict), got a {type(msg).__name__}"
        )
    if STATE_KEY not in msg:
        raise RequestError(
            f"the observation dict has no '{STATE_KEY}' (keys: {_keys_text(msg)}); expected "
            f"'{STATE_KEY}': the normalized state, [{gen.obs_dim}] or [B, {gen.obs_dim}]"
        )
    state = np.asarray(msg[STATE_KEY])
    if state.dtype.kind not in "iuf" or state.ndim not in (1, 2):
        raise RequestError(
            f"'{STATE_KEY}' must be numbers of shape [{gen.obs_dim}] or [B, {gen.obs_dim}], got "
            f"{state.dtype} {list(state.shape)}"
        )
    if state.shape[-1] != gen.obs_dim or state.size == 0 or not np.isfinite(state).all():
        raise RequestError(
            f"'{STATE_KEY}' must be finite numbers of shape [{gen.obs_dim}] or [B >= 1, "
            f"{gen.obs_dim}], got {list(state.shape)}"
            + ("" if state.size == 0 or state.shape[-1] != gen.obs_dim else " holding NaN or inf")
        )
    batched = state.ndim == 2
    state = np.array(state, np.float32).reshape(-1, state.shape[-1])  # a copy: never in place
    if len(state) > max_rows:
        # refused before the decode lock: a large request never delays anyone's small one
        raise RequestError(
            f"request has {len(state)} rows; this server decodes at most {max_rows} per request "
            "(pss serve --max-rows)"
        )
    noise = msg.get("noise")
    if noise is None:
        return state, None, batched
    w = np.asarray(noise)
    D, B = gen.noise_dim, len(state)
    shaped = tuple(int(d) for d in getattr(gen, "noise_shape", (D,)))
    forms = {(D,), shaped}
    if w.dtype.kind not in "iuf" or not np.isfinite(w).all():
        n = None
    elif tuple(w.shape) in forms:  # one noise
        n = 1
    elif w.ndim >= 2 and tuple(w.shape[1:]) in forms and w.shape[0] >= 1:
        n = w.shape[0]  # a batch: one per state, or many noises for one state
    else:
        n = None
    if n is None or (n != B and not (B == 1 and not batched)):  # N noises need one state
        want = " or ".join(
            f"[{', '.join(map(str, f))}]" for f in sorted(forms, key=len, reverse=True)
        )
        raise RequestError(
            f"'noise' must be finite numbers of shape {want}, with a leading batch of {B} for a "
            f"batched state or of N noises for one state, got {w.dtype} {list(w.shape)}"
        )
    if n > max_rows:
        raise RequestError(
            f"request has {n} noises; this server decodes at most {max_rows} per request "
            "(pss serve --max-rows)"
        )
    # noise with a leading axis beside one state asks for [N, H, A], N = 1 included
    batched = batched or (tuple(w.shape) not in forms)
    return state, np.array(w, np.float32).reshape(n, D), batched


def frame_arrays(msg: dict, gen, rows: int, batched: bool) -> dict[str, np.ndarray]:
    """The camera frames a visual base reads, ``{image.<camera>: uint8 [rows, S, S, 3]}``,
    from an observation dict (empty for a state base)."""
    spec = observation_spec_of(gen)
    out = {}
    for name in spec.image_features:
        shape = spec[name].shape
        want = (rows, *shape) if batched else shape
        text = "[" + ", ".join(map(str, want)) + "]"
        if name not in msg:
            raise RequestError(
                f"the observation dict has no '{name}' (keys: {_keys_text(msg)}); this base "
                f"reads its camera frame, uint8 {text}"
            )
        a = np.asarray(msg[name])
        if a.dtype != np.uint8 or tuple(a.shape) != want:
            raise RequestError(
                f"'{name}' must be uint8 of shape {text}, got {a.dtype} {list(a.shape)}"
            )
        out[name] = a.reshape(rows, *shape)
    return out


def decode_request(gen, state: np.ndarray, frames: dict, w: torch.Tensor) -> torch.Tensor:
    """``chunk [B, H, A]`` of a checked request: the state (the vector part) and, for a visual
    base, its frames."""
    if not frames:
        obs, w = check_decode_inputs(gen, state, w)
        return gen.decode(obs, w)
    vectors = observation_spec_of(gen).without_images()
    return gen.decode({**vectors.split(state), **frames}, w)


class PolicyServer:
    """Serve ``gen`` on ``host:port`` (port 0: any free port; see :attr:`port`)."""

    def __init__(
        self,
        gen,
        host: str = "127.0.0.1",
        port: int = 8765,
        max_bytes: int = MAX_BYTES,
        max_rows: int = MAX_ROWS,
        seed: int = 0,
        max_connections: int = MAX_CONNECTIONS,
        task: str | None = None,
    ) -> None:
        """``task``: the task announced (default: the one the base records)."""
        _, server, self._Closed = websockets_modules()
        if max_connections < 1:
            raise PSSError(
                f"field 'max_connections' must be an integer >= 1, got {max_connections}"
            )
        self.max_connections, self.connections = int(max_connections), 0
        self._conn_lock = threading.Lock()
        if max_rows < 1:
            raise PSSError(f"field 'max_rows' must be an integer >= 1, got {max_rows}")
        if not 0 <= int(port) <= 65535:
            raise PSSError(f"field 'port' must be in 0..65535 (0: any free port), got {port}")
        self.gen, self.max_bytes, self.max_rows = gen, max_bytes, int(max_rows)
        # warm-up before the handshake: the first decode allocates and picks kernels
        spec = observation_spec_of(gen)
        frames = {n: np.zeros((1, *spec[n].shape), np.uint8) for n in spec.image_features}
        with torch.no_grad():
            decode_request(
                gen, np.zeros((1, gen.obs_dim), np.float32), frames, torch.zeros(1, gen.noise_dim)
            )
        self.meta = metadata_of(gen, self.max_rows, task)
        self.started = time.time()
        self.served = 0
        self._lock = threading.Lock()
        self._prior = torch.Generator().manual_seed(int(seed))  # noise when a request has none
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

    def reply(self, msg: Any) -> dict:
        """The answer to one unpacked request (raises :class:`PSSError` for an error frame)."""
        if isinstance(msg, dict) and msg.get("type") == "health":
            return {
                "type": "health",
                "ok": True,
                "uptime_s": time.time() - self.started,
                "served": self.served,
            }
        t0 = time.perf_counter()
        state, noise, batched = observation_arrays(msg, self.gen, self.max_rows)
        # the frames come as the state does (batched or one); the reply as the noise asks
        frames = frame_arrays(msg, self.gen, len(state), np.ndim(msg[STATE_KEY]) == 2)
        if noise is not None and len(noise) != len(state):  # N noises for one observation
            state = np.repeat(state, len(noise), 0)
            frames = {k: np.repeat(f, len(noise), 0) for k, f in frames.items()}
            batched = True
        with torch.no_grad(), self._lock:  # one decode at a time on this generator
            if noise is None:
                w = torch.randn(len(state), self.gen.noise_dim, generator=self._prior)
            else:
                w = torch.from_numpy(noise)
            chunk = decode_request(self.gen, state, frames, w).cpu().numpy().astype(np.float32)
        self.served += 1
        return {
            "actions": chunk if batched else chunk[0],
            "server_timing": {"infer_ms": 1e3 * (time.perf_counter() - t0)},
        }

    def _handle(self, ws) -> None:
        with self._conn_lock:
            full = self.connections >= self.max_connections
            if not full:
                self.connections += 1
        if full:
            # refused before the metadata: a client sees one clear line, then the close
            try:
                ws.send(
                    f"pss serve: refused: {self.max_connections} connections are open, the most "
                    "this server takes (pss serve --max-connections); retry later"
                )
                ws.close(1013, "too many connections")
            except self._Closed:
                pass
            return
        try:
            self._serve_connection(ws)
        finally:
            with self._conn_lock:
                self.connections -= 1

    def _serve_connection(self, ws) -> None:
        ws.send(pack(self.meta))
        try:
            for frame in ws:
                try:
                    ws.send(pack(self.reply(unpack(frame, self.max_bytes))))
                except (PSSError, WireError) as e:  # a text frame: what openpi clients expect
                    ws.send(f"pss serve: {e}")
                except Exception as e:  # noqa: BLE001 - a bug must not cost the robot its connection
                    ws.send(f"pss serve: internal error ({type(e).__name__}: {e})")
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
    """Serve a frozen generator over websockets in openpi's protocol (msgpack, never pickle)."""

    checkpoint: Path | None = None
    """Generator checkpoint (PSS or DPPO format); default: the built-in base of --task."""
    task: str | None = None
    family: str = "diffusion"
    host: str = "127.0.0.1"
    """Address to bind (loopback by default; bind 0.0.0.0 only on a trusted network)."""
    port: ranged(int, ge=0, le=65535) = 8765
    device: str = "cpu"
    max_bytes: ranged(int, ge=1024) = MAX_BYTES
    """Largest message accepted."""
    max_rows: ranged(int, ge=1) = MAX_ROWS
    """Most observations one request may ask to decode (a robot sends one); larger requests are
    refused before they take the decode lock, so they cannot delay anyone's control loop."""
    seed: int = 0
    """Seed of the prior noise drawn for requests that send none."""
    max_connections: ranged(int, ge=1) = MAX_CONNECTIONS
    """Most clients served at once (each holds a thread); one more is refused with a text frame
    and closed (1013, try again later)."""
    layout: Literal["pss", "pi0-libero"] = "pss"
    """pss: PSS's protocol above (metadata with every width). pi0-libero: the base behind a
    server that behaves as a stock openpi pi0 server with DSRL's noise patch does (openpi's
    LIBERO keys, noise and actions [50, 32], metadata {}, the connection closed after an
    error; pss.remote.openpi_style), the stand-in of docs/remote-policies.md, reached with
    --obs-map fetch-pi0-libero for the Fetch bases."""


def run_serve(args: ServeArgs) -> None:
    from pss.generators.bases import load_frozen_base
    from pss.utils.common import resolve_device

    if not 0 <= args.port <= 65535:
        raise PSSError(f"field 'port' must be in 0..65535 (0: any free port), got {args.port}")
    gen, ck, task = load_frozen_base(
        args.task, args.checkpoint, args.family, None, resolve_device(args.device)
    )
    if args.layout == "pi0-libero":
        from pss.remote.openpi_style import (
            OpenpiStyleServer,
            Pi0LayoutPolicy,
            with_noise_from_request,
        )

        try:
            policy = Pi0LayoutPolicy(gen, seed=args.seed)
        except ValueError as e:
            raise PSSError(f"field 'layout': {e}") from None
        try:
            srv = OpenpiStyleServer(with_noise_from_request(policy), {}, args.host, args.port)
        except OSError as e:
            raise PSSError(
                f"cannot serve on {args.host}:{args.port} ({e.strerror or e}); choose another --port or --host"
            ) from None
        print(
            f"serving {ck.name} ({gen.family}, {task}) in openpi's pi0 LIBERO layout (noise and "
            f"actions [50, 32], metadata {{}}) on {srv.url}; Ctrl-C stops",
            flush=True,
        )
        srv.serve_forever()
        return
    srv = PolicyServer(
        gen,
        args.host,
        args.port,
        args.max_bytes,
        args.max_rows,
        args.seed,
        args.max_connections,
        task=task,
    )
    m = srv.meta
    spec = observation_spec_of(gen)
    seen = (
        f"state {m['obs_dim']}" if spec.is_state else f"{spec.describe()} as state {m['obs_dim']}"
    )
    print(
        f"serving {ck.name} ({m['family']}, {task}: {seen}, noise {m['noise_dim']}, "
        f"chunk {m['horizon']}x{m['action_dim']}, {m['nfe']} NFE) on ws://{srv.host}:{srv.port} "
        f"in openpi's protocol (health: http://{srv.host}:{srv.port}/healthz); Ctrl-C stops",
        flush=True,
    )
    srv.serve_forever()
