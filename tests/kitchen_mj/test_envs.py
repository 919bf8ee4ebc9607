"""The gymnasium adapter ``kitchen_mj/Kitchen-v0``: seeding and determinism, observation spaces
and memory, gymnasium's own checker, split leakage, and bad input."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import kitchen_mj
from kitchen_mj import language, tasks as tasks_mod
from kitchen_mj.core import MAX_INSTRUCTION_CHARS, KitchenCore
from kitchen_mj.envs import KitchenEnv
from kitchen_mj.world import NUM_ACTIONS, NUM_NAV

ENV_ID = kitchen_mj.ENV_ID
TAG = {t.name: t.tag for t in kitchen_mj.TASKS}


@pytest.fixture(scope="module")
def env():
    e = gymnasium.make(ENV_ID)
    yield e
    e.close()


@pytest.fixture(scope="module")
def env_pair():
    """Two independent envs, for same-seed comparisons across instances."""
    a, b = gymnasium.make(ENV_ID), gymnasium.make(ENV_ID)
    yield a, b
    a.close()
    b.close()


def assert_obs_equal(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
            assert a[k].tobytes() == b[k].tobytes(), k  # bit for bit
        else:
            assert type(a[k]) is type(b[k]) and a[k] == b[k], k


def assert_info_equal(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert np.array_equal(a[k], b[k]) and a[k].dtype == b[k].dtype, k
        else:
            assert a[k] == b[k], k


def rollout(e, seed: int, steps: int, action_seed: int):
    """reset(seed) then `steps` actions drawn from the action mask (the episode restarts with the
    next seed when it ends); returns every (obs, reward, terminated, truncated, info)."""
    rng = np.random.default_rng(action_seed)
    obs, info = e.reset(seed=seed)
    out = [(obs, None, False, False, info)]
    for _ in range(steps):
        obs, r, term, trunc, info = e.step(int(rng.choice(np.flatnonzero(info["action_mask"]))))
        out.append((obs, r, term, trunc, info))
        if term or trunc:
            seed += 1
            obs, info = e.reset(seed=seed)
            out.append((obs, None, False, False, info))
    return out


# ------------------------------------------------------------------ seeding and determinism

@pytest.mark.parametrize("seed", [0, 1, 123])
def test_reset_same_seed_same_start(env, seed):
    o1, i1 = env.reset(seed=seed)
    env.step(0)  # move on, so the second reset must really restore the start
    o2, i2 = env.reset(seed=seed)
    assert_obs_equal(o1, o2)
    check_step_memory(o1, o2, i2)
    assert_info_equal(i1, i2)


def test_start_varies_with_seed(env):
    starts = []
    for seed in range(8):
        obs, info = env.reset(seed=seed)
        starts.append((env.unwrapped.core.sim.pose, obs["instruction"], info["task"], obs["rgb"].tobytes()))
    for k, what in enumerate(("pose", "instruction", "task", "rgb")):
        assert len({s[k] for s in starts}) >= 4, f"{what} hardly varies over 8 seeds"


@pytest.mark.parametrize("seed", [0, 7])
def test_same_seed_same_actions_bit_identical(env_pair, seed):
    a, b = env_pair
    rollout(b, seed + 100, 15, 99)  # b has lived through another episode (warm frame cache)
    ra, rb = rollout(a, seed, 40, seed), rollout(b, seed, 40, seed)
    assert len(ra) == len(rb)
    for (oa, rwa, ta, tra, ia), (ob, rwb, tb, trb, ib) in zip(ra, rb):
        assert_obs_equal(oa, ob)
        assert rwa == rwb and ta == tb and tra == trb
        assert_info_equal(ia, ib)


def test_frame_cache_does_not_change_observations(make_core, make_expert):
    cached, fresh = make_core("train"), make_core("train", frame_cache=0)
    for core in (cached, fresh):  # warm the cache of the first with the very same states
        core.reset(np.random.default_rng(11), task="place butterknife in pot")
    runs = []
    for core in (cached, cached, fresh):
        obs = [core.reset(np.random.default_rng(11), task="place butterknife in pot")]
        e = make_expert(core)
        while not core.done:
            obs.append(core.step(e.act())[0])
        runs.append(obs)
    assert len(runs[0]) == len(runs[1]) == len(runs[2])
    for a, b, c in zip(*runs):
        assert_obs_equal(a, b)
        assert_obs_equal(a, c)


# ------------------------------------------------------------------ spaces and memory

def check_step_memory(prev: dict, obs: dict, info: dict):
    for k in ("rgb", "objects"):
        assert not np.shares_memory(prev[k], obs[k]), f"obs[{k!r}] shares memory with the previous step's"
        assert not np.shares_memory(obs[k], info["action_mask"]), k
    assert not np.shares_memory(obs["rgb"], obs["objects"])


@pytest.mark.parametrize("task", ["pickup apple", "place spoon in pan", "slice bread with butterknife"])
def test_observations_in_space_and_unshared(task, make_expert):
    e = gymnasium.make(ENV_ID, task=task)
    try:
        space = e.observation_space
        obs, info = e.reset(seed=3)
        assert space.contains(obs)
        assert info["action_mask"].shape == (NUM_ACTIONS,) and info["action_mask"].dtype == np.bool_
        assert info["action_mask"][:NUM_NAV].any()
        rng = np.random.default_rng(0)
        expert = make_expert(e.unwrapped.core)
        seen_subgoals = set()
        for t in range(60):
            # random actions from the mask first, then the expert finishes the task
            a = int(rng.choice(np.flatnonzero(info["action_mask"]))) if t < 25 else expert.act()
            prev, prev_mask = obs, info["action_mask"]
            obs, r, term, trunc, info = e.step(a)
            assert space.contains(obs), obs
            assert info["action_mask"].shape == (NUM_ACTIONS,) and info["action_mask"].dtype == np.bool_
            assert info["action_ok"], f"{info['action']} was in the mask but failed: {info['reason']}"
            assert prev_mask[a]
            check_step_memory(prev, obs, info)
            assert isinstance(r, float) and isinstance(term, bool) and isinstance(trunc, bool)
            seen_subgoals.add(int(obs["subgoals_done"]))
            if term or trunc:
                break
        assert term and info["success"], f"{task}: not solved in the test's budget"
        assert seen_subgoals >= set(range(1, kitchen_mj.get_task(task).num_subgoals + 1))
    finally:
        e.close()


@pytest.mark.parametrize("seed", [0, 1])
def test_action_ok_agrees_with_mask_and_failures_change_nothing(env, seed):
    """Half the actions are drawn from the whole action space: whatever the mask refuses fails,
    costs only the step and leaves the world as it was."""
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    sim = env.unwrapped.core.sim
    fails = 0
    for t in range(60):
        mask = info["action_mask"]
        a = int(rng.integers(NUM_ACTIONS)) if t % 2 else int(rng.choice(np.flatnonzero(mask)))
        qpos, pose, held, history = sim.data.qpos.copy(), sim.pose, sim.held, sim.history
        prev = obs
        obs, r, term, trunc, info = env.step(a)
        check_step_memory(prev, obs, info)  # also when the frame is the same one
        assert info["action_ok"] == bool(mask[a]), (info["action"], info["reason"])
        if not info["action_ok"]:
            fails += 1
            assert info["reason"]
            assert r == pytest.approx(env.unwrapped.core.rewards.step, abs=1e-12)
            assert np.array_equal(sim.data.qpos, qpos) and sim.pose == pose and sim.held == held
            assert sim.history == history
            assert_obs_equal(prev, obs)
        if term or trunc:
            obs, info = env.reset(seed=seed + 1000)
    assert fails > 0


# ------------------------------------------------------------------ gymnasium's checker and rendering

@pytest.mark.parametrize("kwargs", [{}, {"render_mode": "rgb_array"}, {"split": "obj_obj"}, {"tasks": "pickup"}],
                         ids=["default", "rgb_array", "obj_obj", "pickup"])
def test_check_env_passes_without_warnings(kwargs):
    e = gymnasium.make(ENV_ID, **kwargs)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(e.unwrapped)
    finally:
        e.close()


def test_made_env_steps_without_checker_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        e = gymnasium.make(ENV_ID, render_mode="rgb_array")
        try:
            obs, info = e.reset(seed=0)
            for _ in range(3):
                obs, *_ , info = e.step(int(np.flatnonzero(info["action_mask"])[0]))
            frame = e.render()
        finally:
            e.close()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[:2] == (360, 480)
    assert frame.std() > 0  # a picture, not a blank buffer


def test_render_none_without_render_mode(env):
    env.reset(seed=0)
    assert env.render() is None


def test_time_limits():
    e = gymnasium.make(ENV_ID, max_steps=3)
    try:
        e.reset(seed=0)
        flags = [e.step(4)[2:4] for _ in range(3)]  # turn left never succeeds at a task
        assert flags == [(False, False), (False, False), (False, True)]
    finally:
        e.close()
    w = gymnasium.make(ENV_ID, max_episode_steps=2)
    try:
        w.reset(seed=0)
        assert [w.step(4)[3] for _ in range(2)] == [False, True]
    finally:
        w.close()


# ------------------------------------------------------------------ split leakage

def _texts(split):
    return {d.text for d in language.descriptions(split=split)}


HELD_OUT = _texts("unseen_desc") | _texts("obj_obj") | _texts("task_obj")


@pytest.mark.parametrize("tasks,tags", [(None, {"pickup", "seen"}), ("pickup", {"pickup"}),
                                        ("place_slice", {"seen"})], ids=["default", "pickup", "place_slice"])
def test_train_split_never_shows_held_out_text_or_types(tasks, tags):
    e = gymnasium.make(ENV_ID, split="train", tasks=tasks)
    try:
        train = {}
        for d in language.descriptions(split="train"):
            train.setdefault(d.task, set()).add(d.text)
        seen_tasks, seen_texts = set(), set()
        for seed in range(300):
            obs, info = e.reset(seed=seed)
            assert obs["instruction"] not in HELD_OUT, (seed, obs["instruction"])
            assert TAG[info["task"]] in tags, (seed, info["task"])
            assert obs["instruction"] in train[info["task"]], (seed, info["task"], obs["instruction"])
            seen_tasks.add(info["task"])
            seen_texts.add(obs["instruction"])
        # the sampling really covers the split (most types, and several descriptions each)
        n_types = sum(TAG[t] in tags for t in TAG)
        assert len(seen_tasks) == n_types
        assert len(seen_texts) >= 3 * n_types
    finally:
        e.close()


def test_a_task_asked_for_is_described_from_the_env_split_first():
    """reset(options={"task": ...}) of a task the env does not sample: a train env describes a
    seen task with training text only (never its held-out description), and an unseen task,
    which has no training text, with its own split's."""
    e = gymnasium.make(ENV_ID, split="train", tasks="pickup")
    try:
        for task, split in (("place apple in pot", "train"), ("place knife in pot", "task_obj"),
                            ("slice potato with knife", "obj_obj")):
            assert tasks_mod.get_task(task).home_split == split
            allowed = {d.text for d in language.descriptions(split=split, task=task)}
            got = {e.reset(seed=seed, options={"task": task})[0]["instruction"] for seed in range(40)}
            assert got <= allowed and len(got) >= 2, (task, got)
            assert not got & HELD_OUT if split == "train" else got <= HELD_OUT
    finally:
        e.close()


