"""Replay buffer: no cross-episode transition under gymnasium next-step autoreset, exact n-step
returns, frames stored once, cut() and state round trip."""

from __future__ import annotations

import numpy as np
import pytest

from agent.replay import ReplayBuffer

K, L = 4, 6
GAMMA = 0.9
IGNORED = 77  # the action passed on an autoreset step; must never be sampled


def _obs(ids: np.ndarray, env: np.ndarray, t: np.ndarray, subgoals: np.ndarray) -> dict[str, np.ndarray]:
    """Observations that carry a unique id (in the frame and in objects) and their position."""
    b = len(ids)
    rgb = np.zeros((b, 84, 84, 3), np.uint8)
    rgb[:, 0, 0, 0] = ids % 256
    rgb[:, 0, 0, 1] = ids // 256 % 256
    rgb[:, 0, 0, 2] = ids // 65536
    rgb[:, 1:, :, :] = (ids % 251)[:, None, None, None]
    objects = np.stack([ids % 30000, env + 1, t, np.zeros(b, np.int64)], axis=1)
    tokens = np.zeros((b, L), np.int64)
    tokens[:, 0] = 1 + env  # one instruction per env
    return {"rgb": rgb, "tokens": tokens, "objects": objects, "subgoals_done": subgoals}


def _frame_id(rgb: np.ndarray) -> np.ndarray:
    px = rgb[:, 0, 0, :].astype(np.int64)
    return px[:, 0] + 256 * px[:, 1] + 65536 * px[:, 2]


class VectorStream:
    """Hand-made vector env stream with gymnasium 1.x next-step autoreset semantics.

    Records every real transition (obs id -> reward, next obs id, done kind) as ground truth.
    """

    def __init__(self, num_envs: int, seed: int):
        self.rng = np.random.default_rng(seed)
        self.n = num_envs
        self.next_id = 1
        self.t = np.zeros(num_envs, np.int64)
        self.max_length = 8
        self.length = self.rng.integers(1, self.max_length + 1, num_envs)
        self.autoreset = np.zeros(num_envs, bool)
        self.ids = self._new_ids()
        self.episode_of: dict[int, tuple[int, int]] = {}  # obs id -> (env, episode)
        self.episode = np.zeros(num_envs, np.int64)
        for e, i in enumerate(self.ids):
            self.episode_of[int(i)] = (e, 0)
        self.step_of: dict[int, tuple[float, int, str]] = {}  # obs id -> (reward, next id, "", "term", "trunc")

    def _new_ids(self, count: int | None = None) -> np.ndarray:
        count = self.n if count is None else count
        ids = np.arange(self.next_id, self.next_id + count)
        self.next_id += count
        return ids

    def obs(self) -> dict[str, np.ndarray]:
        return _obs(self.ids, np.arange(self.n), self.t, np.minimum(self.t, 3))

    def step(self, action: np.ndarray):
        new_ids = self._new_ids()
        reward = np.zeros(self.n, np.float32)
        term = np.zeros(self.n, bool)
        trunc = np.zeros(self.n, bool)
        for e in range(self.n):
            if self.autoreset[e]:  # the action is ignored: reset, reward 0, no flags
                self.autoreset[e] = False
                self.episode[e] += 1
                self.t[e] = 0
                self.length[e] = self.rng.integers(1, self.max_length + 1)
            else:
                reward[e] = np.float32(self.rng.integers(-5, 6) / 4)
                self.t[e] += 1
                if self.t[e] == self.length[e]:
                    if self.rng.random() < 0.5:
                        term[e] = True
                    else:
                        trunc[e] = True
                    self.autoreset[e] = True
                kind = "term" if term[e] else "trunc" if trunc[e] else ""
                self.step_of[int(self.ids[e])] = (float(reward[e]), int(new_ids[e]), kind)
            self.episode_of[int(new_ids[e])] = (e, int(self.episode[e]))
        self.ids = new_ids
        return reward, term, trunc

    def expected(self, start: int, n: int, gamma: float):
        """Ground truth n-step (return, next id, discount) from obs id ``start``."""
        ret, cur = 0.0, start
        for k in range(n):
            r, nxt, kind = self.step_of[cur]
            ret += gamma**k * r
            cur = nxt
            if kind == "term":
                return ret, cur, 0.0
            if kind == "trunc":
                return ret, cur, gamma ** (k + 1)
        return ret, cur, gamma**n


