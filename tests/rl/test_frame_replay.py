"""The replay of image observations stores each frame once (pss.rl.frames): checked against
a plain two-copies ring written here, on streams whose frames encode the transition they
belong to, so that a wrong, stale or shifted frame shows in the sampled batch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pss.errors import PSSError
from pss.observation import Feature, ObservationSpec
from pss.rl.replay import ReplayBuffer

SPEC = ObservationSpec({"image.cam": Feature((4, 4, 3), "uint8", "image"), "state": Feature((2,))})


def _frame(tag: int) -> np.ndarray:
    """A 4x4x3 frame that names ``tag`` (three base-256 digits), so any two differ."""
    digits = np.array([tag % 256, (tag // 256) % 256, tag // 65536], np.uint8)
    return np.broadcast_to(digits, (4, 4, 3)).copy()


class _Stream:
    """``n`` envs stepping episodes of the given lengths: row i's observation is the previous
    next observation of row i unless its episode just ended (then a fresh reset frame)."""

    def __init__(self, n: int, lengths, seed: int = 0) -> None:
        self.n, self.rng, self.lengths = n, np.random.default_rng(seed), lengths
        self.tag = 0
        self.obs = [self._new() for _ in range(n)]
        self.left = [self._length() for _ in range(n)]

    def _new(self) -> np.ndarray:
        self.tag += 1
        return _frame(self.tag)

    def _length(self) -> int:
        lo, hi = self.lengths
        return int(self.rng.integers(lo, hi + 1))

    def batch(self, step: int):
        nxt = [self._new() for _ in range(self.n)]
        obs = np.stack(self.obs)
        out = {
            "obs": {"image.cam": obs, "state": np.full((self.n, 2), step, np.float32)},
            "action": np.arange(self.n, dtype=np.float32)[:, None] + 100 * step,
            "reward": np.full(self.n, step, np.float32),
            "next_obs": {"image.cam": np.stack(nxt), "state": np.full((self.n, 2), step + 1.0)},
            "done": np.zeros(self.n, np.float32),
        }
        for i in range(self.n):
            self.left[i] -= 1
            if self.left[i] == 0:  # the episode ends: the next observation is a reset frame
                self.obs[i], self.left[i] = self._new(), self._length()
            else:
                self.obs[i] = nxt[i]
        return out


class _TwoCopies:
    """The plain ring: every transition keeps both frames."""

    def __init__(self, capacity: int) -> None:
        self.capacity, self.rows, self.ptr = capacity, [None] * capacity, 0

    def add(self, b) -> None:
        for i in range(len(b["reward"])):
            self.rows[self.ptr] = (
                b["obs"]["image.cam"][i],
                b["next_obs"]["image.cam"][i],
                float(b["action"][i, 0]),
            )
            self.ptr = (self.ptr + 1) % self.capacity


def _assert_samples_match_two_copies(rb: ReplayBuffer, ref: _TwoCopies, cap: int, shape, seed: int):
    """A sample of ``shape`` draws the slots ``randint(0, cap)`` draws with the same seed (the
    ring is full): each row's frames and action must be what the two-copies ring holds there."""
    batch = rb.sample(*shape, torch.Generator().manual_seed(seed))
    idx = torch.randint(0, cap, shape, generator=torch.Generator().manual_seed(seed))
    for j, slot in enumerate(idx.flatten().tolist()):
        o, nx, a = ref.rows[slot]
        k = np.unravel_index(j, shape)
        assert float(batch.action[k][0]) == a
        np.testing.assert_array_equal(batch.obs["image.cam"][k].numpy(), o)
        np.testing.assert_array_equal(batch.next_obs["image.cam"][k].numpy(), nx)


def _add(rb: ReplayBuffer, b) -> None:
    rb.add(b["obs"], b["action"], b["reward"], b["next_obs"], b["done"])


def test_long_episodes_store_each_frame_once_and_sample_what_two_copies_would():
    cap, n = 40, 4
    rb, ref, stream = ReplayBuffer(cap, SPEC, 1), _TwoCopies(cap), _Stream(n, (6, 9))
    resets, last_next = 0, None
    for step in range(30):  # 120 transitions through a ring of 40: it wraps three times
        b = stream.batch(step)
        _add(rb, b)
        ref.add(b)
        if step:
            resets += int((b["obs"]["image.cam"] != last_next).any(axis=(1, 2, 3)).sum())
        last_next = b["next_obs"]["image.cam"]
    # one frame per transition, plus the first observations and one per reset
    assert rb.frames["image.cam"].count == 30 * n + n + resets
    assert len(rb) == cap  # episodes of 6+ transitions never drop one early
    _assert_samples_match_two_copies(rb, ref, cap, (3, 50), seed=3)