@pytest.mark.parametrize("split", ["unseen_desc", "obj_obj", "task_obj"])
def test_unseen_splits_give_only_their_own(split):
    e = gymnasium.make(ENV_ID, split=split)
    try:
        allowed = set(tasks_mod.SPLIT_TAGS[split])
        own = _texts(split)
        for seed in range(100):
            obs, info = e.reset(seed=seed)
            assert TAG[info["task"]] in allowed and obs["instruction"] in own, (seed, info["task"])
    finally:
        e.close()


def test_vocabulary_has_no_held_out_only_words():
    vocab = language.default_vocabulary()
    train_words = {w for t in _texts("train") for w in language.tokenize(t)}
    held_words = {w for t in HELD_OUT for w in language.tokenize(t)}
    leaked = sorted(w for w in held_words - train_words if w in vocab)
    assert not leaked, leaked
    assert set(vocab.words[2:]) == train_words


# ------------------------------------------------------------------ bad input

def test_unknown_split_lists_valid_splits():
    with pytest.raises(ValueError) as e:
        gymnasium.make(ENV_ID, split="validation")
    assert all(s in str(e.value) for s in language.SPLITS), str(e.value)


def test_unknown_task_lists_valid_tasks():
    with pytest.raises(ValueError) as e:
        gymnasium.make(ENV_ID, task="juggle the apple")
    assert all(t.name in str(e.value) for t in kitchen_mj.TASKS), str(e.value)


