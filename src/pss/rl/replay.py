"""Replay of latent transitions ``(s, a, r, s', d)`` with ``d`` true only for real termination
(never for time-limit truncation). For PSS ``a`` is z, for full latent it is w.

Observations follow an :class:`~pss.observation.ObservationSpec`: one tensor per feature at the
feature's dtype: float32 vector features on ``device``; uint8 image features in host memory, a
quarter of float32's bytes, each frame once (:mod:`pss.rl.frames`), moved to ``device`` per
sampled batch. At 64x64x3 one camera costs 1.25 x 12,288 bytes of frames plus two 8-byte
serials per transition, against 24,576 bytes for two copies (docs/visual.md)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from pss.errors import PSSError
from pss.observation import STATE, ObservationSpec
from pss.rl.encoders import ObsTensor, map_obs
from pss.rl.frames import FrameStore
from pss.utils.common import available_memory_bytes


@dataclass(frozen=True)
class Batch:
    """Tensors with leading shape ``[..., B]``: obs, action, reward, next_obs, done (float).
    ``obs`` and ``next_obs`` are ``{feature: tensor}`` (or one tensor for a one-feature spec)."""

    obs: ObsTensor
    action: Tensor
    reward: Tensor
    next_obs: ObsTensor
    done: Tensor

    def map(self, fn: Callable[[Tensor], Tensor]) -> Batch:
        """``fn`` applied to every tensor, observation features included."""
        return Batch(
            map_obs(self.obs, fn),
            fn(self.action),
            fn(self.reward),
            map_obs(self.next_obs, fn),
            fn(self.done),
        )

    def __getitem__(self, i) -> Batch:
        return self.map(lambda x: x[i])


FRAMES_PER_TRANSITION = 1.25
"""Default frame slots per transition slot for image features: one frame per transition
(the next observation is the next transition's observation) plus a quarter for the frames
that end episodes (an episode's last next observation is not the reset observation). With
``3 n`` slots more for a batch of ``n`` rows (the chains' first frames and the batch being
written), episodes of four or more transitions never drop a transition early: a full window
of ``capacity`` transitions uses at most ``capacity (1 + 1/4) + 2 n`` frames."""


class ReplayBuffer:
    """A ring buffer of fixed capacity, stored as tensors (see the module docstring).

    Image features go to a :class:`~pss.rl.frames.FrameStore` each: a transition keeps the
    serials of its two frames, and an observation byte-equal to the previous batch's next
    observation in the same row reuses that frame instead of storing a copy. When the frame
    ring must overwrite a frame that a live transition still uses, the oldest transitions are
    dropped first; with ``frames_per_transition`` 1.25 that happens only for episodes shorter
    than four transitions. The frames are allocated at the first :meth:`add`, which fixes the
    batch size ``n`` they leave room for. Live transitions are the ring span
    ``[ptr - size, ptr)``.
    """

    def __init__(
        self,
        capacity: int,
        obs_spec: ObservationSpec,
        act_dim: int,
        device: torch.device | str = "cpu",
        frames_per_transition: float = FRAMES_PER_TRANSITION,
        noise_dim: int | None = None,
    ) -> None:
        if capacity < 1:
            raise PSSError(f"field 'replay_capacity' must be >= 1, got {capacity}")
        if not isinstance(obs_spec, ObservationSpec):
            raise PSSError(
                f"ReplayBuffer takes an ObservationSpec, got {type(obs_spec).__name__} "
                "(a flat state of width n is ObservationSpec.state(n))"
            )
        self.capacity, self.device, self.spec = int(capacity), torch.device(device), obs_spec
        z = lambda *s: torch.zeros(*s, dtype=torch.float32, device=self.device)  # noqa: E731

        def feature_store(f) -> Tensor:
            if f.dtype == "uint8":
                return torch.zeros(capacity, *f.shape, dtype=torch.uint8)
            return z(capacity, *f.shape)

        images = set(obs_spec.image_features)
        vectors = [(n, f) for n, f in obs_spec.items() if n not in images]
        self.obs = {n: feature_store(f) for n, f in vectors}
        self.next_obs = {n: feature_store(f) for n, f in vectors}
        self.frames_per_transition = float(frames_per_transition)
        self.images = tuple(obs_spec.image_features)
        self.frames: dict[str, FrameStore] = {}
        """Per image feature, its frames (from the first add); ``obs_ref`` / ``next_ref`` hold
        each transition slot's two serials."""
        self.obs_ref = {n: torch.zeros(capacity, dtype=torch.int64) for n in images}
        self.next_ref = {n: torch.zeros(capacity, dtype=torch.int64) for n in images}
        self._last_next: dict[str, np.ndarray] = {
            n: np.zeros(0, np.int64) for n in images
        }  # the previous add's next-observation serials, row by row
        self.action, self.reward, self.done = z(capacity, act_dim), z(capacity), z(capacity)
        self.noise = z(capacity, noise_dim) if noise_dim is not None else None
        """With ``noise_dim``: each transition's full latent ``w [D]`` beside its action, so
        that a new steering basis can re-express the actions (:meth:`reexpress`)."""
        self.ptr = 0
        self.size = 0
        self.filled = 0
        """Slots written at least once (``size`` unless transitions were dropped early)."""

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward, next_obs, done, noise=None) -> None:
        """Append a batch of transitions (``[n, ...]`` arrays; observations a dict following the
        spec, or one array for a one-feature spec), overwriting the oldest. ``noise [n, D]``:
        the decoded latents, which a buffer made with ``noise_dim`` requires."""
        obs = self.spec.as_dict(obs_numpy(obs), batched=True, what="replay observation")
        next_obs = self.spec.as_dict(
            obs_numpy(next_obs), batched=True, what="replay next observation"
        )
        arrays = [
            torch.as_tensor(np.asarray(x), dtype=torch.float32, device=self.device)
            for x in (action, reward, done)
        ]
        n = arrays[0].shape[0]
        if self.noise is not None:
            if noise is None or tuple(np.shape(noise)) != (n, self.noise.shape[1]):
                raise PSSError(
                    f"replay 'noise' must have shape [{n}, {self.noise.shape[1]}] (this buffer "
                    f"keeps each transition's latent w), got "
                    f"{None if noise is None else list(np.shape(noise))}"
                )
            arrays.append(
                torch.as_tensor(np.asarray(noise), dtype=torch.float32, device=self.device)
            )
        skip = 0  # rows of a batch longer than the ring that are overwritten within it
        if n > self.capacity:
            # A ring overwrites its oldest rows: of a batch longer than the ring only the last
            # `capacity` rows survive, and writing them all would scatter duplicate indices,
            # whose winner torch leaves unspecified. They land where a row-by-row write puts
            # them, so the pointer advances by the whole batch.
            skip = n - self.capacity
            keep = slice(skip, n)
            obs = {k: v[keep] for k, v in obs.items()}
            next_obs = {k: v[keep] for k, v in next_obs.items()}
            arrays = [x[keep] for x in arrays]
            n = self.capacity
        refs = self._store_frames(obs, next_obs, n, skip) if self.images else {}
        idx = (torch.arange(n, device=self.device) + self.ptr + skip) % self.capacity
        bufs = (self.action, self.reward, self.done, *(() if self.noise is None else (self.noise,)))
        for buf, x in zip(bufs, arrays, strict=True):
            buf[idx] = x
        for stores, o in ((self.obs, obs), (self.next_obs, next_obs)):
            for name, buf in stores.items():
                buf[idx.to(buf.device)] = torch.as_tensor(
                    o[name], dtype=buf.dtype, device=buf.device
                )
        for name, (o_ref, n_ref) in refs.items():
            self.obs_ref[name][idx.cpu()] = torch.as_tensor(o_ref)
            self.next_ref[name][idx.cpu()] = torch.as_tensor(n_ref)
        self.ptr = (self.ptr + skip + n) % self.capacity
        self.size = min(self.size + n, self.capacity)
        self.filled = min(self.filled + n, self.capacity)

    def _store_frames(
        self, obs, next_obs, n: int, skip: int = 0
    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Write the batch's new frames (``n`` rows, the last of ``skip + n`` added), dropping
        the oldest transitions whose frames they overwrite; returns ``(obs serials, next
        serials)`` per image feature."""
        if not self.frames:
            self._allocate_frames(int(np.ceil(self.capacity * self.frames_per_transition)) + 3 * n)
        plan = {}
        for name, store in self.frames.items():
            if 3 * n > store.slots:  # the reused serials are among the last n written
                rows = f"{n}" if not skip else f"{skip + n} (its last {n} kept)"
                raise PSSError(
                    f"replay: a batch of {rows} image observations needs {3 * n} frame slots; this "
                    f"buffer has {store.slots}, sized at its first batch (add at most "
                    f"{store.slots // 3} rows at once)"
                )
            o = np.ascontiguousarray(obs[name])
            last = self._last_next[name]
            reuse = store.equal_rows(last, o) if len(last) == n else np.zeros(n, dtype=bool)
            fresh = int((~reuse).sum()) + n
            store.reserve_for(fresh)  # before anything changes: a refusal loses nothing
            plan[name] = (o, reuse, store.count + fresh - store.slots)  # serials below: gone
        self._drop_before({name: threshold for name, (_, _, threshold) in plan.items()}, incoming=n)
        refs = {}
        for name, (o, reuse, _) in plan.items():
            store = self.frames[name]
            o_ref = np.empty(n, np.int64)
            if reuse.any():
                o_ref[reuse] = self._last_next[name][reuse]
            o_ref[~reuse] = store.write(o[~reuse])
            n_ref = store.write(np.ascontiguousarray(next_obs[name]))
            self._last_next[name] = n_ref
            refs[name] = (o_ref, n_ref)
        return refs

    def _allocate_frames(self, slots: int) -> None:
        self.frames = {
            n: FrameStore(slots, self.spec[n].shape, afford=self._afford) for n in self.images
        }

    def _afford(self, extra: int) -> None:
        """Refuse, in one line, a growth of the frames the machine has no memory for, rather
        than be killed by the kernel part-way through a run."""
        free = available_memory_bytes()
        if free is None or extra <= free:
            return
        # frame bytes per transition at full size (the stores may not exist yet: first growth)
        per = self.frames_per_transition * sum(self.spec[n].size for n in self.images)
        # what is held stays; the last growth holds the old and the new block at once, so half
        # of what is held plus free fits
        held = sum(len(s.frames) * s.frame_bytes for s in self.frames.values())
        fit = int((held + free) / per / 2)
        raise PSSError(
            f"field 'replay_capacity': the replay's frames need {extra / 2**30:.1f} GiB more "
            f"(up to {per * self.capacity / 2**30:.1f} GiB for {self.capacity:,} transitions), "
            f"and this machine has {free / 2**30:.1f} GiB free; pass --replay-capacity "
            f"{max(fit, 1):,} or less"
        )

    def _drop_before(self, threshold: dict[str, int], incoming: int) -> None:
        """Drop the oldest live transitions up to the youngest one that uses a frame serial
        below its feature's ``threshold`` (those frames are about to be overwritten). The
        ``incoming`` transitions' slots are overwritten anyway and are not counted."""
        keep = min(self.size, self.capacity - incoming)  # what survives the ring's overwrite
        if keep <= 0:
            return
        live = (self.ptr - keep + torch.arange(keep)) % self.capacity  # oldest first
        stale = torch.zeros(keep, dtype=torch.bool)
        for name, t in threshold.items():
            stale |= (self.obs_ref[name][live] < t) | (self.next_ref[name][live] < t)
        if stale.any():
            drop = int(torch.nonzero(stale)[-1]) + 1
            self.size = min(self.size, keep) - drop

    def sample(
        self, n_batches: int, batch_size: int, generator: torch.Generator | None = None
    ) -> Batch:
        """``n_batches`` batches at once, shapes ``[n_batches, batch_size, ...]`` (uniform, with replacement)."""
        if self.size == 0:
            raise PSSError("cannot sample from an empty replay buffer")
        idx = torch.randint(
            0, self.size, (n_batches, batch_size), generator=generator, device=self.device
        )
        if self.size < self.capacity:  # the live span, which starts at slot 0 unless dropped
            idx = (idx + (self.ptr - self.size)) % self.capacity
        return Batch(
            self._rows(self.obs, self.obs_ref, idx),
            self.action[idx],
            self.reward[idx],
            self._rows(self.next_obs, self.next_ref, idx),
            self.done[idx],
        )

    def _rows(self, stores: dict[str, Tensor], refs: dict[str, Tensor], idx: Tensor) -> ObsTensor:
        rows = {}
        for n in self.spec:
            if n in self.obs_ref:  # an image: the frames of the slots' serials
                rows[n] = self.frames[n].read(refs[n][idx.cpu()]).to(self.device, non_blocking=True)
            else:
                buf = stores[n]
                rows[n] = buf[idx.to(buf.device)].to(self.device, non_blocking=True)
        # the one-feature state spec samples one tensor, as before observation specs
        return rows[STATE] if self.spec.is_state else rows

    def live_order(self) -> np.ndarray:
        """Slots of the live transitions, oldest first."""
        return ((self.ptr - self.size + np.arange(self.size)) % self.capacity).astype(np.int64)

    def newest_obs(self, n: int) -> ObsTensor:
        """The observations of the newest ``min(n, len)`` transitions, oldest first (frames
        included, on the buffer's device): what a re-probe measures the decoder at."""
        if self.size == 0:
            raise PSSError("the replay buffer is empty")
        idx = torch.as_tensor(self.live_order()[-n:], device=self.device)
        return self._rows(self.obs, self.obs_ref, idx)

    def reexpress(self, Vk: Tensor, bound: float) -> None:
        """Replace every stored action by ``clip(w V_k, -bound, bound)``: the coordinates of the
        stored latents in a new steering basis ``Vk [D, k]`` (paper Eq. pss read backwards,
        ``z = V_k^T w``), so no transition is thrown away when the basis changes."""
        if self.noise is None:
            raise PSSError("reexpress needs a buffer that keeps the latents (noise_dim)")
        if tuple(Vk.shape) != (self.noise.shape[1], self.action.shape[1]):
            raise PSSError(
                f"reexpress: the basis must be [D={self.noise.shape[1]}, "
                f"k={self.action.shape[1]}], got {list(Vk.shape)}"
            )
        n = self.filled
        z = self.noise[:n] @ Vk.to(self.noise)
        self.action[:n] = z.clamp(-bound, bound)

    def bytes_per_transition(self) -> float:
        """Bytes this buffer holds per transition slot once full, frames included (its size at
        ``capacity`` divided by ``capacity``; the frames grow to that as they are written);
        before the first add, without the batch's ``3 n`` frames."""
        if self.images and not self.frames:
            return _allocated_bytes(self, int(np.ceil(self.capacity * self.frames_per_transition)))
        return _allocated_bytes(self, None)

    def _tensors(self) -> list[Tensor]:
        return [
            *self.obs.values(),
            *self.next_obs.values(),
            *self.obs_ref.values(),
            *self.next_ref.values(),
            self.action,
            self.reward,
            self.done,
            *(() if self.noise is None else (self.noise,)),
        ]

    def _keys(self, which: str) -> dict[str, str]:
        """npz member per vector feature: ``obs`` / ``next_obs`` for the state spec (the files
        written before observation specs), ``obs.<feature>`` otherwise."""
        if self.spec.is_state:
            return {STATE: which}
        return {n: f"{which}.{n}" for n in self.spec if n not in self.obs_ref}

    # io ---------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """The written part as an ``.npz`` (written aside, then renamed into place): slots
        ``[0, filled)`` at their positions, and each image feature's written frames with the
        serial counters, so that a resumed run adds, drops and samples as an unbroken one."""
        from pss.utils.common import save_npz

        n = self.filled
        members = {
            key: stores[name][:n].cpu().numpy()
            for which, stores in (("obs", self.obs), ("next_obs", self.next_obs))
            for name, key in self._keys(which).items()
        }
        for name, store in self.frames.items():
            members[f"frame_slots.{name}"] = store.slots
            members[f"frames.{name}"] = store.frames[: store.filled].numpy()
            members[f"frame_count.{name}"] = store.count
            members[f"obs_ref.{name}"] = self.obs_ref[name][:n].numpy()
            members[f"next_ref.{name}"] = self.next_ref[name][:n].numpy()
            members[f"last_next.{name}"] = self._last_next[name]
        if self.images:
            members["filled"] = n
        if self.noise is not None:
            members["noise"] = self.noise[:n].cpu().numpy()
        save_npz(
            path,
            **members,
            action=self.action[:n].cpu().numpy(),
            reward=self.reward[:n].cpu().numpy(),
            done=self.done[:n].cpu().numpy(),
            ptr=self.ptr,
            size=self.size,
            capacity=self.capacity,
        )

    def load(self, path: str | Path) -> None:
        """Read a file :meth:`save` wrote (``allow_pickle=False``); a damaged file, or one of
        another buffer shape, is one :class:`PSSError` line."""
        from pss.utils.common import load_npz

        obs_keys = [
            (stores, name, key)
            for which, stores in (("obs", self.obs), ("next_obs", self.next_obs))
            for name, key in self._keys(which).items()
        ]
        keys = (*(k for _, _, k in obs_keys), "action", "reward", "done", "ptr", "size", "capacity")
        keys = (*keys, *(("noise",) if self.noise is not None else ()))
        f = load_npz(path, "replay file", (*keys, *(("filled",) if self.images else ())))
        # a buffer saved before its first add has no frames yet
        framed = [n for n in self.images if f"frame_slots.{n}" in f]
        parts = ("frame_slots", "frames", "frame_count", "obs_ref", "next_ref", "last_next")
        try:
            size, ptr, cap = int(f["size"]), int(f["ptr"]), int(f["capacity"])
            n = int(f["filled"]) if self.images else size
            counts = {m: int(f[f"frame_count.{m}"]) for m in framed}
            slots = {m: int(f[f"frame_slots.{m}"]) for m in framed}
        except (TypeError, ValueError, KeyError):
            raise PSSError(
                f"replay file '{path}' is damaged (its counters are missing or not numbers)"
            ) from None
        shapes_ok = (
            cap == self.capacity
            and all(f[k].shape == (n, *stores[name].shape[1:]) for stores, name, k in obs_keys)
            and f["action"].shape == (n, self.action.shape[1])
            and f["reward"].shape == (n,)
            and f["done"].shape == (n,)
            and (self.noise is None or f["noise"].shape == (n, self.noise.shape[1]))
            and 0 <= ptr < max(cap, 1)
            and 0 <= size <= n <= cap
            and (len(framed) == len(self.images) or (not framed and n == 0))
            and all(f"{part}.{m}" in f for m in framed for part in parts)
            and len(set(slots.values())) <= 1
            and all(
                f[f"frames.{m}"].shape == (min(counts[m], slots[m]), *self.spec[m].shape)
                and f[f"obs_ref.{m}"].shape == (n,)
                and f[f"next_ref.{m}"].shape == (n,)
                and f[f"last_next.{m}"].ndim == 1
                and 3 <= slots[m]
                for m in framed
            )
        )
        if shapes_ok and framed and size:  # the live transitions' frames are all present
            live = (ptr - size + np.arange(size)) % cap
            for m in framed:
                refs = np.concatenate([f[f"obs_ref.{m}"][live], f[f"next_ref.{m}"][live]])
                if refs.min() < max(0, counts[m] - slots[m]) or refs.max() >= counts[m]:
                    raise PSSError(
                        f"replay file '{path}' is damaged (feature '{m}': a transition names a "
                        "frame the file does not hold)"
                    )
        if not shapes_ok:
            raise PSSError(
                f"replay file '{path}' does not match this run's buffer (capacity "
                f"{self.capacity}, observation {self.spec.describe()}, action "
                f"{self.action.shape[1]})"
            )
        for name in ("action", "reward", "done", *(("noise",) if self.noise is not None else ())):
            getattr(self, name)[:n] = torch.as_tensor(f[name], device=self.device)
        for stores, name, k in obs_keys:
            buf = stores[name]
            buf[:n] = torch.as_tensor(f[k], dtype=buf.dtype, device=buf.device)
        self.frames = {}
        if framed:
            self._allocate_frames(slots[framed[0]])
        for name, store in self.frames.items():
            store.restore(f[f"frames.{name}"], counts[name])
            self.obs_ref[name][:n] = torch.as_tensor(f[f"obs_ref.{name}"], dtype=torch.int64)
            self.next_ref[name][:n] = torch.as_tensor(f[f"next_ref.{name}"], dtype=torch.int64)
            self._last_next[name] = np.asarray(f[f"last_next.{name}"], np.int64)
        self.ptr, self.size, self.filled = ptr, size, n


def _allocated_bytes(rb: ReplayBuffer, planned_slots: int | None) -> float:
    """``rb``'s bytes per transition slot; ``planned_slots`` counts frames not yet allocated."""
    total = sum(t.numel() * t.element_size() for t in rb._tensors())
    total += sum(s.slots * s.frame_bytes for s in rb.frames.values())  # at full size
    if planned_slots is not None:
        total += sum(planned_slots * rb.spec[n].size for n in rb.images)
    return total / rb.capacity


def obs_numpy(obs):
    """Tensors (a dict of them or one) as numpy: the spec's checks, a re-probe's decodes."""
    if isinstance(obs, Mapping):
        return {k: v.cpu().numpy() if isinstance(v, Tensor) else v for k, v in obs.items()}
    return obs.cpu().numpy() if isinstance(obs, Tensor) else obs