def test_one_transition_episodes_drop_the_oldest_and_never_serve_an_overwritten_frame():
    cap, n = 40, 4
    rb, ref, stream = ReplayBuffer(cap, SPEC, 1), _TwoCopies(cap), _Stream(n, (1, 2), seed=1)
    slots = int(np.ceil(cap * 1.25)) + 3 * n  # the store's size for batches of n
    serials, count, last_next = [], 0, None  # an independent count of the frames written
    for step in range(40):
        b = stream.batch(step)
        _add(rb, b)
        ref.add(b)
        obs_serials = []
        for i in range(n):  # observations first (reused or new), then the next observations
            reused = last_next is not None and np.array_equal(
                b["obs"]["image.cam"][i], last_next[0][i]
            )
            obs_serials.append(last_next[1][i] if reused else count)
            count += 0 if reused else 1
        nxt = list(range(count, count + n))
        count += n
        serials += list(zip(obs_serials, nxt, strict=True))
        last_next = (b["next_obs"]["image.cam"], nxt)
        # live: the newest transitions whose two frames are both still in the store
        live = 0
        for o, x in reversed(serials[-cap:]):
            if min(o, x) < count - slots:
                break
            live += 1
        assert len(rb) == live, (step, len(rb), live)
        batch = rb.sample(1, 64, torch.Generator().manual_seed(step))
        by_action = {a: (o, nx) for o, nx, a in (r for r in ref.rows if r is not None)}
        for j in range(64):
            o, nx = by_action[float(batch.action[0, j, 0])]
            np.testing.assert_array_equal(batch.obs["image.cam"][0, j].numpy(), o)
            np.testing.assert_array_equal(batch.next_obs["image.cam"][0, j].numpy(), nx)
        # the live span is the newest transitions: the sampled steps are the last of them
        assert float(batch.reward.min()) >= step - int(np.ceil(len(rb) / n)) + 1
    assert 25 <= len(rb) < cap  # most transitions need two frames: 62 slots hold 31-40


def test_a_saved_and_loaded_buffer_adds_drops_and_samples_as_the_unbroken_one(tmp_path):
    cap, n = 24, 3
    a, stream = ReplayBuffer(cap, SPEC, 1), _Stream(n, (1, 5), seed=2)
    batches = [stream.batch(s) for s in range(30)]
    for b in batches[:17]:
        _add(a, b)
    a.save(tmp_path / "r.npz")
    b_ = ReplayBuffer(cap, SPEC, 1)
    b_.load(tmp_path / "r.npz")
    _assert_same_samples(a, b_, seed=5)  # what was loaded, before anything is added
    for b in batches[17:]:
        _add(a, b)
        _add(b_, b)
        assert (a.ptr, a.size, a.filled) == (b_.ptr, b_.size, b_.filled)
    _assert_same_samples(a, b_, seed=0)
    assert a.frames["image.cam"].count == b_.frames["image.cam"].count


def _assert_same_samples(a: ReplayBuffer, b: ReplayBuffer, seed: int) -> None:
    assert (a.ptr, a.size, a.filled) == (b.ptr, b.size, b.filled)
    s1 = a.sample(2, 64, torch.Generator().manual_seed(seed))
    s2 = b.sample(2, 64, torch.Generator().manual_seed(seed))
    for which in ("obs", "next_obs"):
        for name in SPEC:
            assert torch.equal(getattr(s1, which)[name], getattr(s2, which)[name]), (which, name)
    for field in ("action", "reward", "done"):
        assert torch.equal(getattr(s1, field), getattr(s2, field)), field


def test_bytes_per_transition_at_64_px_are_about_one_frame_not_two():
    spec = ObservationSpec(
        {"image.cam": Feature((64, 64, 3), "uint8", "image"), "state": Feature((10,))}
    )
    rb = ReplayBuffer(1000, spec, 8)
    frame = 64 * 64 * 3
    # 1.25 frames, two int64 serials, state and next state, action, reward, done (float32)
    assert rb.bytes_per_transition() == 1.25 * frame + 16 + 4 * (2 * 10 + 8 + 2)
    two_copies = 2 * frame + 4 * (2 * 10 + 8 + 2)
    assert rb.bytes_per_transition() / two_copies < 0.64
    frames = np.zeros((8, 64, 64, 3), np.uint8)
    o = {"image.cam": frames, "state": np.zeros((8, 10), np.float32)}
    rb.add(o, np.zeros((8, 8)), np.zeros(8), o, np.zeros(8))
    assert rb.frames["image.cam"].frames.dtype == torch.uint8  # allocated at the first add
    assert rb.bytes_per_transition() == (1250 + 3 * 8) * frame / 1000 + 16 + 4 * (2 * 10 + 8 + 2)