def test_unknown_task_group_lists_groups():
    with pytest.raises(ValueError) as e:
        gymnasium.make(ENV_ID, tasks="everything")
    assert "pickup" in str(e.value) and "place_slice" in str(e.value)


@pytest.mark.parametrize("mode", ["human", "ansi"])
def test_unknown_render_mode(mode):
    # (gymnasium.make itself wraps rgb_array envs in HumanRendering for "human")
    with pytest.raises(ValueError, match="rgb_array"):
        KitchenEnv(render_mode=mode)


BAD_ACTIONS = [True, False, np.bool_(True), 1.0, 2.5, np.float32(3.0), -1, np.int64(-5), NUM_ACTIONS,
               NUM_ACTIONS + 1000, "0", None, [1], np.array([1]), np.array(1.0)]


@pytest.mark.parametrize("action", BAD_ACTIONS, ids=repr)
def test_bad_action_raises_and_changes_nothing(env, action):
    obs, info = env.reset(seed=5)
    env.step(int(np.flatnonzero(info["action_mask"])[0]))
    u = env.unwrapped
    sim, core = u.core.sim, u.core
    qpos, pose, steps, held = sim.data.qpos.copy(), sim.pose, core.steps, sim.held
    before = core.observation()
    with pytest.raises(ValueError) as e:
        env.step(action)
    assert f"[0, {NUM_ACTIONS - 1}]" in str(e.value)
    assert np.array_equal(sim.data.qpos, qpos) and sim.pose == pose and sim.held == held
    assert core.steps == steps and not core.done
    assert_obs_equal(before, core.observation())


