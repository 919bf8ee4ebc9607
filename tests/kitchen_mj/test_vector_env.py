"""gymnasium's AsyncVectorEnv over kitchen_mj (spawned workers, as PITFALLS.md requires).

Each check runs in a subprocess with a timeout and its own process group: a hung worker (an EGL
context inherited across fork, a deadlocked pipe) fails the test instead of hanging the run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent('''
    import functools, sys
    import numpy as np
    import gymnasium
    import kitchen_mj
    from kitchen_mj.world import NUM_ACTIONS, MAX_VISIBLE

    def main(shared_memory, parent_renderer):
        if parent_renderer:  # an EGL context in the parent before the workers start
            import mujoco
            from kitchen_mj.sim import KitchenSim
            sim = KitchenSim()
            sim.reset(np.random.default_rng(0))
            assert sim.frame().rgb.std() > 0
            print("parent renderer ready", flush=True)
        make = functools.partial(gymnasium.make, kitchen_mj.ENV_ID, max_steps=12)
        if shared_memory:  # gymnasium's own default, known to leave Text observations stale
            envs = gymnasium.vector.AsyncVectorEnv([make, make], context="spawn", shared_memory=True)
            obs, info = envs.reset(seed=[10, 11])
            print("STALE" if not any(s.strip() for s in obs["instruction"]) else "LIVE", flush=True)
            envs.close()
            return
        envs = kitchen_mj.make_vector_env(2, max_steps=12)
        ref = gymnasium.vector.SyncVectorEnv([make, make])  # the same envs in this process
        try:
            assert envs.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
            obs, info = envs.reset(seed=[10, 11])
            robs, rinfo = ref.reset(seed=[10, 11])
            rng = np.random.default_rng(0)
            ends = 0
            for t in range(31):
                assert obs["rgb"].shape == (2, 84, 84, 3) and obs["rgb"].dtype == np.uint8, t
                assert obs["objects"].shape == (2, MAX_VISIBLE) and obs["objects"].dtype == np.int64, t
                assert obs["subgoals_done"].shape == (2,) and obs["subgoals_done"].dtype == np.int64, t
                assert isinstance(obs["instruction"], tuple) and len(obs["instruction"]) == 2, t
                assert envs.observation_space.contains(obs), t
                assert info["action_mask"].shape == (2, NUM_ACTIONS) and info["action_mask"].dtype == bool, t
                for k in ("rgb", "objects", "subgoals_done"):
                    assert np.array_equal(obs[k], robs[k]), (t, k)
                got = [s[:60] for s in obs["instruction"]]
                assert obs["instruction"] == robs["instruction"], ("step", t, "async:", got, "sync:", robs["instruction"])
                assert all(s.strip() for s in obs["instruction"]), (t, got)
                assert np.array_equal(info["action_mask"], rinfo["action_mask"]), t
                if t == 30:
                    break
                actions = np.array([rng.choice(np.flatnonzero(info["action_mask"][i])) for i in range(2)])
                obs, r, term, trunc, info = envs.step(actions)
                robs, rr, rterm, rtrunc, rinfo = ref.step(actions)
                assert np.array_equal(r, rr) and np.array_equal(term, rterm) and np.array_equal(trunc, rtrunc)
                if "action_ok" in info:  # absent when every env autoreset on this step
                    assert info["action_ok"][info["_action_ok"]].all(), t  # a masked action succeeds
                ends += int((term | trunc).sum())
            assert ends >= 2, "no episode ended: the autoreset path was not exercised"
        finally:
            envs.close()
            ref.close()
        print("OK", flush=True)

    if __name__ == "__main__":
        main(sys.argv[1] == "1", sys.argv[2] == "1")
''')


def run_script(tmp_path, *args, timeout=150):
    path = tmp_path / "vector_check.py"
    path.write_text(SCRIPT)
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.Popen([sys.executable, str(path), *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the script and its workers: one process group
        out, _ = proc.communicate()
        pytest.fail(f"vector env hung (> {timeout} s):\n{out}")
    return proc.returncode, out


def test_async_vector_env_batches_right(tmp_path):
    rc, out = run_script(tmp_path, 0, 0)
    assert rc == 0 and "OK" in out, out


def test_gymnasium_shared_memory_still_drops_text_observations(tmp_path):
    """Why make_vector_env passes shared_memory=False: gymnasium 1.4 reads a Text space out of
    shared memory once, at construction. If this starts failing, gymnasium fixed it."""
    rc, out = run_script(tmp_path, 1, 0)
    assert rc == 0 and "STALE" in out, out


def test_parent_egl_context_does_not_hang_spawned_workers(tmp_path):
    rc, out = run_script(tmp_path, 0, 1)
    assert rc == 0 and "parent renderer ready" in out and "OK" in out, out


def test_make_vector_env_works_from_python_c():
    """The spawned workers register the env id themselves: make_vector_env works where the
    parent's __main__ is no file that imports kitchen_mj (python -c here; a notebook alike)."""
    code = ("import kitchen_mj\n"
            "envs = kitchen_mj.make_vector_env(2, max_steps=5)\n"
            "obs, info = envs.reset(seed=0)\n"
            "obs, *_ = envs.step([0, 1])\n"
            "print('instructions', all(str(t).strip() for t in obs['instruction']), obs['rgb'].shape)\n"
            "envs.close()\n")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=180,
                         env={k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"})
    assert out.returncode == 0, out.stderr[-3000:]
    assert "instructions True (2, 84, 84, 3)" in out.stdout, out.stdout
