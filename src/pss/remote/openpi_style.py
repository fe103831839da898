"""A policy server that behaves as openpi's own does, and a pi0-layout policy to put behind it:
the stand-in PSS is tested against, and the template for wrapping your own policy server
(docs/remote-policies.md, "Steering your own openpi / pi0 server").

``OpenpiStyleServer`` is openpi's ``WebsocketPolicyServer`` (``openpi/serving/
websocket_policy_server.py``) on websockets' threaded API: it sends its metadata (a stock
server's is ``{}``), then for every binary frame unpacks an observation dict with openpi's
msgpack-numpy encoding, calls ``policy.infer(obs)``, adds ``server_timing`` and answers. On any
error it sends the traceback as a text frame and closes the connection (1011, internal error),
as openpi's server does: a client's next call then finds the connection gone.

``with_noise_from_request`` is DSRL's patch (dsrl_pi0) reduced to the wire: it takes
``"noise"`` out of the request and hands it to ``infer(obs, noise=...)``, the signature of
openpi's ``Policy.infer``. ``Pi0LayoutPolicy`` checks the keys, shapes and dtypes of openpi's
LIBERO layout, as openpi's input transforms do, and answers pi0's padded ``actions [50, 32]``
from any PSS base (the built-in visual Fetch flow base in the tests): the first ``H`` rows and
``A`` columns of the noise are the base's, the rest of the noise is read and ignored, as pi0
ignores what it pads.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from pss.remote.wire import pack, unpack

LIBERO_IMAGE_KEYS = ("observation/image", "observation/wrist_image")
LIBERO_STATE_KEY = "observation/state"
PI0_HORIZON, PI0_WIDTH, PI0_IMAGE = 50, 32, 224
"""pi0's chunk (action_horizon x padded action width) and image size."""


class Pi0LayoutPolicy:
    """``infer(obs, *, noise=None) -> {"actions": [50, 32]}`` in openpi's LIBERO layout around a
    PSS base ``base`` (its ``decode(obs, noise [B, D]) -> [B, H, A]``).

    The request: ``observation/image`` and ``observation/wrist_image`` uint8 [224, 224, 3],
    ``observation/state`` (the base's raw state: at most 32 floats, as pi0 pads the state to
    32), ``prompt`` (a string). ``noise``: [50, 32], or [N, 50, 32] for N chunks of one
    observation (answered as ``actions [N, 50, 32]``). Like openpi, the policy normalizes the
    state and unnormalizes the actions with its own statistics, so clients send raw values.
    The base reads ``observation/image`` resized to its own frame size; the wrist image is
    checked and, as for a base that does not use it, not read.
    """

    def __init__(self, base: Any, seed: int = 0, image_size: int = PI0_IMAGE) -> None:
        if base.horizon > PI0_HORIZON or base.action_dim > PI0_WIDTH or base.obs_dim > PI0_WIDTH:
            raise ValueError(
                f"a pi0-layout policy holds at most {PI0_HORIZON} x {PI0_WIDTH} actions and "
                f"{PI0_WIDTH} state entries; the base has {base.horizon} x {base.action_dim} "
                f"and {base.obs_dim}"
            )
        self.base, self.image_size = base, int(image_size)
        self.rng = torch.Generator().manual_seed(int(seed))
        spec = getattr(base, "observation_spec", None)
        self.frames = tuple(spec.image_features) if spec is not None else ()
        self.calls = 0
        self.decodes = 0

    def _check(self, obs: dict) -> None:
        """openpi's input transforms fail on a missing key or a wrong shape; so does this."""
        if not isinstance(obs, dict):
            raise TypeError(f"an observation must be a dict, got {type(obs).__name__}")
        s = self.image_size
        for key in LIBERO_IMAGE_KEYS:
            if key not in obs:
                raise KeyError(f"'{key}' missing from the observation (keys: {sorted(obs)})")
            img = np.asarray(obs[key])
            if img.dtype != np.uint8 or img.shape != (s, s, 3):
                raise ValueError(
                    f"'{key}' must be uint8 [{s}, {s}, 3], got {img.dtype} {img.shape}"
                )
        if LIBERO_STATE_KEY not in obs:
            raise KeyError(f"'{LIBERO_STATE_KEY}' missing from the observation")
        state = np.asarray(obs[LIBERO_STATE_KEY])
        if state.shape != (self.base.obs_dim,) or state.dtype.kind != "f":
            raise ValueError(
                f"'{LIBERO_STATE_KEY}' must be {self.base.obs_dim} floats, got {state.dtype} "
                f"{state.shape}"
            )
        if not isinstance(obs.get("prompt"), str):
            raise TypeError(f"'prompt' must be a string, got {type(obs.get('prompt')).__name__}")

    def infer(self, obs: dict, *, noise: np.ndarray | None = None) -> dict[str, np.ndarray]:
        self._check(obs)
        self.calls += 1
        shape = (PI0_HORIZON, PI0_WIDTH)
        if noise is None:
            w = torch.randn(1, *shape, generator=self.rng).numpy()
            single = True
        else:
            w = np.asarray(noise, np.float32)
            single = w.shape == shape
            if single:
                w = w[None]
            if w.ndim != 3 or w.shape[1:] != shape or len(w) < 1 or not np.isfinite(w).all():
                raise ValueError(f"'noise' must be finite [50, 32] or [N, 50, 32], got {w.shape}")
        n, base = len(w), self.base
        H, A = base.horizon, base.action_dim
        # the base's noise: the first H rows and A columns of pi0's chunk-shaped noise
        z = torch.from_numpy(np.ascontiguousarray(w[:, :H, :A]).reshape(n, H * A))
        norm = base.normalization
        state = np.asarray(obs[LIBERO_STATE_KEY], np.float64)
        x = norm.normalize_obs(state)[None].repeat(n, 0).astype(np.float32)
        if self.frames:
            size = base.observation_spec[self.frames[0]].shape[:2]
            from pss.remote.obs_map import resize_image

            img = resize_image(np.asarray(obs[LIBERO_IMAGE_KEYS[0]]), size, "stretch")
            inputs: Any = {
                **base.observation_spec.without_images().split(x),
                self.frames[0]: np.repeat(img[None], n, 0),
            }
        else:
            inputs = torch.from_numpy(x)
        with torch.no_grad():
            chunk = base.decode(inputs, z).cpu().numpy()  # [n, H, A], normalized
        self.decodes += n
        acts = norm.unnormalize_action(chunk).astype(np.float32)
        out = np.zeros((n, PI0_HORIZON, PI0_WIDTH), np.float32)
        out[:, :H, :A] = acts
        out[:, H:, :A] = acts[:, -1:, :]  # pi0 predicts all 50; the base's last action holds
        return {"actions": out[0] if single else out}