@pytest.mark.parametrize("action", [np.int64(4), np.int32(4), np.uint8(4), np.array(4), 4],
                         ids=lambda a: type(a).__name__)
def test_integer_like_actions_accepted(env, action):
    env.reset(seed=0)
    obs, r, term, trunc, info = env.step(action)
    assert info["action_ok"] and info["action"] == "turn_left"


def test_reset_unknown_option(env):
    with pytest.raises(ValueError, match="bogus"):
        env.reset(options={"bogus": 1})
    with pytest.raises(ValueError):
        env.reset(options={"task": "juggle apple"})
    with pytest.raises((TypeError, ValueError)):
        env.reset(options={"task": "pickup apple", "instruction": 5})



def test_a_refused_reset_leaves_the_running_episode_as_it_was(env):
    """A reset with bad arguments raises before it changes anything: the episode under way steps
    on, and its record still replays it."""
    obs, info = env.reset(seed=9)
    core = env.unwrapped.core
    for _ in range(3):
        obs, *_, info = env.step(int(np.flatnonzero(info["action_mask"])[0]))
    before = core.episode_record()
    for options in ({"task": "juggle apple"}, {"task": "pickup apple", "instruction": 5}):
        with pytest.raises((TypeError, ValueError)):
            env.reset(options=options)
    assert core.episode_record() == before
    obs, *_ = env.step(0)
    _, steps = KitchenCore.replay(core.episode_record())
    assert len(steps) == 4 and np.array_equal(steps[-1][0]["rgb"], obs["rgb"])


