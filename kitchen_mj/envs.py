"""gymnasium adapter: ``kitchen_mj/Kitchen-v0``, a thin shell over KitchenCore.

Description
    An egocentric robot in a 5 m x 4 m kitchen follows a natural-language instruction: pick up X,
    place X in Y, or slice X with Y. Task types and descriptions come from the split
    ("train", "unseen_desc", "obj_obj", "task_obj").
Actions
    ``Discrete(8 + 7 * N)``: 0 move forward, 1 move back, 2 move left, 3 move right, 4 turn left,
    5 turn right, 6 look up, 7 look down; ``8 + b * N + (o - 1)`` is interaction b (pickup, place,
    slice, toggle on, toggle off, turn on, turn off) on object id o (``kitchen_mj.OBJECTS``).
Observation
    ``rgb`` uint8 (84, 84, 3); ``objects`` int64 (N,), ids visible and within reach, 0-padded;
    ``instruction`` text; ``subgoals_done`` the subgoals the state satisfies now (N_sg; with the
    default rewards also the net count of the subgoal rewards so far).
Reward
    +1 per subgoal reached, taken back when it is undone (the object put down again), +5 on success,
    -0.01 per step (``RewardConfig``).
Termination
    On success; truncated at ``max_steps`` (default 100) or on a physics error (``info["physics_error"]``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from kitchen_mj import language
from kitchen_mj.core import MAX_INSTRUCTION_CHARS, MAX_SUBGOALS, KitchenCore, RewardConfig
from kitchen_mj.world import MAX_VISIBLE, NUM_ACTIONS, NUM_OBJECTS


def observation_space(height: int = 84, width: int = 84) -> spaces.Dict:
    return spaces.Dict({
        "rgb": spaces.Box(0, 255, (height, width, 3), np.uint8),
        "objects": spaces.Box(0, NUM_OBJECTS, (MAX_VISIBLE,), np.int64),
        "instruction": spaces.Text(MAX_INSTRUCTION_CHARS, min_length=0, charset=language.CHARSET),
        "subgoals_done": spaces.Discrete(MAX_SUBGOALS + 1),
    })


def make_vector_env(num_envs: int, context: str = "spawn", **kwargs) -> gym.vector.AsyncVectorEnv:
    """`num_envs` kitchens in worker processes. Two settings matter: workers start with `spawn`
    (a fork after an EGL context exists hangs the child), and observations travel through pipes,
    not shared memory (gymnasium 1.4 reads a Text space from shared memory only once, so every
    instruction would stay blank). `kwargs` go to gymnasium.make."""
    import functools

    # "module:id": a spawned worker imports kitchen_mj (which registers the id) whatever the
    # parent's __main__ imported: a notebook, python -c, a script that imports kitchen_mj late
    fn = functools.partial(gym.make, "kitchen_mj:kitchen_mj/Kitchen-v0", **kwargs)
    return gym.vector.AsyncVectorEnv([fn] * num_envs, context=context, shared_memory=False,
                                     autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)


class KitchenEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 8}

    def __init__(self, split: str = "train", task: str | None = None, tasks=None, render_mode: str | None = None,
                 max_steps: int = 100, rewards: RewardConfig = RewardConfig(), frame_cache: int = 4096,
                 render_size: tuple[int, int] = (360, 480)):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}; got {render_mode!r}")
        self.core = KitchenCore(split=split, task=task, tasks=tasks, max_steps=max_steps, rewards=rewards,
                                frame_cache=frame_cache)
        self.render_mode = render_mode
        self.render_size = render_size
        self.observation_space = observation_space()
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self._video = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"task", "instruction"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; accepted: 'task', 'instruction'")
        obs = self.core.reset(self.np_random, task=options.get("task"), instruction=options.get("instruction"))
        return obs, self.core.info()

    def step(self, action):
        return self.core.step(action)

    def render(self):
        """rgb_array: the over-the-shoulder video camera (a larger, nicer view than the agent's)."""
        if self.render_mode != "rgb_array":
            return None
        from kitchen_mj.video import VideoCamera

        if self._video is None:
            self._video = VideoCamera(self.core.sim, *self.render_size)
        return self._video.render("over_shoulder")

    def close(self):
        if self._video is not None:
            self._video.close()
            self._video = None
        self.core.close()


class PickupNameSwap(gym.Wrapper):
    """A training-time augmentation of the pickup tasks' language. With probability ``p`` an
    episode of "pickup X" is described by one of ``language.renamed_pickup_descriptions(X)``,
    the 40 training descriptions of the 10 pickup tasks with their object renamed to X, instead
    of one of X's own four. Reward and termination stay X's: only the words that describe the
    task change, so what the agent can learn from them is that the object's name, not the rest
    of the sentence, says what to pick up. Only training text is used, so the held-out
    descriptions stay unseen.

    ``task_p``: the same for the seen place and slice task types: with this probability such an
    episode is described by one of ``language.renamed_task_descriptions(task)``, the training
    descriptions of the seen types of its kind with their two objects renamed to the episode's
    (never into an unseen type, which would leak it into training). 0 (the default) draws no
    random number for them, so runs without it repeat as before.

    The wrapper draws the episode's task itself (uniformly over the env's task types, as the env
    does) from its own generator, seeded from ``reset(seed=...)``, so a seeded run repeats
    itself. Place and slice episodes, and resets given a task or an instruction, pass through.
    Only for envs of the ``train`` split.

    ``landmark_p``: with this probability a pickup episode whose description (renamed or its own)
    has a landmark has it replaced by another object's name (``language.swap_landmarks``: "the butter
    knife between the apple and the lettuce"). 0 (the default) draws no random number for it.

    ``pickup_share`` (for an env whose task types include pickups and others): the episode is a
    pickup with this probability, else one of the other types, each group drawn uniformly (a
    curriculum's later stage keeps a share of pickups, so that they are not forgotten). None:
    uniformly over all the env's types."""

    def __init__(self, env: gym.Env, p: float, pickup_share: float | None = None, task_p: float = 0.0,
                 landmark_p: float = 0.0):
        super().__init__(env)
        for name, value in (("p", p), ("task_p", task_p), ("landmark_p", landmark_p)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                raise ValueError(f"PickupNameSwap: {name} must be a probability in [0, 1]; got {value!r}")
        core = getattr(env.unwrapped, "core", None)
        if not isinstance(core, KitchenCore):
            raise TypeError(f"PickupNameSwap wraps a kitchen_mj Kitchen env; got {env.unwrapped!r}")
        if core.split != "train":
            raise ValueError(f"PickupNameSwap is for the train split, whose descriptions it renames; got "
                             f"split {core.split!r}, whose descriptions must stay as they are")
        self.p, self.task_p, self.landmark_p = float(p), float(task_p), float(landmark_p)
        self.tasks = tuple(t.name for t in core.choices)
        self.seen = frozenset(t.name for t in core.choices if t.tag == "seen")
        self.groups = (tuple(t for t in self.tasks if t.startswith("pickup ")),
                       tuple(t for t in self.tasks if not t.startswith("pickup ")))
        if pickup_share is not None:
            if isinstance(pickup_share, bool) or not isinstance(pickup_share, (int, float)) \
                    or not 0.0 <= pickup_share <= 1.0:
                raise ValueError(f"PickupNameSwap: pickup_share must be None or a probability in [0, 1]; "
                                 f"got {pickup_share!r}")
            need = [name for name, group, used in (("pickup", self.groups[0], pickup_share > 0),
                                                   ("place or slice", self.groups[1], pickup_share < 1))
                    if used and not group]
            if need:
                raise ValueError(f"PickupNameSwap: pickup_share {pickup_share} needs {' and '.join(need)} task "
                                 f"types, which this env has none of (its types: {', '.join(self.tasks)})")
        self.pickup_share = None if pickup_share is None else float(pickup_share)
        self.rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.rng = np.random.default_rng([seed, 0x5A4D])
        options = dict(options or {})
        if "task" not in options and "instruction" not in options:
            if self.pickup_share is None:
                options["task"] = self.tasks[self.rng.integers(len(self.tasks))]
            else:
                group = self.groups[0] if self.rng.random() < self.pickup_share else self.groups[1]
                options["task"] = group[self.rng.integers(len(group))]
            verb, _, obj = options["task"].partition(" ")
            if verb == "pickup":
                pool = None
                if self.rng.random() < self.p:
                    pool = language.renamed_pickup_descriptions(obj)
                elif self.landmark_p > 0:  # its own description, drawn here so that it can be swapped
                    pool = [d.text for d in language.descriptions(split="train", task=options["task"])]
                if pool is not None:
                    options["instruction"] = pool[self.rng.integers(len(pool))]
                    if self.landmark_p > 0 and language.has_landmark(options["instruction"]) \
                            and self.rng.random() < self.landmark_p:
                        options["instruction"] = language.swap_landmarks(options["instruction"], obj, self.rng)
            elif options["task"] in self.seen and self.task_p > 0 and self.rng.random() < self.task_p:
                pool = language.renamed_task_descriptions(options["task"])
                options["instruction"] = pool[self.rng.integers(len(pool))]
        return self.env.reset(seed=seed, options=options)
