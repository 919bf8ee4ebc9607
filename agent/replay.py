"""Replay buffer for vectorised collection that stores every frame once.

Layout. The capacity is split into one ring ("segment") per env of the vector env; slot
``env * segment + pos`` holds one observation of that env's stream together with what happened
when acting from it: the action, the reward, and the terminated/truncated flags of that step.
The next observation of a transition is simply the next slot of the same ring, so every
84x84x3 frame is stored exactly once (no next-obs copy); the env index of a slot is
``slot // segment``. Instructions repeat, so each distinct token row is stored once in a small
table and a slot keeps an int32 index into it.

Gymnasium 1.x next-step autoreset. After a step that ends an episode, the vector env returns
the episode's last observation; the following ``step`` call ignores that env's action, resets
it and returns the first observation of the next episode (reward 0, flags False). The buffer
sees this as a slot whose predecessor was done: it stores the last observation there (it is the
bootstrap target of a truncated episode) but marks the slot ``valid=False``, so no transition
ever starts from it, and an n-step return always stops at the first done flag, so none ever
crosses an episode boundary. ``cut(next_obs)`` ends all streams at once (a curriculum stage
switch, a checkpoint that will be resumed with freshly reset envs): the last transition of each
stream becomes truncated and ``next_obs`` is stored as its bootstrap observation.
``drop_last(envs)`` takes back a step whose next observation may not be learned from (an
episode that ended on a physics error): its predecessor becomes the episode's truncated end.

Subgoal labels (``label_width`` > 0). Each distinct token row can carry the object ids of its task's
subgoals in order (``obs["subgoal_objects"]``, 0 past the last; what ``DoubleDQN``'s grounding loss
learns from): an instruction belongs to one task, so the label is kept per row of the token table,
not per slot, and a sample's ``obs`` carries the labels of its instruction. A row written without
labels (a ``cut``, a replay file from before them) has zeros until a step with them writes it again.

n-step returns are computed at sample time: G = sum_{k<m} gamma^k r_{t+k}, where m = n, or
fewer when an episode ends first; discount = gamma^m, or 0 if the episode terminated (a
truncated episode bootstraps from its last observation). A sampled transition needs its whole
window stored, so the newest few steps of each stream become sampleable a little later.

Memory (``bytes_per_100k``): a transition costs 21_168 B of rgb + 2K objects (int16) + 4 token
index + 1 subgoals + 4 action + 4 reward + 3 flags + ceil(A/8) of action mask (A actions; none
without a mask). Measured with kitchen_mj's MAX_VISIBLE K = 29 and A = 211 (the env mask on):
21_269 B per transition, 2_126_900_000 B (2.13 GB, 1.98 GiB) per 100k transitions, 99.5 % of it
the frames (storing next obs too would double it). A frozen encoder's replay stores its 512
float16 features instead of the frame (``obs_key="features"``): 1_125 B per transition, 1.125 GB
per 1M. Arrays are allocated with np.zeros, so pages are only committed as the buffer fills.
"""

from __future__ import annotations

from typing import Any

import numpy as np

RGB_SHAPE = (84, 84, 3)