HOSTILE = {"empty": "", "long": "x" * 10_000, "unicode": "ünïcödé 🍎", "newlines": "pick\nup\r\nthe\tapple\n",
           "control": "\x00\x07\x1b[31m", "markup": "<script>alert('apple')</script>", "rtl": "\u202eelppa"}


@pytest.mark.parametrize("text", HOSTILE.values(), ids=HOSTILE.keys())
def test_reset_with_hostile_instruction(env, text):
    obs, info = env.reset(seed=0, options={"task": "pickup apple", "instruction": text})
    assert env.observation_space.contains(obs), repr(obs["instruction"][:80])
    assert info["task"] == "pickup apple"
    assert len(obs["instruction"]) <= MAX_INSTRUCTION_CHARS
    obs, *_ = env.step(4)
    assert env.observation_space.contains(obs)
    assert language.default_vocabulary().encode(obs["instruction"]).shape == (language.MAX_TOKENS,)


def test_plain_instruction_kept_and_long_one_clipped(env):
    text = "Put the apple on the plate, please!"
    assert env.reset(seed=0, options={"task": "pickup apple", "instruction": text})[0]["instruction"] == text
    obs, _ = env.reset(seed=0, options={"task": "pickup apple", "instruction": "ab" * 5000})
    assert obs["instruction"] == ("ab" * 5000)[:MAX_INSTRUCTION_CHARS]
    assert env.reset(seed=0, options={"task": "pickup apple",
                                      "instruction": "ünïcödé"})[0]["instruction"] == "unicode"


def test_step_after_episode_end_raises(make_expert):
    e = gymnasium.make(ENV_ID, max_steps=2)
    try:
        e.reset(seed=0)
        e.step(4)
        assert e.step(4)[3]
        with pytest.raises(RuntimeError):
            e.step(4)
    finally:
        e.close()
    e = gymnasium.make(ENV_ID, task="pickup lettuce")  # and after success
    try:
        e.reset(seed=0)
        ex = make_expert(e.unwrapped.core)
        term = trunc = False
        while not (term or trunc):
            _, _, term, trunc, info = e.step(ex.act())
        assert term and info["success"]
        with pytest.raises(RuntimeError):
            e.step(4)
    finally:
        e.close()


def test_step_before_reset_raises():
    e = gymnasium.make(ENV_ID)
    try:
        with pytest.raises((RuntimeError, gymnasium.error.ResetNeeded)):
            e.step(0)
        with pytest.raises(RuntimeError):
            e.unwrapped.step(0)
    finally:
        e.close()


def test_core_rejects_bad_max_steps():
    for bad in (0, -1, 2.5, True, "10"):
        with pytest.raises(ValueError):
            KitchenCore(max_steps=bad)


# ------------------------------------------------------------------ episode records

def test_episode_record_replays_bit_for_bit(env, make_core, make_expert):
    """The record that comes with a physics error (reset RNG state, arguments, actions) re-runs the
    episode exactly: the same observations, rewards and infos; for an expert place episode, the
    same final physics state."""
    import json

    obs, info = env.reset(seed=5)
    rng = np.random.default_rng(3)
    live = []
    for _ in range(30):
        step = env.step(int(rng.choice(np.flatnonzero(info["action_mask"]))))
        live.append(step)
        info = step[4]
        if step[2] or step[3]:
            break
    record = json.loads(json.dumps(env.unwrapped.core.episode_record()))  # it survives JSON
    assert len(record["actions"]) == len(live) and record["task"] is None
    core, replayed = KitchenCore.replay(json.dumps(record))
    try:
        assert len(replayed) == len(live)
        for (oa, ra, ta, tra, ia), (ob, rb, tb, trb, ib) in zip(live, replayed):
            assert_obs_equal(oa, ob)
            assert ra == rb and ta == tb and tra == trb
            assert_info_equal(ia, ib)
    finally:
        core.close()

    placer = make_core("train")
    placer.reset(np.random.default_rng(8), task="place apple in pot")
    expert = make_expert(placer)
    expert.reset()
    while not placer.done:
        placer.step(expert.act())
    assert placer.best == 2
    core, replayed = KitchenCore.replay(placer.episode_record())
    try:
        assert replayed[-1][2] and core.best == 2
        assert core.sim.data.qpos.tobytes() == placer.sim.data.qpos.tobytes()
    finally:
        core.close()
    with pytest.raises(ValueError, match="missing rng_state, actions"):
        KitchenCore.replay({"split": "train", "tasks": []})