def test_bad_capacity_and_damaged_files_are_one_line(tmp_path):
    rb = ReplayBuffer(8, SPEC, 1)
    _add(rb, _Stream(1, (3, 3)).batch(0))  # sized for batches of one: 8 * 1.25 + 3 slots
    b = _Stream(5, (3, 3)).batch(0)  # within the ring's 8 rows, beyond the frames' 13 slots
    with pytest.raises(
        PSSError,
        match=r"a batch of 5 image observations needs 15 frame slots; "
        r"this buffer has 13, .* at most 4 rows",
    ):
        _add(rb, b)
    assert len(rb) == 1 and rb.frames["image.cam"].count == 2  # nothing half-written
    ok = ReplayBuffer(20, SPEC, 1)
    _add(ok, b)
    ok.save(tmp_path / "r.npz")
    with pytest.raises(PSSError, match="does not match this run's buffer"):
        ReplayBuffer(30, SPEC, 1).load(tmp_path / "r.npz")
    other = ObservationSpec(
        {"image.cam": Feature((8, 8, 3), "uint8", "image"), "state": Feature((2,))}
    )
    with pytest.raises(PSSError, match=r"image.cam uint8\[8, 8, 3\]"):
        ReplayBuffer(20, other, 1).load(tmp_path / "r.npz")
    from pss.utils.common import load_npz, save_npz

    members = load_npz(tmp_path / "r.npz", "replay")
    members["next_ref.image.cam"] = members["next_ref.image.cam"] + 100  # past what it holds
    save_npz(tmp_path / "refs.npz", **members)
    with pytest.raises(PSSError, match="names a frame the file does not hold"):
        ReplayBuffer(20, SPEC, 1).load(tmp_path / "refs.npz")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(PSSError, match="replay file"):
        ReplayBuffer(20, SPEC, 1).load(tmp_path / "bad.npz")


def test_the_frames_grow_as_they_are_written_and_keep_every_frame_through_the_wrap():
    from pss.rl.frames import FIRST_ROWS

    cap, n = 2000, 4  # 2,512 frame slots: the store grows 1,024 -> 2,048 -> 2,512, then wraps
    rb, ref, stream = ReplayBuffer(cap, SPEC, 1), _TwoCopies(cap), _Stream(n, (6, 9), seed=4)
    rows = []
    for step in range(600):  # 2,400 transitions: the ring wraps once
        b = stream.batch(step)
        _add(rb, b)
        ref.add(b)
        rows.append(len(rb.frames["image.cam"].frames))
    store = rb.frames["image.cam"]
    assert rows[0] == FIRST_ROWS and sorted(set(rows)) == [FIRST_ROWS, 2 * FIRST_ROWS, store.slots]
    assert store.count > store.slots  # it wrapped after growing
    _assert_samples_match_two_copies(rb, ref, cap, (4, 100), seed=1)


def test_a_grown_buffer_saves_and_loads_exactly(tmp_path):
    cap, n = 2000, 4
    a, stream = ReplayBuffer(cap, SPEC, 1), _Stream(n, (2, 7), seed=6)
    batches = [stream.batch(s) for s in range(560)]
    for b in batches[:300]:  # past the first 1,024 frames, before the ring wraps
        _add(a, b)
    assert len(a.frames["image.cam"].frames) == 2048
    a.save(tmp_path / "r.npz")
    b_ = ReplayBuffer(cap, SPEC, 1)
    b_.load(tmp_path / "r.npz")
    _assert_same_samples(a, b_, seed=2)
    for b in batches[300:]:  # both grow to full size and wrap the same way
        _add(a, b)
        _add(b_, b)
    _assert_same_samples(a, b_, seed=3)
    # saved again once full and wrapped: the file holds exactly `slots` frames
    assert a.frames["image.cam"].count > a.frames["image.cam"].slots
    a.save(tmp_path / "full.npz")
    c = ReplayBuffer(cap, SPEC, 1)
    c.load(tmp_path / "full.npz")
    assert len(c.frames["image.cam"].frames) == a.frames["image.cam"].slots
    _assert_same_samples(a, c, seed=4)
    for b in batches[:40]:  # and adds on as the unbroken one
        _add(a, b)
        _add(c, b)
    _assert_same_samples(a, c, seed=5)