def with_noise_from_request(policy: Any) -> Callable[[dict], dict]:
    """DSRL's patch on the wire: ``infer(obs)`` that passes the request's ``"noise"`` on as
    ``policy.infer(obs, noise=...)`` (openpi's stock server calls ``infer(obs)`` only)."""

    def infer(obs: dict) -> dict:
        obs = dict(obs)
        noise = obs.pop("noise", None)
        return policy.infer(obs, noise=noise)

    return infer


class OpenpiStyleServer:
    """openpi's websocket policy server: metadata first, then ``infer`` per frame; an error is a
    text frame with the traceback, then the connection closes (1011)."""

    def __init__(
        self,
        infer: Callable[[dict], dict],
        metadata: dict | None = None,
        host: str = "127.0.0.1",
        port: int = 0,
    ) -> None:
        from websockets.sync.server import serve

        self.infer, self.metadata = infer, dict(metadata or {})
        self.errors: list[str] = []
        self._srv = serve(self._handle, host, port, compression=None, max_size=None)
        self.host, self.port = self._srv.socket.getsockname()[:2]
        self._thread = threading.Thread(target=self._srv.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def start(self) -> OpenpiStyleServer:
        self._thread.start()
        return self

    def _handle(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed

        ws.send(pack(self.metadata))
        prev_total = None
        while True:
            try:
                t0 = time.monotonic()
                obs = unpack(ws.recv())
                t_infer = time.monotonic()
                action = dict(self.infer(obs))
                timing = {"infer_ms": 1e3 * (time.monotonic() - t_infer)}
                if prev_total is not None:
                    timing["prev_total_ms"] = 1e3 * prev_total
                action["server_timing"] = timing
                ws.send(pack(action))
                prev_total = time.monotonic() - t0
            except ConnectionClosed:
                return
            except Exception:  # noqa: BLE001 - openpi answers any error this way, then closes
                self.errors.append(traceback.format_exc())
                try:
                    ws.send(self.errors[-1])
                    ws.close(1011, "Internal server error. Traceback included in previous frame.")
                except ConnectionClosed:
                    pass
                return

    def serve_forever(self) -> None:
        self._srv.serve_forever()

    def stop(self) -> None:
        self._srv.shutdown()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