def test_pickup_name_swap_describes_pickups_with_renamed_training_descriptions():
    """PickupNameSwap: with p = 1 every pickup episode's instruction is one of the renamed
    training descriptions of its own task's object, often not one of that task's four; the
    episode's task (what pays the reward) is the one the text names; a seed repeats the episodes;
    given options pass through; p = 0 leaves the env's own descriptions."""
    from kitchen_mj.envs import PickupNameSwap

    def episodes(p, seed, n=40, tasks="pickup"):
        e = PickupNameSwap(gymnasium.make("kitchen_mj/Kitchen-v0", tasks=tasks), p)
        out = [e.reset(seed=seed)[0]["instruction"]]
        tasks_seen = [e.unwrapped.core.task.name]
        for _ in range(n - 1):
            out.append(e.reset()[0]["instruction"])
            tasks_seen.append(e.unwrapped.core.task.name)
        return e, list(zip(tasks_seen, out))

    e, eps = episodes(1.0, seed=3)
    borrowed = 0
    for task, text in eps:
        obj = task.split()[1]
        assert text in language.renamed_pickup_descriptions(obj), (task, text)
        assert language.mentions_pickup_object(text, obj)
        borrowed += text not in {d.text for d in language.descriptions(split="train", task=task)}
    assert borrowed >= 25 and len({t for t, _ in eps}) >= 6
    assert episodes(1.0, seed=3)[1] == eps and episodes(1.0, seed=4)[1] != eps
    obs, _ = e.reset(options={"task": "pickup pot", "instruction": "Take the pot."})
    assert obs["instruction"] == "Take the pot." and e.unwrapped.core.task.name == "pickup pot"
    for task, text in episodes(0.0, seed=3, n=20)[1] + episodes(1.0, seed=3, n=20, tasks="place_slice")[1]:
        assert text in {d.text for d in language.descriptions(split="train", task=task)}, (task, text)


@pytest.mark.parametrize("kwargs, p, says", [({"split": "unseen_desc"}, 0.5, "train split"),
                                             ({}, 1.5, "probability in"), ({}, True, "probability in")])
def test_pickup_name_swap_refuses_held_out_splits_and_bad_probabilities(kwargs, p, says):
    from kitchen_mj.envs import PickupNameSwap

    with pytest.raises(ValueError, match=says):
        PickupNameSwap(gymnasium.make("kitchen_mj/Kitchen-v0", **kwargs), p)
    with pytest.raises(TypeError, match="wraps a kitchen_mj Kitchen env"):
        PickupNameSwap(gymnasium.make("CartPole-v1"), 0.5)