class ReplayBuffer:
    """Per-env ring buffers of single observations; see the module docstring.

    Args:
        capacity: total number of stored observations (split evenly over the envs).
        num_envs: number of parallel streams (the vector env's ``num_envs``).
        max_objects: length K of ``obs["objects"]``.
        max_tokens: length L of an encoded instruction.
        n_step: length of the n-step return (>= 1).
        gamma: discount factor.
        rgb_shape: shape of one frame.
        num_actions: actions of the env's action mask stored with each observation (0: none).
        obs_key, obs_shape, obs_dtype: what each slot stores of the observation: ``"rgb"`` frames
            (the default; ``obs_shape`` defaults to ``rgb_shape``), or e.g. ``"features"`` of a
            frozen image encoder, (512,) float16: 1 KB a transition instead of 21 KB.
        label_width: subgoal labels kept per instruction (module docstring; 0: none).
    """

    def __init__(
        self,
        capacity: int,
        num_envs: int,
        max_objects: int,
        max_tokens: int,
        n_step: int = 1,
        gamma: float = 0.99,
        rgb_shape: tuple[int, ...] = RGB_SHAPE,
        num_actions: int = 0,
        obs_key: str = "rgb",
        obs_shape: tuple[int, ...] | None = None,
        obs_dtype=np.uint8,
        label_width: int = 0,
    ):
        if n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        if capacity // num_envs < n_step + 2:
            raise ValueError(f"capacity {capacity} too small for {num_envs} envs and n_step {n_step}")
        self.num_envs = int(num_envs)
        self.segment = int(capacity) // self.num_envs
        self.capacity = self.segment * self.num_envs
        self.max_objects = int(max_objects)
        self.max_tokens = int(max_tokens)
        self.n_step = int(n_step)
        self.gamma = float(gamma)
        self.rgb_shape = tuple(rgb_shape)
        if isinstance(label_width, bool) or not isinstance(label_width, (int, np.integer)) or label_width < 0:
            raise ValueError(f"label_width must be an integer >= 0 (subgoal labels per instruction), got {label_width!r}")
        self.label_width = int(label_width)
        if obs_key in ("objects", "tokens", "subgoals_done", "action_mask", "subgoal_objects") or not obs_key.isidentifier():
            raise ValueError(f"obs_key {obs_key!r} would clash with another field; use 'rgb' or 'features'")
        self.obs_key = obs_key
        self.obs_shape = tuple(self.rgb_shape if obs_shape is None else obs_shape)
        self.obs_dtype = np.dtype(obs_dtype)
        self._SLOT_ARRAYS = (obs_key, *self._OTHER_SLOT_ARRAYS)
        c = self.capacity
        setattr(self, obs_key, np.zeros((c, *self.obs_shape), self.obs_dtype))
        self.objects = np.zeros((c, self.max_objects), np.int16)
        self.token_index = np.zeros(c, np.int32)
        self.subgoals = np.zeros(c, np.uint8)
        self.action = np.zeros(c, np.int32)
        self.reward = np.zeros(c, np.float32)
        self.terminated = np.zeros(c, np.bool_)
        self.truncated = np.zeros(c, np.bool_)
        # False where no transition may start: the ignored step of an autoreset, a cut.
        self.valid = np.zeros(c, np.bool_)
        # the env's action mask of each observation, 1 bit per action (0 actions: not stored)
        self.num_actions = int(num_actions)
        self.mask = np.zeros((c, (self.num_actions + 7) // 8), np.uint8)
        self.pos = np.zeros(self.num_envs, np.int64)  # next write position in each ring
        self.count = np.zeros(self.num_envs, np.int64)  # stored slots in each ring
        self.prev_done = np.zeros(self.num_envs, np.bool_)
        self.token_table = np.zeros((0, self.max_tokens), np.int64)
        self.token_labels = np.zeros((0, self.label_width), np.int16)
        self._token_ids: dict[bytes, int] = {}

    # ------------------------------------------------------------------ writing
    def __len__(self) -> int:
        return int(self.count.sum())

    def _token_rows(self, tokens: np.ndarray, labels: np.ndarray | None = None) -> np.ndarray:
        tokens = np.asarray(tokens, np.int64).reshape(-1, self.max_tokens)
        out = np.empty(len(tokens), np.int32)
        new = []
        for i, row in enumerate(tokens):
            key = row.tobytes()
            idx = self._token_ids.get(key)
            if idx is None:
                idx = len(self._token_ids)
                self._token_ids[key] = idx
                new.append(row)
            out[i] = idx
        if new:
            self.token_table = np.concatenate([self.token_table, np.stack(new)])
            self.token_labels = np.concatenate([self.token_labels, np.zeros((len(new), self.label_width), np.int16)])
        if labels is not None and self.label_width:
            labels = np.asarray(labels).reshape(len(tokens), -1)
            if labels.shape[1] != self.label_width:
                raise ValueError(f"subgoal_objects has {labels.shape[1]} labels per instruction, this buffer keeps "
                                 f"{self.label_width}")
            self.token_labels[out] = labels
        return out

    def _write(self, envs, image, tokens, objects, subgoals, action, reward, terminated, truncated, valid,
               mask=None, labels=None):
        slots = envs * self.segment + self.pos[envs]
        if self.num_actions:
            if mask is None:
                raise ValueError("this buffer stores action masks: the observation needs 'action_mask'")
            self.mask[slots] = np.packbits(np.asarray(mask, np.bool_).reshape(len(slots), -1), axis=1)
        getattr(self, self.obs_key)[slots] = image
        self.objects[slots] = objects
        self.token_index[slots] = self._token_rows(tokens, labels)
        self.subgoals[slots] = subgoals
        self.action[slots] = action
        self.reward[slots] = reward
        self.terminated[slots] = terminated
        self.truncated[slots] = truncated
        self.valid[slots] = valid
        self.pos[envs] = (self.pos[envs] + 1) % self.segment
        self.count[envs] = np.minimum(self.count[envs] + 1, self.segment)

    def add(self, obs: dict[str, np.ndarray], action, reward, terminated, truncated, envs=None) -> None:
        """Store one vector step: ``obs`` (batched model inputs, see ``agent.obs``) is the
        observation acted on, and ``action, reward, terminated, truncated`` are the step's
        (all with leading dim num_envs, or len(envs)). ``envs``: the streams these rows are (a
        group of the envs that steps on its own; default all, in order). The slot after a done is
        recognised as the ignored autoreset step and never starts a transition."""
        envs = np.arange(self.num_envs) if envs is None else np.asarray(envs, np.int64).reshape(-1)
        terminated = np.asarray(terminated, np.bool_)
        truncated = np.asarray(truncated, np.bool_)
        self._write(
            envs, obs[self.obs_key], obs["tokens"], obs["objects"], obs["subgoals_done"],
            action, reward, terminated, truncated, ~self.prev_done[envs], obs.get("action_mask"),
            obs.get("subgoal_objects"),
        )
        self.prev_done[envs] = terminated | truncated

    def cut(self, next_obs: dict[str, np.ndarray]) -> None:
        """End every stream here: the last stored transition of each env is treated as
        truncated and ``next_obs`` (the observation its step returned) becomes its bootstrap
        observation. Call before the envs are replaced or reset outside the normal flow."""
        envs = np.flatnonzero(self.count > 0)
        if len(envs) == 0:
            return
        last = envs * self.segment + (self.pos[envs] - 1) % self.segment
        self.truncated[last] |= self.valid[last] & ~self.terminated[last]
        z = np.zeros(len(envs))
        self._write(
            envs, np.asarray(next_obs[self.obs_key])[envs], np.asarray(next_obs["tokens"])[envs],
            np.asarray(next_obs["objects"])[envs], np.asarray(next_obs["subgoals_done"])[envs],
            z.astype(np.int32), z.astype(np.float32), False, False, False,
            None if next_obs.get("action_mask") is None else np.asarray(next_obs["action_mask"])[envs],
        )
        self.prev_done[:] = False

    def drop_last(self, envs) -> None:
        """Take back the last stored step of each env in ``envs`` (one that ended its episode on
        a physics error, whose next observation shows a broken world): no transition starts
        from it, and the step before it, when one of the same episode, becomes the episode's
        truncated end, bootstrapping from the observation the dropped step acted on."""
        envs = np.asarray(envs, np.int64).reshape(-1)
        envs = envs[self.count[envs] > 0]
        last = envs * self.segment + (self.pos[envs] - 1) % self.segment
        has_prev = self.count[envs] > 1
        prev = (envs * self.segment + (self.pos[envs] - 2) % self.segment)[has_prev]
        ended = self.valid[last[has_prev]]  # the dropped step was a real step of that episode
        prev = prev[ended & self.valid[prev] & ~self.terminated[prev] & ~self.truncated[prev]]
        self.truncated[prev] = True
        self.valid[last] = False

    def clear(self) -> None:
        self.pos[:] = 0
        self.count[:] = 0
        self.prev_done[:] = False
        self.valid[:] = False

    # ----------------------------------------------------------------- sampling
    def _candidates(self, size: int, rng: np.random.Generator):
        """Uniform over stored slots: (env, offset from the oldest slot, slot)."""
        total = int(self.count.sum())
        flat = rng.integers(0, total, size=size)
        bounds = np.cumsum(self.count)
        env = np.searchsorted(bounds, flat, side="right")
        offset = flat - (bounds[env] - self.count[env])
        oldest = (self.pos[env] - self.count[env]) % self.segment
        return env, offset, oldest

    def _slot(self, env, oldest, offset):
        return env * self.segment + (oldest + offset) % self.segment

    def _nstep(self, env, offset, oldest):
        """n-step return, steps used and 'terminated' for candidate starts; ``ok`` is False
        for a start that may not be sampled (invalid slot or window not yet stored)."""
        count = self.count[env]
        ok = self.valid[self._slot(env, oldest, offset)].copy()
        ret = np.zeros(len(env), np.float64)
        steps = np.zeros(len(env), np.int64)
        term = np.zeros(len(env), np.bool_)
        alive = ok.copy()
        for k in range(self.n_step):
            # The step from offset+k needs its next observation, offset+k+1, stored.
            ok &= ~alive | (offset + k + 1 < count)
            alive &= ok
            s = self._slot(env, oldest, np.minimum(offset + k, count - 1))
            ret += np.where(alive, self.gamma**k * self.reward[s], 0.0)
            steps += alive
            term |= alive & self.terminated[s]
            alive &= ~(self.terminated[s] | self.truncated[s])
        return ok, ret, steps, term

    def _gather(self, slots: np.ndarray) -> dict[str, np.ndarray]:
        out = {
            self.obs_key: getattr(self, self.obs_key)[slots],
            "tokens": self.token_table[self.token_index[slots]],
            "objects": self.objects[slots].astype(np.int64),
            "subgoals_done": self.subgoals[slots].astype(np.int64),
        }
        if self.num_actions:
            out["action_mask"] = np.unpackbits(self.mask[slots], axis=1, count=self.num_actions).astype(np.bool_)
        if self.label_width:
            out["subgoal_objects"] = self.token_labels[self.token_index[slots]].astype(np.int64)
        return out

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, Any]:
        """A batch of transitions, uniformly over valid starts: ``obs`` and ``next_obs``
        (dicts of model inputs, next_obs n steps ahead or the episode's last observation),
        ``action`` int64, ``ret`` float32 (n-step return), ``discount`` float32 (gamma^m, or 0
        when the episode terminated within the window), ``steps`` int64 (m)."""
        env_l, off_l, old_l, ret_l, steps_l, term_l = [], [], [], [], [], []
        have, tries = 0, 0
        while have < batch_size:
            if len(self) == 0 or tries > 100:
                raise RuntimeError(f"no sampleable transition in a buffer of {len(self)} slots")
            tries += 1
            env, offset, oldest = self._candidates(2 * batch_size, rng)
            ok, ret, steps, term = self._nstep(env, offset, oldest)
            for lst, arr in zip((env_l, off_l, old_l, ret_l, steps_l, term_l), (env, offset, oldest, ret, steps, term)):
                lst.append(arr[ok])
            have += int(ok.sum())
        env, offset, oldest, ret, steps, term = (np.concatenate(x)[:batch_size] for x in (env_l, off_l, old_l, ret_l, steps_l, term_l))
        start = self._slot(env, oldest, offset)
        nxt = self._slot(env, oldest, offset + steps)
        discount = np.where(term, 0.0, self.gamma ** steps.astype(np.float64))
        return {
            "obs": self._gather(start),
            "action": self.action[start].astype(np.int64),
            "ret": ret.astype(np.float32),
            "discount": discount.astype(np.float32),
            "steps": steps,
            "next_obs": self._gather(nxt),
        }

    # --------------------------------------------------------------- accounting
    def bytes_per_slot(self) -> int:
        """Bytes of every array with one row per slot (``_SLOT_ARRAYS``, the action masks among them)."""
        return int(sum(getattr(self, name).nbytes for name in self._SLOT_ARRAYS) // self.capacity)

    def bytes_per_100k(self) -> int:
        """Bytes that 100k stored transitions take (frames + per-step data; the token table
        is a few KB and not counted)."""
        return 100_000 * self.bytes_per_slot()

    def nbytes(self) -> int:
        """Bytes allocated by all arrays of the buffer (at full capacity)."""
        return self.bytes_per_slot() * self.capacity + self.token_table.nbytes

    # ----------------------------------------------------------------- state io
    _OTHER_SLOT_ARRAYS = ("objects", "token_index", "subgoals", "action", "reward", "mask",
                          "terminated", "truncated", "valid")

    def state_arrays(self) -> dict[str, np.ndarray]:
        """Arrays that describe the stored content; the slot arrays are views of the filled
        part of each ring (no copy of the frames)."""
        out: dict[str, np.ndarray] = {
            "obs_key": np.asarray(self.obs_key), "obs_shape": np.asarray(self.obs_shape, np.int64),
            "segment": np.asarray(self.segment), "num_envs": np.asarray(self.num_envs),
            "max_objects": np.asarray(self.max_objects), "max_tokens": np.asarray(self.max_tokens),
            "pos": self.pos, "count": self.count, "prev_done": self.prev_done,
            "token_table": self.token_table, "token_labels": self.token_labels,
        }
        for e in range(self.num_envs):
            lo = e * self.segment
            for name in self._SLOT_ARRAYS:
                out[f"{name}_{e}"] = getattr(self, name)[lo: lo + int(self.count[e])]
        return out

    def load_state_arrays(self, data) -> None:
        """Inverse of ``state_arrays`` (``data`` may be an ``np.load`` NpzFile). Raises
        ValueError when the layout differs from this buffer's."""
        key = str(data["obs_key"]) if "obs_key" in data else "rgb"  # files from before frozen features
        shape = tuple(int(x) for x in data["obs_shape"]) if "obs_shape" in data else RGB_SHAPE
        if (key, shape) != (self.obs_key, self.obs_shape):
            raise ValueError(f"replay holds {key} of shape {shape}, this buffer stores {self.obs_key} of "
                             f"shape {self.obs_shape}")
        for key in ("segment", "num_envs", "max_objects", "max_tokens"):
            if int(data[key]) != getattr(self, key):
                raise ValueError(f"replay {key} is {int(data[key])}, this buffer has {getattr(self, key)}")
        self.clear()
        self.pos[:] = data["pos"]
        self.count[:] = data["count"]
        self.prev_done[:] = data["prev_done"]
        self.token_table = np.array(data["token_table"], np.int64).reshape(-1, self.max_tokens)
        self._token_ids = {row.tobytes(): i for i, row in enumerate(self.token_table)}
        self.token_labels = np.zeros((len(self.token_table), self.label_width), np.int16)
        saved = np.asarray(data["token_labels"], np.int16) if "token_labels" in data else None
        if saved is not None and saved.ndim == 2 and len(saved) == len(self.token_table):
            width = min(saved.shape[1], self.label_width)  # (files from before the labels: zeros until rewritten)
            self.token_labels[:, :width] = saved[:, :width]
        for e in range(self.num_envs):
            lo = e * self.segment
            for name in self._SLOT_ARRAYS:
                getattr(self, name)[lo: lo + int(self.count[e])] = data[f"{name}_{e}"]