def test_a_million_transition_camera_replay_holds_only_the_frames_written():
    from pss.rl.frames import FIRST_ROWS

    spec = ObservationSpec(
        {"image.cam": Feature((64, 64, 3), "uint8", "image"), "state": Feature((10,))}
    )
    rb = ReplayBuffer(1_000_000, spec, 8)  # the config's default capacity: 15 GB at full size
    o = {"image.cam": np.zeros((4, 64, 64, 3), np.uint8), "state": np.zeros((4, 10), np.float32)}
    rb.add(o, np.zeros((4, 8)), np.zeros(4), o, np.zeros(4))
    store = rb.frames["image.cam"]
    assert store.slots == 1_250_012 and len(store.frames) == FIRST_ROWS  # 12.6 MB, not 15 GB
    assert rb.bytes_per_transition() > 1.25 * 64 * 64 * 3  # what it holds once full


def test_a_growth_the_machine_cannot_hold_is_one_line_and_loses_nothing(monkeypatch):
    import pss.rl.replay as replay

    # one-transition episodes: every row brings two fresh frames, 16 a batch of 8. The store
    # has 2,057 slots (ceil(1,626 x 1.25) + 3 x 8) and grows 1,024 -> 2,048 -> 2,057; the batch
    # that needs the last growth also overwrites the oldest frames, so it would drop the
    # oldest transitions if the growth were refused after the drop
    rb, stream = ReplayBuffer(1626, SPEC, 1), _Stream(8, (1, 1), seed=7)
    step = 0
    while rb.frames.get("image.cam") is None or rb.frames["image.cam"].count < 2048:
        _add(rb, stream.batch(step))
        step += 1
    store = rb.frames["image.cam"]
    assert store.slots == 2057 and len(store.frames) == 2048 and store.count == 2048
    before = (len(rb), rb.ptr, store.count)
    want = rb.sample(1, 32, torch.Generator().manual_seed(0))
    monkeypatch.setattr(replay, "available_memory_bytes", lambda: 10_000)
    # what fits: half of the 2,048 frames held plus the 10,000 bytes free, at 1.25 frames of
    # 48 bytes a transition
    fit = int((2048 * 48 + 10_000) / (1.25 * 48) / 2)
    with pytest.raises(
        PSSError,
        match=rf"^field 'replay_capacity': the replay's frames need 0.0 GiB more \(up to 0.0 GiB "
        rf"for 1,626 transitions\), and this machine has 0.0 GiB free; pass --replay-capacity "
        rf"{fit:,} or less$",
    ):
        _add(rb, stream.batch(step))
    assert (len(rb), rb.ptr, store.count) == before and len(store.frames) == 2048
    got = rb.sample(1, 32, torch.Generator().manual_seed(0))
    assert torch.equal(want.obs["image.cam"], got.obs["image.cam"])
    assert torch.equal(want.next_obs["image.cam"], got.next_obs["image.cam"])
    monkeypatch.setattr(replay, "available_memory_bytes", lambda: None)  # unknown: no check
    _add(rb, stream.batch(step))
    assert len(store.frames) == 2057 and store.count == 2064  # grown, and wrapped


@pytest.mark.parametrize("first", [0, 3])
def test_a_batch_longer_than_the_ring_keeps_its_last_rows_where_a_row_by_row_ring_puts_them(first):
    cap = 5
    rb, ref, stream = ReplayBuffer(cap, SPEC, 1), _TwoCopies(cap), _Stream(12, (6, 9), seed=8)
    if first:  # start the long batches part-way round the ring
        small = _Stream(first, (1, 3), seed=9).batch(0)
        _add(rb, small)
        ref.add(small)
    counts = []
    for step in (1, 2):  # a second long batch continues the first's episodes: frames reused
        b = stream.batch(step)
        _add(rb, b)
        ref.add(b)
        assert (len(rb), rb.filled, rb.ptr) == (cap, cap, ref.ptr)
        _assert_samples_match_two_copies(rb, ref, cap, (2, 20), seed=3 + step)
        # the actions sampled are those of the kept rows, never of the overwritten ones
        batch = rb.sample(1, 200, torch.Generator().manual_seed(4))
        assert set(batch.action[..., 0].flatten().tolist()) == set(b["action"][-cap:, 0].tolist())
        counts.append(rb.frames["image.cam"].count)
    # each kept row's observation is the previous batch's next observation of the same row, so
    # the second batch writes only its cap next frames
    assert counts[1] - counts[0] == cap