def test_name_swap_task_p_describes_seen_place_slice_episodes_with_renamed_training_descriptions():
    """task_p = 1: every seen place/slice episode's instruction is one of its task's renamed
    training descriptions (often another task's, renamed), the task that pays stays the episode's,
    a seed repeats the episodes; pickups keep their own renaming (p); task_p = 0 leaves each
    episode its own task's descriptions."""
    from kitchen_mj.envs import PickupNameSwap

    def episodes(p, task_p, seed, n=40, tasks="place_slice"):
        e = PickupNameSwap(gymnasium.make("kitchen_mj/Kitchen-v0", tasks=tasks), p, task_p=task_p)
        out = [(e.reset(seed=seed)[0]["instruction"], e.unwrapped.core.task.name)]
        out += [(e.reset()[0]["instruction"], e.unwrapped.core.task.name) for _ in range(n - 1)]
        return [(task, text) for text, task in out]

    eps = episodes(0.0, 1.0, seed=3)
    borrowed = 0
    for task, text in eps:
        assert text in language.renamed_task_descriptions(task), (task, text)
        borrowed += text not in {d.text for d in language.descriptions(split="train", task=task)}
    assert borrowed >= 25 and len({t for t, _ in eps}) >= 8
    assert episodes(0.0, 1.0, seed=3) == eps and episodes(0.0, 1.0, seed=4) != eps
    # off: each episode described by one of its own task's training descriptions (the first
    # episode's task is drawn before any renaming draw, so it is the same)
    off = episodes(0.0, 0.0, seed=3)
    assert off[0][0] == eps[0][0]
    for task, text in off:
        assert text in {d.text for d in language.descriptions(split="train", task=task)}, (task, text)
    # with pickups in the mix, the pickups are renamed by p alone
    for task, text in episodes(1.0, 1.0, seed=5, tasks=None):
        pool = language.renamed_pickup_descriptions(task.split()[1]) if task.startswith("pickup ") \
            else language.renamed_task_descriptions(task)
        assert text in pool, (task, text)
    with pytest.raises(ValueError, match="task_p must be a probability"):
        PickupNameSwap(gymnasium.make("kitchen_mj/Kitchen-v0"), 0.5, task_p=1.5)


def test_pickup_name_swap_landmark_p_swaps_the_landmarks_of_pickup_descriptions():
    """landmark_p = 1: every pickup episode whose drawn training description (renamed or its own)
    has a landmark gets other objects' names in its place; the task that pays and its own object's
    name stay; a seed repeats the episodes; with p = 0 the descriptions are the task's own (swapped);
    landmark_p = 0 gives exactly the episodes of a wrapper without it."""
    from kitchen_mj.envs import PickupNameSwap

    def episodes(p, landmark_p, seed, n=40):
        e = PickupNameSwap(gymnasium.make("kitchen_mj/Kitchen-v0", tasks="pickup"), p, landmark_p=landmark_p)
        out = [(e.reset(seed=seed)[0]["instruction"], e.unwrapped.core.task.name)]
        out += [(e.reset()[0]["instruction"], e.unwrapped.core.task.name) for _ in range(n - 1)]
        e.close()
        return [(task, text) for text, task in out]

    eps = episodes(0.8, 1.0, seed=3)
    swapped = 0
    for task, text in eps:
        obj = task.split()[1]
        assert language.mentions_pickup_object(text, obj) and not language.has_landmark(text), (task, text)
        swapped += text not in language.renamed_pickup_descriptions(obj)
    assert swapped >= 12
    assert episodes(0.8, 1.0, seed=3) == eps
    own = episodes(0.0, 1.0, seed=3)
    for task, text in own:
        texts = [d.text for d in language.descriptions(split="train", task=task)]
        assert text in texts or any(language.has_landmark(t) and text != t for t in texts), (task, text)
    assert any(text not in {d.text for d in language.descriptions(split="train", task=task)} for task, text in own)
    plain = PickupNameSwap(gymnasium.make("kitchen_mj/Kitchen-v0", tasks="pickup"), 0.8)
    first = [(plain.reset(seed=3)[0]["instruction"], plain.unwrapped.core.task.name)]
    first += [(plain.reset()[0]["instruction"], plain.unwrapped.core.task.name) for _ in range(39)]
    plain.close()
    assert [(task, text) for text, task in first] == episodes(0.8, 0.0, seed=3)
    with pytest.raises(ValueError, match="landmark_p must be a probability"):
        PickupNameSwap(gymnasium.make("kitchen_mj/Kitchen-v0"), 0.5, landmark_p=2.0)
