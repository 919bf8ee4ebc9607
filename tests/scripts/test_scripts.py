"""The user-facing scripts, run as a user would: in a subprocess, headless, with tiny budgets."""

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def run(*args, timeout=300):
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    env.setdefault("MUJOCO_GL", "egl")
    out = subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def test_export_video_writes_an_mp4_of_an_expert_episode(tmp_path):
    import imageio.v2 as imageio

    path = tmp_path / "ep.mp4"
    out = run("scripts/export_video.py", "--task", "pickup knife", "--policy", "expert", "--out", str(path))
    assert "success 1/1" in out
    frames = list(imageio.get_reader(str(path), format="FFMPEG").iter_data())
    assert len(frames) >= 5
    h, w, _ = frames[0].shape
    assert w >= 480 + 360 and h >= 360 and h % 16 == 0 and w % 16 == 0
    assert np.std(frames[0]) > 10


def test_export_video_with_osmesa_and_a_random_policy(tmp_path):
    path = tmp_path / "ep.mp4"
    env_out = subprocess.run(
        [sys.executable, "scripts/export_video.py", "--task", "slice bread with knife", "--policy", "random",
         "--max-steps", "6", "--out", str(path)], cwd=ROOT, capture_output=True, text=True, timeout=300,
        env={**{k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}, "MUJOCO_GL": "osmesa"})
    assert env_out.returncode == 0, env_out.stderr
    assert path.stat().st_size > 1000


def test_evaluate_prints_table_3():
    out = run("scripts/evaluate.py", "--policy", "random", "--episodes", "1", "--max-steps", "5")
    assert "| model | seen tasks / seen desc | seen tasks / unseen desc | unseen tasks obj-obj |" in out
    assert "| random (valid actions) |" in out


