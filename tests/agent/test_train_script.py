"""scripts/train.py end to end in a subprocess (tiny budgets, the real env and network, the
frozen encoder that ships in weights/ unless a test says otherwise): it writes a checkpoint and
logs, --resume continues with the same counters, Ctrl-C saves."""

from __future__ import annotations

import csv
import dataclasses
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from agent import collect, config, machine
from agent.dqn import resolve_amp_bf16
from sigint_helpers import interrupt_once_training  # tests/

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "train.py"
TINY = ["--encoder", "small", "--buffer-size", "2000", "--learning-starts", "40", "--batch-size", "8",
        "--max-steps", "15", "--log-every", "20", "--eval-episodes", "1", "--eval-every", "0",
        "--progress", "false", "--torch-threads", "1"]


def _run(args: list[str], timeout: float = 120) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


def _counters(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)["counters"]


def _csv(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def test_help_lists_every_field():
    """train.py --help lists every setting with its docstring and default, the modes' presets and
    the frozen encoder's options among them."""
    text = _run(["--help"]).stdout
    docs = config.field_docs(config.TrainConfig)
    for f in dataclasses.fields(config.TrainConfig):
        assert "--" + f.name.replace("_", "-") in text
        assert docs.get(f.name), f"field {f.name} has no docstring"
    for flag in ("--mode", "--encoder-weights", "--pickup-share"):
        assert flag in text
    assert "end_to_end: 32" in " ".join(text.split())  # --batch-size's preset of the other mode
    args, given = config.parse_args(["--save-replay", "false", "--resume", "--num-envs", "3"])
    assert args.save_replay is False and args.resume is True and args.num_envs == 3
    assert given == {"save_replay", "resume", "num_envs"}
    # --mode end_to_end takes that mode's preset for what is not given
    e2e, given = config.parse_args(["--mode", "end_to_end", "--batch-size", "64"])
    assert e2e.mode == "end_to_end" and e2e.batch_size == 64
    assert e2e.replay_ratio == config.MODE_PRESETS["end_to_end"]["replay_ratio"] != config.TrainConfig.replay_ratio


def test_train_curriculum_then_resume(tmp_path):
    runs = str(tmp_path)
    first = _run(["--run-name", "tiny", "--runs-dir", runs, "--num-envs", "2", "--vector", "async",
                  "--curriculum", "pickup,place_slice", "--pickup-steps", "130", "--place-slice-steps", "60",
                  "--save-every", "100", "--n-step", "2", "--text-encoder", "bigru", "--average-horizon", "8",
                  "--eval-splits-place-slice", "unseen_desc,obj_obj,task_obj", *TINY])
    run = tmp_path / "tiny"
    assert (run / "checkpoint.pt").is_file() and (run / "checkpoint.pt.prev").is_file()
    assert (run / "replay.npz").is_file()
    with np.load(run / "replay.npz") as replay:  # real instructions reached the buffer, not blanks
        tokens = replay["token_table"]
    assert len(tokens) >= 2 and ((tokens != 0).sum(axis=1) >= 3).all(), tokens[:, :8]
    assert list(run.glob("events.out.tfevents.*"))
    c1 = _counters(run / "checkpoint.pt")
    assert c1["stage"] == 1 and c1["stage_steps"] >= 60 and c1["env_steps"] >= 180
    assert c1["updates"] > 0 and c1["episodes"] > 0
    rows = _csv(run / "metrics.csv")
    tags = {r["tag"] for r in rows}
    for tag in ("charts/episode_return", "charts/epsilon", "charts/sps", "losses/td_loss", "losses/q_mean",
                "eval/unseen_desc/success_rate", "eval/obj_obj/success_rate", "eval/task_obj/success_rate",
                "eval_averaged/unseen_desc/success_rate", "eval_averaged/task_obj/success_rate"):
        assert tag in tags, tag
    learner = torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=True)["learner"]
    assert set(learner["averaged"]) == set(learner["online"])  # --average-horizon: the average is saved
    assert re.search(r"^done: run=tiny env_steps=\d+", first.stdout, re.M), first.stdout
    # Each stage's start is marked at its first env step; plot_learning.py --last-stage cuts the
    # run there: the pickup stage's rows and its closing evaluation stay out.
    starts = [(int(r["step"]), float(r["value"])) for r in rows if r["tag"] == "charts/stage_start"]
    switch = c1["env_steps"] - c1["stage_steps"]
    assert starts == [(0, 0.0), (switch, 1.0)], starts
    pickup_evals = [int(r["step"]) for r in rows if r["tag"] == "eval/train/success_rate"]
    assert switch in pickup_evals  # the pickup stage's own evaluation, at the switch
    sys.path.insert(0, str(ROOT / "scripts"))
    from plot_learning import last_stage, read_series
    series, first_t = read_series(run / "metrics.csv")
    cut, _ = last_stage(series, first_t, run / "metrics.csv")
    assert "eval/train/success_rate" not in cut and "eval/obj_obj/success_rate" in cut
    assert {v for _, v, _ in cut["charts/stage"]} == {1.0}
    later = [(int(r["step"]), float(r["value"])) for r in rows if r["tag"] == "charts/success" and int(r["step"]) > switch]
    assert later and [(s, v) for s, v, _ in cut["charts/success"]] == [(s - switch, v) for s, v in later]
    ends = [v for _, v, _ in cut["charts/success_rate"]]
    assert ends[-1] == pytest.approx(np.mean([v for _, v in later][-100:]))

    # Resuming with another network is refused, naming the file and the field; nothing is lost.
    wrong = subprocess.run([sys.executable, str(SCRIPT), "--run-name", "tiny", "--runs-dir", runs, "--resume",
                            "--text-encoder", "gru"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert wrong.returncode != 0
    assert "checkpoint.pt" in wrong.stderr and "text_encoder: file has 'bigru', expected 'gru'" in wrong.stderr, \
        wrong.stderr[-2000:]
    assert _counters(run / "checkpoint.pt") == c1

    # What a run killed after its last checkpoint leaves: log rows and events past it (which the
    # resumed run will log again), and a half-written last line.
    lost = c1["env_steps"] + 10_000
    from torch.utils.tensorboard import SummaryWriter
    with SummaryWriter(str(run)) as crashed:
        crashed.add_scalar("charts/episode_return", 99.0, lost)
    with open(run / "metrics.csv", "a") as f:
        f.write(f"{lost},charts/episode_return,99,0.0\n{lost},losses/td")

    # (the resumed part steps its async envs without overlapping them with the updates)
    second = _run(["--run-name", "tiny", "--runs-dir", runs, "--resume", "--place-slice-steps", "120",
                   "--overlap", "false"])
    m = re.search(r"resumed from .*: env_steps=(\d+) updates=(\d+) episodes=(\d+) stage=(\w+) stage_steps=(\d+)",
                  second.stdout)
    assert m, second.stdout
    assert [int(m[1]), int(m[2]), int(m[3]), m[4], int(m[5])] == [
        c1["env_steps"], c1["updates"], c1["episodes"], "place_slice", c1["stage_steps"]]
    assert "replay: " in second.stdout and "transitions from" in second.stdout
    c2 = _counters(run / "checkpoint.pt")
    assert c2["stage"] == 1 and c2["stage_steps"] >= 120
    assert c2["env_steps"] - c1["env_steps"] == c2["stage_steps"] - c1["stage_steps"]
    assert c2["updates"] > c1["updates"] and c2["episodes"] >= c1["episodes"]
    # The CSV continues: the resumed run appended rows at steps past the first run's end.
    rows2 = _csv(run / "metrics.csv")
    assert len(rows2) > len(rows)
    assert all(int(r["step"]) >= c1["env_steps"] for r in rows2[len(rows):])
    assert rows2[:len(rows)] == rows  # the rows up to the checkpoint, as they were
    # and the killed part's rows and events are gone: the CSV's and TensorBoard's steps end at the resumed run's
    assert max(int(r["step"]) for r in rows2) <= c2["env_steps"] \
        and all(None not in r and None not in r.values() for r in rows2)  # no partial or merged lines
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    events = EventAccumulator(str(run), size_guidance={"scalars": 0})
    events.Reload()
    returns = [e.step for e in events.Scalars("charts/episode_return")]
    assert lost not in returns and max(returns) <= c2["env_steps"]
    assert any(step <= c1["env_steps"] for step in returns) and any(step > c1["env_steps"] for step in returns)
    saved = torch.load(run / "checkpoint.pt", weights_only=True)
    assert saved["config"]["n_step"] == 2 and saved["config"]["place_slice_steps"] == 120
    # The last-100 window behind charts/success_rate carried on through the resume.
    assert c1["episodes"] > 0 and len(saved["recent"]["success"]) == min(100, c2["episodes"])
    assert len(saved["recent"]["returns"]) == len(saved["recent"]["success"])
    assert saved["config"]["average_horizon"] == 8 and "averaged" in saved["learner"]  # kept on resume
    # One machine record per start and resume: where each part trained, and in what precision.
    record = machine.record()
    assert [m["env_steps"] for m in saved["machines"]] == [0, c1["env_steps"]]
    restored = int(re.search(r"replay: (\d+) transitions from", second.stdout)[1])
    assert restored > 0 and [m["replay"] for m in saved["machines"]] == [0, restored]
    for m in saved["machines"]:
        assert {k: m[k] for k in record} == record
        assert m["device"] == "cpu" and m["amp_bf16"] is False  # a frozen encoder never runs in an update
    assert saved["encoder_weights"]["digest"] and saved["config"]["mode"] == "frozen"
    assert machine.describe() in second.stdout


def test_amp_bf16_on_runs_in_bfloat16_and_warns_where_the_cpu_has_no_amx(tmp_path):
    """--amp-bf16 on trains the CNN in bfloat16 on any CPU, and says so on stderr where that is
    the slow path (no AMX tiles): what this machine's flags call for, either way."""
    proc = _run(["--mode", "end_to_end", "--run-name", "bf16", "--runs-dir", str(tmp_path), "--num-envs", "1",
                 "--vector", "sync", "--curriculum", "pickup", "--pickup-steps", "60", "--save-replay", "false",
                 "--amp-bf16", "on", *TINY])
    warned = "warning: --amp-bf16 on: this CPU has no AMX bfloat16 tiles" in proc.stderr
    assert warned is not machine.has_amx_bf16(), proc.stderr[-2000:]
    saved = torch.load(tmp_path / "bf16" / "checkpoint.pt", weights_only=True)
    assert [m["amp_bf16"] for m in saved["machines"]] == [True] and saved["counters"]["updates"] > 0


def test_sigint_saves_before_exit(tmp_path):
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    args = ["--run-name", "sig", "--runs-dir", str(tmp_path), "--num-envs", "1", "--vector", "sync",
            "--curriculum", "pickup", "--pickup-steps", "1000000", "--save-replay", "false",
            "--replay-ratio", "2", *TINY]  # whole updates are due at every step, so also when it saves
    proc = subprocess.Popen([sys.executable, str(SCRIPT), *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    metrics = tmp_path / "sig" / "metrics.csv"
    # the second SIGINT is a copy of the same Ctrl-C, as table3.py passes on one that reached
    # train.py too: still one save
    out, err = interrupt_once_training(proc, metrics, timeout=60, again_after=0.2)
    assert proc.returncode == 130, err[-3000:]
    assert out.startswith("interrupted: run=sig") or "interrupted: run=sig" in out
    assert err.count("Ctrl-C: saving a checkpoint") == 1 and "Traceback" not in err, err[-3000:]
    c = _counters(tmp_path / "sig" / "checkpoint.pt")
    assert c["env_steps"] > 0 and c["stage"] == 0
    assert not (tmp_path / "sig" / "replay.npz").exists()
    # Ctrl-C left the stage unevaluated. Resumed with a budget that ends the stage where it stopped,
    # the run evaluates the stage at that step and trains no further; resumed so again, it does
    # nothing more.
    assert c["stage_evaluated"] is False
    ended = ["--run-name", "sig", "--runs-dir", str(tmp_path), "--resume", "--pickup-steps", str(c["stage_steps"])]
    _run(ended)
    evals = [r for r in _csv(metrics) if r["tag"].startswith("eval")]
    assert {r["tag"] for r in evals} >= {"eval/train/success_rate", "eval/unseen_desc/success_rate"}
    assert {int(r["step"]) for r in evals} == {c["env_steps"]}
    ce = _counters(tmp_path / "sig" / "checkpoint.pt")
    assert ce["stage_evaluated"] is True
    assert {k: ce[k] for k in ("env_steps", "updates", "episodes", "stage")} == \
        {k: c[k] for k in ("env_steps", "updates", "episodes", "stage")}
    _run(ended)
    assert [r for r in _csv(metrics) if r["tag"].startswith("eval")] == evals
    # Resumed without its replay, the run refills the buffer before it updates again.
    _run(["--run-name", "sig", "--runs-dir", str(tmp_path), "--resume", "--pickup-steps", str(c["env_steps"] + 80)])
    c2 = _counters(tmp_path / "sig" / "checkpoint.pt")
    assert c2["env_steps"] >= c["env_steps"] + 80 and c2["updates"] > c["updates"]
    # and the checkpoint says that this part began with an empty replay
    machines = torch.load(tmp_path / "sig" / "checkpoint.pt", weights_only=True)["machines"]
    assert [(m["env_steps"], m["replay"]) for m in machines] == [(0, 0)] + [(c["env_steps"], 0)] * 3


def test_a_save_that_cannot_be_written_warns_keeps_the_last_one_and_fails_at_the_end(tmp_path):
    """A full disk, made real by a file-size limit (RLIMIT_FSIZE) on the resumed run: each
    periodic save warns and training goes on, the final one exits with status 1 and says what
    failed and what is kept, and the files of the last good save are untouched and resume."""
    import resource

    runs = str(tmp_path)
    args = ["--run-name", "full", "--runs-dir", runs, "--num-envs", "1", "--vector", "sync",
            "--curriculum", "pickup", *TINY]
    _run([*args, "--pickup-steps", "60"])
    run = tmp_path / "full"
    kept = {p.name: p.read_bytes() for p in run.iterdir() if p.name.startswith(("checkpoint.pt", "replay.npz"))}
    assert {"checkpoint.pt", "replay.npz"} <= set(kept)
    c1 = _counters(run / "checkpoint.pt")
    limit = min(len(kept["checkpoint.pt"]), len(kept["replay.npz"])) // 2

    def full_disk():  # writes past the limit fail with EFBIG (SIGXFSZ ignored, as Python does anyway)
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.run([sys.executable, str(SCRIPT), *args, "--resume", "--pickup-steps", "140",
                           "--save-every", "40"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
                          preexec_fn=full_disk)
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-3000:]
    warnings = [line for line in proc.stderr.splitlines() if line.startswith("warning: at env step")]
    assert len(warnings) == 2, proc.stderr[-3000:]  # the saves at 80 and 120 env steps; training went on
    for line in warnings:
        assert f"could not write {run / 'replay.npz'}" in line and f"could not write {run / 'checkpoint.pt'}" in line
        assert f"its last complete checkpoint is at {c1['env_steps']} env steps" in line
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: the final save of run 'full' failed: could not write"), last
    assert f"its last complete checkpoint is at {c1['env_steps']} env steps" in last and "left as it was" in last
    assert f"free space on the disk of {run}: " in last
    # the last good save is as it was, with no temporary file beside it
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.name.startswith(("checkpoint.pt", "replay.npz"))} \
        == kept
    # and, with room again, the run resumes from it, replay included
    again = _run([*args, "--resume", "--pickup-steps", "100"])
    assert f"resumed from {run / 'checkpoint.pt'}: env_steps={c1['env_steps']} " in again.stdout
    assert f"transitions from {run / 'replay.npz'}" in again.stdout
    assert _counters(run / "checkpoint.pt")["env_steps"] >= 100


@pytest.mark.parametrize("mode", config.MODES)
def test_same_command_repeats_itself_across_the_stage_switch(tmp_path, mode):
    """Seeding in one place: one command run twice gives the same episodes, losses and weights,
    through a wrapping replay buffer, renamed pickup descriptions (--name-swap), an evaluation, the
    switch to the place/slice stage and its share of pickups; in either mode."""
    args = ["--mode", mode, "--num-envs", "2", "--vector", "async", "--curriculum", "pickup,place_slice",
            "--pickup-steps", "120", "--place-slice-steps", "80", "--save-replay", "false", "--save-every", "0",
            "--average-horizon", "8", *TINY, "--buffer-size", "60", "--eval-every", "100",
            "--eval-splits-pickup", "train", "--eval-splits-place-slice", "train", "--name-swap", "0.5",
            "--pickup-share", "0.3", "--replay-ratio", "0.25"]
    runs = {}
    for name in ("first", "second"):
        _run(["--run-name", name, "--runs-dir", str(tmp_path), *args])
        rows = [(r["step"], r["tag"], r["value"]) for r in _csv(tmp_path / name / "metrics.csv")
                if r["tag"].startswith(("charts/episode_", "charts/success", "losses/", "eval"))]
        learner = torch.load(tmp_path / name / "checkpoint.pt", map_location="cpu", weights_only=True)["learner"]
        runs[name] = (rows, learner)
    rows1, learner1 = runs["first"]
    stage2 = [r for r in rows1 if int(r[0]) > 120 and r[1] == "losses/td_loss"]
    assert stage2 and any(r[1] == "charts/episode_return" for r in rows1)  # the check covers the second stage
    rows2, learner2 = runs["second"]
    assert rows1 == rows2
    for kind in ("online", "target", "averaged"):
        for key, value in learner1[kind].items():
            assert torch.equal(value, learner2[kind][key]), (kind, key)


def test_the_default_pickup_stage_has_the_grounding_term_and_models_without_cross_modal_attention_train_without_it(capsys):
    """The default: the pickup stage at replay ratio 0.125 with the grounding term, landmark swaps,
    the place/slice stage at the run's batch 256 and 0.0625 without it; --mode end_to_end is the paper's (neither).
    A model without cross-modal attention trains the default without the term, and says so; the term
    asked for on such a model is refused."""
    cfg, given = config.parse_args([])
    assert cfg.landmark_swap == 0.5 and config.check_config(cfg) == ["pickup", "place_slice"]
    pickup, place = config.stage_config(cfg, "pickup"), config.stage_config(cfg, "place_slice")
    assert (pickup.grounding_loss, pickup.replay_ratio) == (1.0, 0.125)
    assert (pickup.batch_size, place.grounding_loss, place.replay_ratio, place.batch_size) == (256, 0.0, 0.0625, 256)
    assert capsys.readouterr().err == ""
    e2e, _ = config.parse_args(["--mode", "end_to_end"])
    assert e2e.landmark_swap == 0.0 and e2e.grounding_loss == 0.0
    assert config.stage_settings(e2e, "pickup") == config.stage_settings(e2e, "place_slice") == {}
    for model in ("rnn", "gated_attention", "no_cross_modal"):
        cfg, _ = config.parse_args(["--model", model])
        assert config.stage_settings(cfg, "pickup") == {"replay_ratio": 0.125}, model
        config.check_config(cfg)
        assert f"model {model} has no cross-modal attention" in capsys.readouterr().err
        assert config.preset("frozen", model=model).pickup_settings == "replay_ratio=0.125"
    cfg, _ = config.parse_args(["--model", "full"])
    assert config.stage_config(cfg, "pickup").grounding_loss == 1.0
    cfg, _ = config.parse_args(["--model", "rnn", "--pickup-settings", "grounding_loss=0.5"])
    with pytest.raises(SystemExit, match="--pickup-settings 'grounding_loss=0.5': --grounding-loss trains"):
        config.check_config(cfg)
    # from Python: the dataclass's default on such a model is refused with the flag named
    with pytest.raises(SystemExit, match="--pickup-settings 'grounding_loss=1.0,replay_ratio=0.125'"):
        config.check_config(config.TrainConfig(model="rnn"))
    assert config.without_grounding(" grounding-loss=1, replay_ratio=0.125 ,word_dropout=0.1") == \
        "replay_ratio=0.125,word_dropout=0.1"


def test_resume_keeps_renaming_off_for_a_checkpoint_older_than_it():
    """A checkpoint written before --name-swap existed trained without it: resuming one keeps it off
    (it is on by default now), unless the command line gives it; a newer checkpoint keeps its own.
    One from before the frozen mode resumes end to end, without a share of pickups."""
    TrainConfig, resumed = config.TrainConfig, config.resumed_config
    assert TrainConfig().name_swap > 0  # on by default, so an older run would switch it on halfway
    old_config = {k: v for k, v in vars(TrainConfig(seed=7)).items()
                  if k not in ("name_swap", "mode", "pickup_share", "encoder_weights")}
    args, given = config.parse_args(["--run-name", "old", "--resume"])
    r = resumed(args, old_config, given)
    assert r.name_swap == 0.0 and r.seed == 7 and r.resume
    assert r.mode == "end_to_end" and r.pickup_share == 0.0
    args, given = config.parse_args(["--run-name", "old", "--resume", "--name-swap", "0.3"])
    assert resumed(args, old_config, given).name_swap == 0.3
    newer = {**old_config, "name_swap": 0.5, "mode": "frozen", "pickup_share": 0.2}
    args, given = config.parse_args(["--run-name", "new", "--resume"])
    r = resumed(args, newer, given)
    assert r.name_swap == 0.5 and r.mode == "frozen" and r.pickup_share == 0.2
    # called from Python with nothing marked as given (the saved config holds resume=False)
    r = resumed(TrainConfig(run_name="new", resume=True), newer)
    assert r.name_swap == 0.5 and r.seed == 7 and r.resume
    # --task-swap (off by default) stays off for a run from before it, and a branch can turn it on
    assert resumed(TrainConfig(run_name="x", resume=True, task_swap=0.5), {**old_config, "task_swap": 0.0}).task_swap == 0.0
    args, given = config.parse_args(["--run-name", "branch", "--resume", "--task-swap", "0.5"])
    assert resumed(args, {k: v for k, v in old_config.items() if k != "task_swap"}, given).task_swap == 0.5
    args, given = config.parse_args(["--run-name", "branch", "--resume"])
    assert resumed(args, {k: v for k, v in old_config.items() if k != "task_swap"}, given).task_swap == 0.0
    # updates in a thread of their own (on by default since 2026-12-24) stay off for a run from before
    assert TrainConfig().background_update
    args, given = config.parse_args(["--run-name", "old", "--resume"])
    before = {k: v for k, v in old_config.items() if k != "background_update"}
    assert resumed(args, before, given).background_update is False
    assert resumed(args, {**before, "background_update": True}, given).background_update is True
    # the pickup stage's grounding term and landmark swaps (on by default since 2026-12-24) stay off too
    r = resumed(args, {k: v for k, v in old_config.items() if k not in ("pickup_settings", "landmark_swap")}, given)
    assert r.pickup_settings == "" and r.landmark_swap == 0.0


def test_renaming_wraps_only_training_envs_of_a_stage_with_pickups():
    """--name-swap wraps the pickup stage's envs in PickupNameSwap; the place/slice stage without a
    pickup share has no pickup tasks, so its envs, and the episodes they draw, are those of a run
    without renaming; with --pickup-share its envs draw that share of pickups (renamed too); and
    the evaluation envs are never renamed."""
    from kitchen_mj.envs import PickupNameSwap
    from kitchen_mj.language import descriptions

    pickup = collect.env_thunk("train", "pickup", 0, False, 0.8)
    place_slice = collect.env_thunk("train", "place_slice", 0, False, 0.8)
    plain = collect.env_thunk("train", "place_slice", 0, False, 0.0)
    tasks, share = collect.stage_tasks("place_slice", 0.25)
    mixed = collect.env_thunk("train", tasks, 0, False, 1.0, share)
    # the evaluation envs of a renaming run's pickup stage: never renamed
    cfg = config.TrainConfig(name_swap=1.0, max_steps=0)
    evals = [collect.make_eval_env(cfg, split, "pickup") for split in ("train", "unseen_desc")]
    try:
        assert isinstance(pickup, PickupNameSwap)
        assert not isinstance(place_slice, PickupNameSwap) and not isinstance(plain, PickupNameSwap)
        texts = [env.reset(seed=5)[0]["instruction"] for env in (place_slice, plain)]
        assert texts[0] == texts[1]
        for env, split in zip(evals, ("train", "unseen_desc")):
            assert not isinstance(env, PickupNameSwap)
            core = env.unwrapped.core
            for seed in range(5):  # each episode's description is one of its own task's, of that split
                text = env.reset(seed=seed)[0]["instruction"]
                assert text in [d.text for d in descriptions(split=split, task=core.task.name)], (split, text)
        assert isinstance(mixed, PickupNameSwap) and tasks is None and share == 0.25
        drawn = []
        for seed in range(400):
            mixed.reset(seed=seed)
            drawn.append(mixed.unwrapped.core.task)
        pickups = [t for t in drawn if t.kind == "pickup"]
        assert 0.18 < len(pickups) / len(drawn) < 0.32
        assert {t.tag for t in drawn} == {"pickup", "seen"}  # never an unseen task type
        assert len({t.name for t in drawn if t.kind != "pickup"}) == 15
    finally:
        for env in (pickup, place_slice, plain, mixed, *evals):
            env.close()


def test_landmark_swap_wraps_the_pickup_envs_and_reaches_their_episodes():
    """--landmark-swap alone (no renaming) wraps a pickup stage's training envs and swaps landmarks in
    their episodes' descriptions; the place/slice stage without pickups and the evaluation envs are
    left as they are; a checkpoint from before it resumes with it off."""
    from kitchen_mj.envs import PickupNameSwap
    from kitchen_mj.language import descriptions, has_landmark

    cfg = config.TrainConfig(name_swap=0.0, landmark_swap=1.0, max_steps=0, vector="sync", num_envs=1)
    envs = collect.make_envs(cfg, "pickup")
    place_slice = collect.env_thunk("train", "place_slice", 0, False, 0.0, None, 0.0, 1.0)
    evaluation = collect.make_eval_env(cfg, "train", "pickup")
    try:
        assert isinstance(envs.envs[0], PickupNameSwap) and envs.envs[0].landmark_p == 1.0
        assert not isinstance(place_slice, PickupNameSwap) and not isinstance(evaluation, PickupNameSwap)
        swapped = 0
        for seed in range(30):
            obs, _ = envs.reset(seed=seed)
            task = envs.envs[0].unwrapped.core.task.name
            own = {d.text for d in descriptions(split="train", task=task)}
            swapped += obs["instruction"][0] not in own
            assert not has_landmark(obs["instruction"][0])
        assert swapped >= 10
    finally:
        for env in (envs, place_slice, evaluation):
            env.close()
    old = {k: v for k, v in vars(config.TrainConfig(seed=7)).items() if k != "landmark_swap"}
    args, given = config.parse_args(["--run-name", "old", "--resume"])
    assert config.resumed_config(args, old, given).landmark_swap == 0.0


@pytest.mark.parametrize("bad, message", [
    (["--model", "transformer"],
     "--model must be one of ours, no_cross_modal, full, rnn, gated_attention, got 'transformer'"),
    (["--curriculum", "slice"], "--curriculum takes stages from pickup, place_slice, got 'slice'"),
    (["--resume"], "--resume needs --run-name"),
    (["--encoder", "resnet"], "--encoder must be one of nature, small or auto, got 'resnet'"),
    (["--mode", "frozen_e2e"], "--mode must be one of frozen, end_to_end, got 'frozen_e2e'"),
    (["--pickup-share", "1.5"], "--pickup-share must be a probability in [0, 1], got 1.5"),
    (["--encoder-weights", "/nonexistent/enc.pt"], "encoder weights /nonexistent/enc.pt: no such file"),
    (["--encoder", "nature"], "are for the 'small' conv stack with 512 features; the model has 'nature'"),
    (["--mode", "end_to_end", "--encoder-weights", "weights/encoder.pt"], "--encoder-weights is for --mode frozen"),
    (["--text-encoder", "lstm"], "--text-encoder must be one of gru, bigru, got 'lstm'"),
    (["--average-horizon", "3"], "--average-horizon must be 0 (no average) or at least 4 updates, got 3"),
    (["--name-swap", "1.5"], "--name-swap must be a probability in [0, 1], got 1.5"),
    (["--task-swap", "-0.1"], "--task-swap must be a probability in [0, 1], got -0.1"),
    (["--landmark-swap", "1.5"], "--landmark-swap must be a probability in [0, 1], got 1.5"),
    (["--mod", "rnn"], "unrecognized arguments: --mod rnn"),  # no abbreviations: not read as --model
    (["--pickup-settings", "learning_rate=0.1"],
     "--pickup-settings takes key=value pairs separated by commas, with keys from replay_ratio, batch_size, "
     "grounding_loss, landmark_swap, name_swap, task_swap, word_dropout; got 'learning_rate=0.1'"),
    (["--place-slice-settings", "batch_size=1.5"], "--place-slice-settings: batch_size takes a whole number, got '1.5'"),
    (["--place-slice-settings", "batch_size=0"],
     "--place-slice-settings 'batch_size=0': --batch-size must be an integer >= 1, got 0"),
    (["--pickup-settings", "grounding_loss=1,grounding_loss=2"], "--pickup-settings sets grounding_loss twice"),
    (["--place-slice-settings", "replay_ratio=fast"], "--place-slice-settings: replay_ratio takes a number, got 'fast'"),
    (["--place-slice-settings", "landmark_swap=2"],
     "--place-slice-settings 'landmark_swap=2': --landmark-swap must be a probability in [0, 1], got 2.0"),
    (["--model", "rnn", "--pickup-settings", "grounding_loss=1"],
     "--pickup-settings 'grounding_loss=1': --grounding-loss trains the cross-modal attention's object logits"),
])
def test_bad_arguments_exit_with_a_message(bad, message):
    """Each bad argument is refused with its own message (what was wrong and what is accepted),
    before anything is created: not a traceback, and not another argument's complaint."""
    proc = subprocess.run([sys.executable, str(SCRIPT), *bad, "--runs-dir", "/nonexistent"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert message in proc.stderr, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert not Path("/nonexistent").exists()


def test_physics_error_episode_is_written_for_replay_episode(tmp_path):
    """train.py's record of an episode cut short by a physics error, taken from a real vector
    env's batched info, is a line that scripts/replay_episode.py reads and replays; and
    collect.store_step keeps the replay from learning from the broken world that step returned."""
    import json

    import gymnasium as gym

    import kitchen_mj
    from agent.obs import ObsEncoder
    from agent.replay import ReplayBuffer
    from kitchen_mj import language
    from kitchen_mj.expert import Expert
    from kitchen_mj.world import OBJECT_IDS

    encoder = ObsEncoder()
    rb = ReplayBuffer(256, 1, max_objects=kitchen_mj.MAX_VISIBLE, max_tokens=language.MAX_TOKENS, n_step=3,
                      gamma=0.9, num_actions=kitchen_mj.NUM_ACTIONS)
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(kitchen_mj.ENV_ID, split="train", task="place apple in plate")],
                                    autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    try:
        obs, info = envs.reset(seed=3)
        core = envs.envs[0].unwrapped.core
        expert = Expert(core)
        expert.reset()
        assert not collect.physics_error(info, 0)
        assert not collect.record_physics_error(tmp_path / "none.jsonl", 0, info, 0)
        injected = False
        frames = [obs["rgb"][0].copy()]
        for _ in range(60):
            if obs["subgoals_done"][0] == 1 and not injected:  # the apple is held: break the room
                lettuce = core.sim.obj_body[OBJECT_IDS["lettuce"]]
                core.sim.data.qvel[core.sim.vadr[lettuce]] = np.nan
                injected = True
            obs_b = collect.with_mask(encoder(obs), info, True)
            actions = np.array([expert.act()])
            obs, reward, terminated, truncated, info = envs.step(actions)
            collect.store_step(rb, obs_b, actions, reward, terminated, truncated, info)
            frames.append(obs["rgb"][0].copy())
            if terminated[0] or truncated[0]:
                break
        assert injected and truncated[0] and not terminated[0]
        error = collect.physics_error(info, 0)
        assert error
        err_info = info
        # the autoreset step and one more, as train.py goes on
        for _ in range(2):
            obs_b = collect.with_mask(encoder(obs), info, True)
            obs, reward, terminated, truncated, info = envs.step(actions)
            collect.store_step(rb, obs_b, actions, reward, terminated, truncated, info)
    finally:
        envs.close()
    # Every sampled transition of the broken episode ends before the failed step: none starts
    # from the frame it acted on or bootstraps from the one it returned.
    n = len(frames) - 1  # steps of the episode; frames[n - 1] was acted on by the failed step
    sample = rb.sample(512, np.random.default_rng(0))
    starts = [next((k for k, f in enumerate(frames) if np.array_equal(f, x)), None) for x in sample["obs"]["rgb"]]
    nexts = [next((k for k, f in enumerate(frames) if np.array_equal(f, x)), None) for x in sample["next_obs"]["rgb"]]
    assert all(k is not None and k < n - 1 for k in starts)
    assert all(k is not None and k <= n - 1 for k in nexts)
    assert n - 1 in nexts and not any(np.array_equal(frames[n], x) for x in sample["next_obs"]["rgb"])

    path = tmp_path / "physics_errors.jsonl"
    assert collect.record_physics_error(path, 1234, err_info, 0)
    line = json.loads(path.read_text().splitlines()[0])
    assert line["env_steps"] == 1234 and line["error"] == error
    assert line["record"]["split"] == "train" and len(line["record"]["actions"]) >= 2
    # The replay re-runs the recorded actions without the hand-made NaN, so its error differs.
    res = subprocess.run([sys.executable, "scripts/replay_episode.py", str(path)], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert "place apple in plate" in res.stdout and res.stdout.count("DIFFERS") == 1, res.stdout + res.stderr