def _fill(buffer: ReplayBuffer, stream: VectorStream, steps: int, rng: np.random.Generator):
    for _ in range(steps):
        obs = stream.obs()
        ignored = stream.autoreset.copy()
        action = np.where(ignored, IGNORED, rng.integers(0, 50, stream.n))
        reward, term, trunc = stream.step(action)
        buffer.add(obs, action, reward, term, trunc)
    return stream.obs()


@pytest.mark.parametrize("n_step", [1, 3])
@pytest.mark.parametrize("num_envs,capacity,steps", [(1, 64, 50), (3, 96, 400), (4, 4000, 600)])
def test_never_crosses_episodes_under_autoreset(n_step, num_envs, capacity, steps):
    rng = np.random.default_rng(n_step * 100 + num_envs)
    buf = ReplayBuffer(capacity, num_envs, max_objects=K, max_tokens=L, n_step=n_step, gamma=GAMMA)
    stream = VectorStream(num_envs, seed=num_envs)
    _fill(buf, stream, steps, rng)
    for _ in range(20):
        b = buf.sample(64, rng)
        start = _frame_id(b["obs"]["rgb"])
        nxt = _frame_id(b["next_obs"]["rgb"])
        assert not np.any(b["action"] == IGNORED), "sampled the ignored step of an autoreset"
        for i, (s, nx) in enumerate(zip(start, nxt)):
            assert stream.episode_of[int(s)] == stream.episode_of[int(nx)], "cross-episode transition"
            ret, want_next, disc = stream.expected(int(s), n_step, GAMMA)
            assert nx == want_next
            assert b["ret"][i] == pytest.approx(ret, abs=1e-5)
            assert b["discount"][i] == pytest.approx(disc, abs=1e-6)
        # Frames, objects and tokens of next_obs come from the same stored slot.
        np.testing.assert_array_equal(b["next_obs"]["objects"][:, 0], nxt % 30000)
        np.testing.assert_array_equal(b["obs"]["tokens"][:, 0], b["obs"]["objects"][:, 1])
        assert b["obs"]["objects"].dtype == np.int64 and b["action"].dtype == np.int64


def _check_starts(buf: ReplayBuffer, want: dict) -> None:
    """Sampling ``buf`` gives exactly the starts in ``want`` (start action -> return, next obs id,
    discount), each with its return and discount, and its next obs where it bootstraps."""
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(30):
        b = buf.sample(16, rng)
        for a, r, d, nx in zip(b["action"], b["ret"], b["discount"], _frame_id(b["next_obs"]["rgb"])):
            assert int(a) in want, f"start {a} must not be sampled (ignored step, dropped step or incomplete window)"
            wr, wn, wd = want[int(a)]
            assert r == pytest.approx(wr) and d == pytest.approx(wd)
            if wd > 0:
                assert nx == wn
            seen.add(int(a))
    assert seen == set(want)