def test_a_state_batch_longer_than_the_ring_keeps_its_last_rows_in_every_field(tmp_path):
    spec = ObservationSpec.state(2)
    rb = ReplayBuffer(4, spec, 1, noise_dim=3)
    n = 10
    obs = np.arange(2 * n, dtype=np.float32).reshape(n, 2)
    act = np.arange(n, dtype=np.float32)[:, None]
    done = (np.arange(n) % 3 == 0).astype(np.float32)
    rb.add(obs, act, 10 * act[:, 0], obs + 1, done, noise=np.repeat(act, 3, axis=1) + 0.5)
    # row i of 10 goes to slot i % 4 in a row-by-row ring: rows 6..9 land in slots 2, 3, 0, 1
    rows = [8, 9, 6, 7]
    assert rb.action[:, 0].tolist() == rows
    assert rb.reward.tolist() == [10.0 * r for r in rows]
    assert rb.done.tolist() == [float(r % 3 == 0) for r in rows]
    assert rb.noise.tolist() == [[r + 0.5] * 3 for r in rows]
    assert rb.obs["state"][:, 0].tolist() == [2.0 * r for r in rows]
    assert rb.next_obs["state"][:, 0].tolist() == [2.0 * r + 1 for r in rows]
    assert (rb.ptr, len(rb), rb.filled) == (10 % 4, 4, 4)
    rb.save(tmp_path / "r.npz")
    back = ReplayBuffer(4, spec, 1, noise_dim=3)
    back.load(tmp_path / "r.npz")
    assert (back.ptr, len(back), back.filled) == (rb.ptr, len(rb), rb.filled)
    assert torch.equal(back.noise, rb.noise) and torch.equal(back.action, rb.action)


def test_a_batch_of_exactly_the_rings_size_and_one_beyond_a_full_ring():
    cap = 5
    rb, ref, stream = ReplayBuffer(cap, SPEC, 1), _TwoCopies(cap), _Stream(cap, (1, 3), seed=10)
    for step in range(3):  # fills, then wraps whole
        b = stream.batch(step)
        _add(rb, b)
        ref.add(b)
        assert (len(rb), rb.ptr) == (cap, ref.ptr)
    _assert_samples_match_two_copies(rb, ref, cap, (2, 20), seed=6)
    longer = _Stream(cap + 2, (1, 3), seed=11).batch(3)  # onto the full, wrapped ring
    _add(rb, longer)
    ref.add(longer)
    assert (len(rb), rb.ptr) == (cap, ref.ptr)
    _assert_samples_match_two_copies(rb, ref, cap, (2, 20), seed=7)


def test_a_refused_long_batch_is_one_line_that_names_its_rows_and_loses_nothing():
    rb = ReplayBuffer(8, SPEC, 1)
    _add(rb, _Stream(1, (3, 3)).batch(0))  # frames sized for batches of one: 13 slots
    before = (len(rb), rb.ptr, rb.filled, rb.frames["image.cam"].count)
    with pytest.raises(
        PSSError,
        match=r"a batch of 20 \(its last 8 kept\) image observations needs 24 frame slots; "
        r"this buffer has 13",
    ):
        _add(rb, _Stream(20, (3, 3)).batch(1))
    assert (len(rb), rb.ptr, rb.filled, rb.frames["image.cam"].count) == before


def test_a_long_batch_after_a_short_one_is_kept_where_it_fits_the_frames():
    # ring of 2, frames sized for batches of one (2 * 1.25 + 3 = 6 slots): a batch of 4 keeps
    # its last 2 rows, which need 6 slots, so it is taken (before, all 4 needed 12 and it was
    # refused)
    rb, ref = ReplayBuffer(2, SPEC, 1), _TwoCopies(2)
    for b in (_Stream(1, (3, 3)).batch(0), _Stream(4, (3, 3), seed=12).batch(1)):
        _add(rb, b)
        ref.add(b)
    assert (len(rb), rb.ptr) == (2, ref.ptr)
    _assert_samples_match_two_copies(rb, ref, 2, (2, 10), seed=8)