def test_make_pictures_writes_both_pictures(tmp_path):
    out = run("scripts/make_pictures.py", "--out-dir", str(tmp_path))
    assert str(tmp_path / "kitchen.png") in out and str(tmp_path / "egocentric_strip.png") in out
    overview = cv2.imread(str(tmp_path / "kitchen.png"))
    strip = cv2.imread(str(tmp_path / "egocentric_strip.png"))
    assert overview is not None and overview.shape == (480, 640, 3) and overview.std() > 10
    # 8 frames of 84x84, each padded by 2 pixels, doubled
    assert strip is not None and strip.shape == (2 * 88, 2 * 8 * 88, 3)
    frames = [strip[4:-4, 2 * 88 * k + 4:2 * 88 * (k + 1) - 4] for k in range(8)]
    assert all(f.std() > 5 for f in frames)
    assert not np.array_equal(frames[0], frames[-1])  # the expert moved between the first and last frame
    missing = subprocess.run([sys.executable, "scripts/make_pictures.py", "--out-dir", str(tmp_path / "nope")],
                             cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert missing.returncode != 0 and "is not an existing folder" in missing.stderr


def test_plot_learning_overlays_runs_and_refuses_a_foreign_csv(tmp_path):
    for name, shift in (("a", 0.0), ("b", 0.1)):
        (tmp_path / name).mkdir()
        rows = ["step,tag,value,wall_time"]
        for i in range(1, 6):
            rows += [f"{1000 * i},charts/success_rate,{0.1 * i + shift},{100.0 + 60 * i}",
                     f"{1000 * i},eval/unseen_desc/success_rate,{0.1 * i},{100.0 + 60 * i}"]
            if name == "b":
                rows += [f"{1000 * i},eval_averaged/unseen_desc/success_rate,{0.1 * i},{100.0 + 60 * i}"]
        (tmp_path / name / "metrics.csv").write_text("\n".join(rows) + "\n")
    png = tmp_path / "curve.png"
    out = run("scripts/plot_learning.py", str(png), str(tmp_path / "a" / "metrics.csv"),
              str(tmp_path / "b" / "metrics.csv"), "--labels", "A,B", "--x", "minutes")
    assert "wrote" in out and png.stat().st_size > 10_000
    assert out.strip().endswith("wrote {}: A: training episodes; A: greedy, unseen_desc; B: training episodes; "
                                "B: greedy, unseen_desc; B: greedy, averaged weights, unseen_desc".format(png)), out
    (tmp_path / "bad.csv").write_text("x,y\n1,2\n")
    bad = subprocess.run([sys.executable, "scripts/plot_learning.py", str(png), str(tmp_path / "bad.csv")],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "not a train.py metrics.csv" in bad.stderr


def test_evaluate_selects_columns_by_task_tag_and_refuses_unknown_tags():
    out = run("scripts/evaluate.py", "--policy", "random", "--episodes", "1", "--max-steps", "3", "--tags", "pickup")
    assert "| model | pickup / seen desc | pickup / unseen desc |" in out
    assert "obj-obj" not in out
    bad = subprocess.run([sys.executable, "scripts/evaluate.py", "--policy", "random", "--tags", "pickup,bogus"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "--tags takes tags from" in bad.stderr


def test_probe_language_fits_the_training_descriptions_and_scores_held_out_ones():
    out = run("scripts/probe_language.py", "--seeds", "1", "--steps", "200", "--word-dropout", "0",
              "--name-swap", "0,0.8", "--per-description")
    rows = [line.split() for line in out.splitlines() if line.split()[:1] in (["gru"], ["bigru"])]
    assert [(r[0], r[2], r[3]) for r in rows] == [("gru", "0.00", "0.00"), ("gru", "0.80", "0.00"),
                                                  ("bigru", "0.00", "0.00"), ("bigru", "0.80", "0.00")]
    for r in rows:
        train, held = float(r[4]), float(r[5])
        assert train >= 0.95, out  # 40 descriptions, 10 objects: the text pathway can fit them (renamed too)
        assert 0.0 <= held <= 1.0
    per = [line for line in out.splitlines() if line.startswith("    ")]
    assert len(per) == 40 and all(float(p.split()[0]) in (0.0, 1.0) for p in per)
    for bad, says in ((["--text-encoder", "lstm"], "valid: gru, bigru"), (["--word-dropout", "1"], "[0, 1)"),
                      (["--name-swap", "2"], "[0, 1]"), (["--landmark-swap", "x"], "--landmark-swap: expected")):
        res = subprocess.run([sys.executable, "scripts/probe_language.py", *bad], cwd=ROOT, capture_output=True,
                             text=True, timeout=60)
        assert res.returncode == 2 and says in res.stderr, res.stderr


def test_probe_language_place_slice_scores_both_subgoals_on_every_split():
    out = run("scripts/probe_language.py", "--stage", "place_slice", "--text-encoder", "bigru", "--seeds", "1",
              "--steps", "150", "--name-swap", "0.8", "--task-swap", "0,0.5")
    rows = [line.split() for line in out.splitlines() if line.split()[:1] == ["bigru"]]
    assert [(r[1], r[2]) for r in rows] == [("0.80", "0.00"), ("0.80", "0.50")], out
    for r in rows:  # four splits, each "first/second ±s.e."
        cells = [tuple(float(x) for x in c.split("/")) for c in r[3::2]]
        assert len(cells) == 4 and all(0.0 <= x <= 1.0 for c in cells for x in c), out
        assert min(cells[0]) >= 0.95, out  # the training descriptions are fitted
    res = subprocess.run([sys.executable, "scripts/probe_language.py", "--stage", "place_slice", "--task-swap", "x"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--task-swap: expected comma-separated numbers" in res.stderr, res.stderr


def test_probe_language_refuses_a_file_that_is_no_checkpoint(tmp_path):
    (tmp_path / "notes.pt").write_text("hello")
    for path, says in ((tmp_path / "notes.pt", "not a checkpoint"), (tmp_path / "none.pt", "no such file")):
        res = subprocess.run([sys.executable, "scripts/probe_language.py", "--checkpoint", str(path)], cwd=ROOT,
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 1 and says in res.stderr and str(path) in res.stderr, res.stderr[-2000:]
        assert "Traceback" not in res.stderr


def test_probe_language_reads_a_checkpoint(tmp_path):
    """--checkpoint prints a trained agent's reading of all 50 pickup descriptions; a text pathway
    fitted to the training descriptions ranks each one's object first."""
    import dataclasses
    import importlib.util

    import torch

    from agent.checkpoint import capture_rng, save_checkpoint
    from agent.dqn import DoubleDQN

    spec = importlib.util.spec_from_file_location("probe_language", ROOT / "scripts" / "probe_language.py")
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    enc = probe.ObsEncoder()
    model, cfg = probe.fit_text_pathway("bigru", 0.0, 0, probe.pickup_data(enc), len(enc.vocab), 200, 1e-3)

    def write(path, cfg, state):
        learner = DoubleDQN(cfg)
        learner.online.load_state_dict(state)
        save_checkpoint(path, {"learner": learner.state_dict(), "counters": {"env_steps": 7}, "epsilon": 0.0,
                               "rng": capture_rng(np.random.default_rng(0)), "config": {},
                               "model_config": dataclasses.asdict(cfg)})

    write(tmp_path / "fit.pt", cfg, model.state_dict())
    out = run("scripts/probe_language.py", "--checkpoint", str(tmp_path / "fit.pt"))
    lines = [line for line in out.splitlines() if line.startswith("  ")]
    assert len(lines) == 50 and sum(" unseen_desc " in line for line in lines) == 10
    assert "text encoder bigru, 7 env steps" in out
    assert "ranks the target first among the pickup objects in 40/40" in out, out
    # the two-subgoal types: each description read once per subgoal, scored among that subgoal's objects
    assert probe.role_objects("place", 1) == ["pan", "plate", "pot"] and probe.role_objects("slice", 0) == ["butterknife", "knife"]
    out = run("scripts/probe_language.py", "--checkpoint", str(tmp_path / "fit.pt"), "--tags", "seen,task_obj")
    lines = [line for line in out.splitlines() if line.startswith("  ")]
    assert len(lines) == (15 + 5) * 5 * 2  # (seen + task-obj types) x 5 descriptions x 2 subgoals
    assert sum(" subgoal 2 attends " in line for line in lines) == 100
    for head in ("seen place train subgoal 1:", "seen slice unseen_desc subgoal 2:", "task_obj place task_obj subgoal 2:"):
        assert head in out, out[-3000:]
    assert "among the 3 objects of that subgoal" in out and "pickup objects" not in out
    res = subprocess.run([sys.executable, "scripts/probe_language.py", "--checkpoint", str(tmp_path / "fit.pt"),
                          "--tags", "seen,places"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--tags takes comma-separated task tags of pickup, seen, obj_obj, task_obj" in res.stderr
    rnn = dataclasses.replace(cfg, name="rnn")
    torch.manual_seed(0)
    write(tmp_path / "rnn.pt", rnn, DoubleDQN(rnn).online.state_dict())
    res = subprocess.run([sys.executable, "scripts/probe_language.py", "--checkpoint", str(tmp_path / "rnn.pt")],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and "holds model 'rnn'" in res.stderr, res.stderr


def test_replay_episode_reruns_records_and_flags_a_missing_error(tmp_path):
    import json

    from kitchen_mj.core import KitchenCore

    core = KitchenCore(split="train", tasks="place_slice")
    try:
        core.reset(np.random.default_rng(4))
        rng = np.random.default_rng(0)
        for _ in range(12):
            core.step(int(rng.choice(np.flatnonzero(core.info()["action_mask"]))))
            if core.done:
                break
        record = core.episode_record()
        task = core.task.name
    finally:
        core.close()
    path = tmp_path / "physics_errors.jsonl"
    path.write_text(json.dumps({"env_steps": 10, "error": "", "record": record}) + "\n"
                    + json.dumps({"env_steps": 20, "error": "pot left the room", "record": record}) + "\n")
    out = run("scripts/replay_episode.py", str(path), "--index", "0", "--verbose")
    assert f"{task!r}" in out and f"{len(record['actions'])} steps" in out
    assert len([line for line in out.splitlines() if line.startswith("  step")]) == len(record["actions"])
    assert "replayed error: ''" in out and "DIFFERS" not in out
    res = subprocess.run([sys.executable, "scripts/replay_episode.py", str(path)], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 1 and res.stdout.count("DIFFERS") == 1, res.stdout + res.stderr
    (tmp_path / "bad.jsonl").write_text('{"error": "x"}\n')
    res = subprocess.run([sys.executable, "scripts/replay_episode.py", str(tmp_path / "bad.jsonl")], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and 'bad.jsonl:1 has no "record"' in res.stderr, res.stderr


def test_check_placements_counts_no_physics_errors_and_refuses_bad_names():
    out = run("scripts/check_placements.py", "--object", "pot", "--onto", "counter,table", "--every", "25")
    assert "pot onto counter: 0 of " in out and "pot onto table: 0 of " in out, out
    res = subprocess.run([sys.executable, "scripts/check_placements.py", "--object", "sink"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "cannot be picked up; valid:" in res.stderr, res.stderr


def test_pretrain_encoder_writes_a_file_that_train_py_takes(tmp_path):
    """scripts/pretrain_encoder.py, tiny: an encoder file and its JSON record; train.py trains on
    it (frozen mode) and says which file it used; bad settings are refused before anything runs."""
    import json

    enc = tmp_path / "enc.pt"
    out = run("scripts/pretrain_encoder.py", "--out", str(enc), "--frames", "60", "--epochs", "1", "--threads", "1",
              "--batch-size", "16")
    assert f"wrote {enc}" in out and "held out: cell_acc=" in out
    record = json.loads((tmp_path / "enc.pt.json").read_text())
    assert record["config"]["frames"] == 60 and record["frames"] == 60 and "heading_acc" in record["metrics"]
    trained = run("scripts/train.py", "--encoder-weights", str(enc), "--run-name", "t", "--runs-dir", str(tmp_path),
                  "--curriculum", "pickup", "--pickup-steps", "60", "--num-envs", "1", "--vector", "sync",
                  "--learning-starts", "30", "--batch-size", "8", "--eval-episodes", "1", "--progress", "false",
                  "--save-replay", "false", "--buffer-size", "1000")
    assert f"from {enc}" in trained and "mode=frozen" in trained
    for bad, says in ((["--method", "pixels"], "method must be one of labels, reconstruction"),
                      (["--frames", "5"], "frames must be an integer >= 20"),
                      (["--out", str(tmp_path / "no" / "enc.pt")], "does not exist")):
        res = subprocess.run([sys.executable, "scripts/pretrain_encoder.py", *bad], cwd=ROOT, capture_output=True,
                             text=True, timeout=120)
        assert res.returncode == 2 and says in res.stderr, res.stderr[-1000:]


def test_bench_train_compare_prints_both_modes_as_one_json_object():
    import json

    out = run("scripts/bench_train.py", "--compare", "--json", "--steps", "200", "--window", "100",
              "--learning-starts", "100", "--set", "num_envs=2", "--set", "batch_size=16", timeout=600)
    report = json.loads(out)
    for mode in ("frozen", "end_to_end"):
        r = report[mode]
        for key in ("env_steps_per_s", "updates_per_s", "samples_per_s", "batch_size"):
            assert r[key] > 0, (mode, key)
        # medians over windows, each of its own figure; a batch counts as sampled when it is handed to the
        # update and the update when it finishes (in its own thread in the frozen mode): near, not equal
        assert r["batch_size"] == 16 and r["samples_per_s"] == pytest.approx(r["updates_per_s"] * 16, rel=0.15)
    assert report["frozen"]["encoder"] == "small" and report["end_to_end"]["encoder"] == "nature"
    # each mode's pickup stage as train.py trains it: the frozen default with the grounding term at 0.125
    assert (report["frozen"]["replay_ratio"], report["frozen"]["grounding_loss"]) == (0.125, 1.0)
    assert (report["end_to_end"]["replay_ratio"], report["end_to_end"]["grounding_loss"]) == (0.25, 0.0)
    assert report["frozen"]["stage"] == report["end_to_end"]["stage"] == "pickup"
    # the place/slice stage at its own settings: the run's replay ratio, no grounding term
    out = run("scripts/bench_train.py", "--mode", "frozen", "--stage", "place_slice", "--json", "--steps", "200",
              "--window", "100", "--learning-starts", "100", "--set", "num_envs=2", "--set", "batch_size=16", timeout=600)
    place = json.loads(out)["frozen"]
    assert (place["stage"], place["replay_ratio"], place["grounding_loss"]) == ("place_slice", 0.0625, 0.0)
    assert place["updates_per_s"] > 0 and place["samples_per_env_step"] == 1.0
    assert report["ratio"]["samples_per_s"] == pytest.approx(
        report["frozen"]["samples_per_s"] / report["end_to_end"]["samples_per_s"])


def test_probe_language_landmark_swap_keeps_labels_and_swaps_only_descriptions_with_landmarks():
    """The probe's --landmark-swap: each batch keeps every description's label; with probability 1
    every description (renamed or not) that has a landmark comes with another object's name in its
    place, and the others are as they were; 0 gives the batch of the code without it."""
    import importlib.util

    from kitchen_mj import language

    spec = importlib.util.spec_from_file_location("probe_language", ROOT / "scripts" / "probe_language.py")
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)
    enc = probe.ObsEncoder()
    data = probe.pickup_data(enc)
    plain_tok, plain_y = probe.pickup_batch(data, np.random.default_rng(1), 0.0)
    tok, y = probe.pickup_batch(data, np.random.default_rng(1), 0.0, 1.0)
    assert (y == plain_y).all()
    texts = data["train"][2]
    changed = (tok != plain_tok).any(axis=1)
    assert changed.tolist() == [language.has_landmark(t) for t in texts] and changed.sum() >= 15
    vocab = enc.vocab
    for row in np.flatnonzero(changed):
        words = [vocab.words[i] for i in tok[row] if i != 0]
        assert "the" in words and any(w in {"apple", "tomato", "mug", "pan", "pot", "knife", "spoon", "bread",
                                             "lettuce", "potato", "plate"} for w in words)
    a, b = (probe.pickup_batch(data, np.random.default_rng(2), 0.8, 0.0) for _ in range(2))
    assert (a[0] == b[0]).all() and (a[1] == b[1]).all()
    # with renaming, the swap works on the renamed description, whose label is the new object
    tok, y = probe.pickup_batch(data, np.random.default_rng(3), 1.0, 1.0)
    assert (y != data["train"][1]).any()