def test_nstep_returns_by_hand():
    """One env, rewards 1, 2, 3, 4 then terminated; then 5, 6 truncated; n = 3, gamma = 0.5."""
    buf = ReplayBuffer(32, 1, max_objects=K, max_tokens=L, n_step=3, gamma=0.5)
    rewards = [1, 2, 3, 4, 0, 5, 6, 0, 7]  # 0 at the ignored autoreset steps
    term = [0, 0, 0, 1, 0, 0, 0, 0, 0]
    trunc = [0, 0, 0, 0, 0, 0, 1, 0, 0]
    for i, (r, te, tr) in enumerate(zip(rewards, term, trunc)):
        obs = _obs(np.array([i + 1]), np.array([0]), np.array([i]), np.array([0]))
        buf.add(obs, np.array([i]), np.array([r], np.float32), np.array([bool(te)]), np.array([bool(tr)]))
    buf.add(_obs(np.array([100]), np.array([0]), np.array([9]), np.array([0])), np.array([9]), np.array([0.0]), np.array([False]), np.array([False]))
    want = {  # start action -> (return, next obs id, discount)
        0: (1 + 0.5 * 2 + 0.25 * 3, 4, 0.125),
        1: (2 + 0.5 * 3 + 0.25 * 4, 0, 0.0),  # terminates at 3: no bootstrap
        2: (3 + 0.5 * 4, 0, 0.0),
        3: (4, 0, 0.0),
        5: (5 + 0.5 * 6, 8, 0.25),  # truncated: bootstrap from the last obs (id 8)
        6: (6, 8, 0.5),
    }
    _check_starts(buf, want)


def test_frames_stored_once():
    cap = 1000
    buf = ReplayBuffer(cap, 2, max_objects=16, max_tokens=32)
    frame = 84 * 84 * 3
    assert buf.rgb.nbytes == cap * frame
    big = [name for name, a in vars(buf).items() if isinstance(a, np.ndarray) and a.nbytes >= cap * frame]
    assert big == ["rgb"], "only one frame array may exist"
    assert frame * cap <= buf.nbytes() < 1.01 * frame * cap
    assert buf.bytes_per_100k() == 100_000 * buf.bytes_per_slot()
    assert buf.bytes_per_100k() < 1.01 * 100_000 * frame
    # The docstring figure (K = 16): 21,216 B per transition.
    assert buf.bytes_per_slot() == 21_216



def test_memory_accounting_counts_every_per_slot_array():
    """bytes_per_slot is what the buffer allocates per slot, action masks included: train.py's
    buffer (K = MAX_VISIBLE, the env mask on) costs the module docstring's 21,269 B."""
    import kitchen_mj
    from kitchen_mj import language

    buf = ReplayBuffer(1000, 4, max_objects=kitchen_mj.MAX_VISIBLE, max_tokens=language.MAX_TOKENS,
                       num_actions=kitchen_mj.NUM_ACTIONS)
    per_slot = [a for a in vars(buf).values() if isinstance(a, np.ndarray) and a.shape[:1] == (buf.capacity,)]
    assert buf.bytes_per_slot() * buf.capacity == sum(a.nbytes for a in per_slot)
    assert buf.mask.nbytes == buf.capacity * ((kitchen_mj.NUM_ACTIONS + 7) // 8)
    assert buf.bytes_per_slot() == 21_269 and buf.bytes_per_100k() == 2_126_900_000


def test_token_rows_deduplicated():
    buf = ReplayBuffer(64, 2, max_objects=K, max_tokens=L)
    stream = VectorStream(2, seed=0)
    _fill(buf, stream, 60, np.random.default_rng(0))
    assert buf.token_table.shape == (2, L)


def test_cut_truncates_and_stores_bootstrap_obs():
    rng = np.random.default_rng(1)
    buf = ReplayBuffer(64, 2, max_objects=K, max_tokens=L, n_step=2, gamma=GAMMA)
    stream = VectorStream(2, seed=3)
    stream.length[:] = 100  # no episode ends
    last = _fill(buf, stream, 5, rng)
    buf.cut(last)
    # New streams after the cut (fresh episodes with new ids).
    stream2 = VectorStream(2, seed=4)
    stream2.next_id = 10_000
    stream2.ids = stream2._new_ids()
    stream2.length[:] = 100
    _fill(buf, stream2, 5, rng)
    b = buf.sample(256, rng)
    s, nx = _frame_id(b["obs"]["rgb"]), _frame_id(b["next_obs"]["rgb"])
    assert not np.any((s < 10_000) & (nx >= 10_000)), "a transition crossed the cut"
    cut_ids = set(int(i) for i in last["objects"][:, 0])
    # The transition just before the cut bootstraps from the pending obs with gamma^1.
    at_cut = np.isin(nx, list(cut_ids))
    assert at_cut.any()
    d = b["discount"][at_cut].astype(np.float64)
    assert np.all(np.isclose(d, GAMMA) | np.isclose(d, GAMMA**2))


def test_drop_last_ends_the_episode_one_step_early():
    """A step that ended on a physics error is taken back: nothing starts from it or bootstraps
    from what it returned; the step before truncates and bootstraps from the dropped step's obs.
    One env, rewards 1, 2, 3 (the third the error, truncated), then the next episode; n = 3."""
    buf = ReplayBuffer(32, 1, max_objects=K, max_tokens=L, n_step=3, gamma=0.5)
    rewards, trunc = [1, 2, 3, 0, 7, 8], [0, 0, 1, 0, 0, 1]
    for i, (r, tr) in enumerate(zip(rewards, trunc)):
        obs = _obs(np.array([i + 1]), np.array([0]), np.array([i]), np.array([0]))
        buf.add(obs, np.array([i]), np.array([r], np.float32), np.array([False]), np.array([bool(tr)]))
        if i == 2:
            buf.drop_last([0])
    buf.add(_obs(np.array([100]), np.array([0]), np.array([9]), np.array([0])), np.array([9]),
            np.array([0.0]), np.array([False]), np.array([False]))
    want = {  # start action -> (return, next obs id, discount)
        0: (1 + 0.5 * 2, 3, 0.25),  # ends at step 1 now, bootstrapping from obs 3 (not obs 4)
        1: (2, 3, 0.5),
        4: (7 + 0.5 * 8, 100, 0.25),  # the next episode (truncated at 8) is untouched
        5: (8, 100, 0.5),
    }
    _check_starts(buf, want)
    # an error on an episode's first step leaves the episode before it as it was
    buf2 = ReplayBuffer(32, 1, max_objects=K, max_tokens=L, n_step=1, gamma=0.5)
    for i, (r, te, tr) in enumerate([(1, 1, 0), (0, 0, 0), (5, 0, 1)]):
        buf2.add(_obs(np.array([i + 1]), np.array([0]), np.array([i]), np.array([0])), np.array([i]),
                 np.array([r], np.float32), np.array([bool(te)]), np.array([bool(tr)]))
    buf2.drop_last([0])
    assert buf2.truncated.tolist()[:3] == [False, False, True] and buf2.valid.tolist()[:3] == [True, False, False]


def test_state_round_trip_and_wraparound():
    rng = np.random.default_rng(2)
    buf = ReplayBuffer(40, 2, max_objects=K, max_tokens=L, n_step=2, gamma=GAMMA)
    stream = VectorStream(2, seed=5)
    _fill(buf, stream, 57, rng)  # wraps each 20-slot ring
    state = {k: np.array(v) for k, v in buf.state_arrays().items()}
    other = ReplayBuffer(40, 2, max_objects=K, max_tokens=L, n_step=2, gamma=GAMMA)
    other.load_state_arrays(state)
    for name in ("rgb", "objects", "token_index", "action", "reward", "terminated", "truncated", "valid", "pos", "count"):
        np.testing.assert_array_equal(getattr(buf, name), getattr(other, name))
    a = buf.sample(32, np.random.default_rng(9))
    b = other.sample(32, np.random.default_rng(9))
    np.testing.assert_array_equal(a["obs"]["rgb"], b["obs"]["rgb"])
    with pytest.raises(ValueError, match="num_envs"):
        ReplayBuffer(80, 4, max_objects=K, max_tokens=L).load_state_arrays(state)


def test_action_masks_are_stored_as_bits_and_come_back_with_next_obs():
    rng = np.random.default_rng(7)
    A = 211
    buf = ReplayBuffer(64, 1, max_objects=K, max_tokens=L, n_step=1, gamma=GAMMA, num_actions=A)
    masks = rng.random((40, A)) < 0.3
    for t in range(40):
        obs = {"rgb": np.full((1, 84, 84, 3), t, np.uint8), "tokens": np.ones((1, L), np.int64),
               "objects": np.full((1, K), t, np.int64), "subgoals_done": np.zeros(1, np.int64),
               "action_mask": masks[t][None]}
        buf.add(obs, np.array([t]), np.zeros(1), np.zeros(1, bool), np.zeros(1, bool))
    assert buf.mask.shape[1] == (A + 7) // 8 and buf.mask.dtype == np.uint8
    b = buf.sample(32, rng)
    t0, t1 = b["obs"]["objects"][:, 0], b["next_obs"]["objects"][:, 0]
    np.testing.assert_array_equal(b["obs"]["action_mask"], masks[t0])
    np.testing.assert_array_equal(b["next_obs"]["action_mask"], masks[t1])
    with pytest.raises(ValueError, match="action_mask"):
        buf.add({k: v for k, v in obs.items() if k != "action_mask"}, np.array([0]), np.zeros(1),
                np.zeros(1, bool), np.zeros(1, bool))


def _features_obs(obs: dict[str, np.ndarray], ids: np.ndarray, dim: int) -> dict[str, np.ndarray]:
    """The stream's observations with frozen-encoder-like features (float16) in place of frames:
    each observation's id, then values that depend on it, all exact in float16."""
    f = np.empty((len(ids), dim), np.float16)
    f[:, 0] = ids  # ids stay below 2048: exact
    f[:, 1:] = ((ids[:, None] * 7 + np.arange(1, dim)[None, :]) % 97).astype(np.float16) / 8
    out = {k: v for k, v in obs.items() if k != "rgb"}
    out["features"] = f
    return out


@pytest.mark.parametrize("n_step", [1, 3])
def test_a_replay_of_features_returns_each_transitions_own_features_and_never_mixes_episodes(n_step):
    """A frozen encoder's replay stores float16 features, not frames: every sampled transition
    comes back with exactly the features stored with its observation and with its n-step next
    observation, of the same episode, across ring wraps and through a save and load."""
    dim, num_envs = 16, 3
    rng = np.random.default_rng(11 + n_step)
    buf = ReplayBuffer(150, num_envs, max_objects=K, max_tokens=L, n_step=n_step, gamma=GAMMA,
                       obs_key="features", obs_shape=(dim,), obs_dtype=np.float16)
    assert not hasattr(buf, "rgb") and buf.features.dtype == np.float16 and buf.features.shape == (150, dim)
    stream = VectorStream(num_envs, seed=4)
    stored: dict[int, np.ndarray] = {}
    for _ in range(220):  # wraps each 50-slot ring four times
        ids = stream.ids.copy()
        obs = _features_obs(stream.obs(), ids, dim)
        for i, f in zip(ids, obs["features"]):
            stored[int(i)] = f.copy()
        ignored = stream.autoreset.copy()
        action = np.where(ignored, IGNORED, rng.integers(0, 50, num_envs))
        reward, term, trunc = stream.step(action)
        buf.add(obs, action, reward, term, trunc)
    copy = ReplayBuffer(150, num_envs, max_objects=K, max_tokens=L, n_step=n_step, gamma=GAMMA,
                        obs_key="features", obs_shape=(dim,), obs_dtype=np.float16)
    copy.load_state_arrays({k: np.array(v) for k, v in buf.state_arrays().items()})
    for b in (buf.sample(256, rng), copy.sample(256, np.random.default_rng(5))):
        assert set(b["obs"]) == {"features", "tokens", "objects", "subgoals_done"}
        assert b["obs"]["features"].dtype == np.float16
        start = b["obs"]["features"][:, 0].astype(np.int64)
        nxt = b["next_obs"]["features"][:, 0].astype(np.int64)
        for i, (s, nx) in enumerate(zip(start, nxt)):
            np.testing.assert_array_equal(b["obs"]["features"][i], stored[int(s)])
            np.testing.assert_array_equal(b["next_obs"]["features"][i], stored[int(nx)])
            assert stream.episode_of[int(s)] == stream.episode_of[int(nx)], "cross-episode transition"
            assert int(nx) == stream.expected(int(s), n_step, GAMMA)[1]
        np.testing.assert_array_equal(b["obs"]["objects"][:, 0], start % 30000)  # the same slot's other fields
    # a replay of frames does not load into one of features, and the message says what each holds
    frames = ReplayBuffer(150, num_envs, max_objects=K, max_tokens=L, n_step=n_step, gamma=GAMMA)
    with pytest.raises(ValueError, match=r"replay holds features of shape \(16,\), this buffer stores rgb"):
        frames.load_state_arrays(buf.state_arrays())
    # 1M transitions of 512 float16 features and the env's mask fit in about a gigabyte
    big = ReplayBuffer(1_000_000, 4, max_objects=29, max_tokens=32, n_step=3, num_actions=211, obs_key="features",
                       obs_shape=(512,), obs_dtype=np.float16)
    assert big.bytes_per_slot() == 1024 + 58 + 4 + 1 + 4 + 4 + 27 + 3
    assert big.nbytes() < 1.2e9


def test_subgoal_labels_are_kept_per_instruction_and_come_back_with_each_sample():
    """Each instruction's subgoal labels (the grounding loss's targets) come back with every sample
    of it, survive a save and load, and a row written without labels (a cut) keeps its own."""
    rng = np.random.default_rng(3)
    buf = ReplayBuffer(64, 2, max_objects=K, max_tokens=L, n_step=2, gamma=GAMMA, label_width=2)
    labels_of = {1: [5, 0], 2: [7, 9]}  # by the instruction's first token (1 + env in _obs)
    for t in range(30):
        ids, env = np.array([2 * t, 2 * t + 1]), np.array([0, 1])
        obs = _obs(ids, env, np.full(2, t), np.zeros(2, np.int64))
        obs["subgoal_objects"] = np.array([labels_of[int(tok)] for tok in obs["tokens"][:, 0]])
        buf.add(obs, np.zeros(2, np.int64), np.zeros(2), np.zeros(2, bool), np.zeros(2, bool))
    b = buf.sample(40, rng)
    want = np.array([labels_of[int(tok)] for tok in b["obs"]["tokens"][:, 0]])
    np.testing.assert_array_equal(b["obs"]["subgoal_objects"], want)
    assert set(b["obs"]["tokens"][:, 0].tolist()) == {1, 2}  # both instructions were sampled
    # a cut writes rows without labels: the labels already kept stay
    buf.cut(_obs(np.array([98, 99]), np.array([0, 1]), np.full(2, 30), np.zeros(2, np.int64)))
    other = ReplayBuffer(64, 2, max_objects=K, max_tokens=L, n_step=2, gamma=GAMMA, label_width=2)
    other.load_state_arrays({k: np.array(v) for k, v in buf.state_arrays().items()})
    np.testing.assert_array_equal(other.token_labels, buf.token_labels)
    np.testing.assert_array_equal(other.token_labels, [[5, 0], [7, 9]])
    # a file from before the labels loads with none (zeros until the rows are written again)
    state = {k: np.array(v) for k, v in buf.state_arrays().items() if k != "token_labels"}
    other.load_state_arrays(state)
    np.testing.assert_array_equal(other.token_labels, np.zeros((2, 2)))
    # a buffer without labels returns none; a wrong width is refused
    plain = ReplayBuffer(64, 2, max_objects=K, max_tokens=L)
    plain.add(obs, np.zeros(2, np.int64), np.zeros(2), np.zeros(2, bool), np.zeros(2, bool))
    assert "subgoal_objects" not in plain._gather(np.array([0]))
    obs["subgoal_objects"] = np.zeros((2, 3), np.int64)
    with pytest.raises(ValueError, match="3 labels per instruction, this buffer keeps 2"):
        buf.add(obs, np.zeros(2, np.int64), np.zeros(2), np.zeros(2, bool), np.zeros(2, bool))
    with pytest.raises(ValueError, match="label_width"):
        ReplayBuffer(64, 2, max_objects=K, max_tokens=L, label_width=-1)
