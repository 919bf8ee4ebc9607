"""The trainer as a library (agent/trainer.py): imported and run in this process for a few hundred
env steps in each mode, stopped, resumed from its checkpoint, with the real env, replay and
networks (tiny budgets)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from agent.config import TrainConfig, preset
from agent.trainer import Trainer

TINY = dict(num_envs=2, vector="sync", buffer_size=4000, learning_starts=60, batch_size=16, replay_ratio=0.25,
            max_steps=20, log_every=50, eval_episodes=1, eval_every=0, progress=False, torch_threads=1,
            save_every=0, average_horizon=8, target_update_period=10)


def _quiet(_text: str) -> None:
    pass


@pytest.mark.parametrize("mode", ["frozen", "end_to_end"])
def test_trainer_runs_a_few_hundred_steps_in_each_mode_and_resumes(tmp_path, mode):
    cfg = preset(mode, run_name=f"lib_{mode}", runs_dir=str(tmp_path), curriculum="pickup,place_slice",
                 pickup_steps=200, place_slice_steps=200, encoder="small", **TINY)
    trainer = Trainer(cfg, log=_quiet)
    assert trainer.learner.frozen is (mode == "frozen")
    # the replay holds what the mode stores: a frozen encoder's float16 features, or the frames
    assert trainer.rb.obs_key == ("features" if mode == "frozen" else "rgb")
    first = trainer.train(max_env_steps=260)  # past the stage switch, then a save: resumable
    trainer.close()
    assert not first["finished"] and not first["interrupted"]
    assert 260 <= first["env_steps"] < 400 and first["stage"] == 1 and first["updates"] > 0
    assert first["samples"] == first["updates"] * 16
    saved = torch.load(tmp_path / f"lib_{mode}" / "checkpoint.pt", weights_only=True)
    assert saved["counters"]["env_steps"] == first["env_steps"] and saved["config"]["mode"] == mode
    if mode == "frozen":
        stored = trainer.rb.features[: trainer.rb.count[0]]
        assert stored.dtype == np.float16 and np.abs(stored.astype(np.float32)).sum() > 0
        encoder = {k: v for k, v in saved["learner"]["online"].items() if k.startswith("encoder.")}
    # a new Trainer resumes the run from its checkpoint (and replay) and finishes it
    again = Trainer(dataclasses.replace(cfg, resume=True), log=_quiet)
    assert again.counters["env_steps"] == first["env_steps"] and len(again.rb) > 0
    assert again.learner.updates == first["updates"]
    last = again.train()
    again.close()
    assert last["finished"] and last["env_steps"] >= 400 and last["updates"] > first["updates"]
    assert {"place_slice/unseen_desc", "place_slice/obj_obj"} <= set(last["eval"])
    done = torch.load(tmp_path / f"lib_{mode}" / "checkpoint.pt", weights_only=True)
    assert done["counters"]["stage"] == 1 and done["counters"]["stage_evaluated"]
    if mode == "frozen":  # the encoder's weights went through both parts unchanged
        for k, v in encoder.items():
            assert torch.equal(done["learner"]["online"][k], v), k
    # the networks at the end of the pickup stage are kept for evaluate.py (forgetting is measured against them)
    from agent.policy import GreedyPolicy

    stage_end = tmp_path / f"lib_{mode}" / "checkpoint_pickup.pt"
    kept = torch.load(stage_end, weights_only=True)
    assert kept["counters"]["stage"] == 0 and kept["counters"]["env_steps"] >= 200 and "optimizer" not in kept["learner"]
    policy = GreedyPolicy.from_checkpoint(stage_end, weights="averaged")
    assert policy.config.name == "ours"
    if mode == "frozen":  # a new run branches from that stage's end: a fresh optimizer, its own next-stage settings
        import shutil

        (tmp_path / "branch").mkdir()
        shutil.copy(stage_end, tmp_path / "branch" / "checkpoint.pt")
        lines = []
        branch = Trainer(dataclasses.replace(cfg, run_name="branch", resume=True, task_swap=1.0),
                         given={"run_name", "task_swap"}, log=lines.append)
        assert any(line.startswith("optimizer: fresh") for line in lines), lines
        assert branch.cfg.task_swap == 1.0 and branch.cfg.run_name == "branch"
        assert branch.counters["env_steps"] == kept["counters"]["env_steps"] and branch.learner.updates > 0
        out = branch.train()
        branch.close()
        assert out["finished"] and out["stage"] == 1 and out["updates"] > kept["learner"]["updates"]
        assert (tmp_path / "branch" / "checkpoint.pt").exists() and (tmp_path / f"lib_{mode}" / "checkpoint.pt").exists()
    # a finished run resumed trains no further
    idle = Trainer(dataclasses.replace(cfg, resume=True), log=_quiet)
    assert idle.train()["env_steps"] == last["env_steps"]
    idle.close()
    # every checkpoint says which version of the env's rewards it was trained on; one of the old
    # rewards (no key: each subgoal paid once) is not resumed, and the message says why
    from agent.checkpoint import save_checkpoint
    from kitchen_mj import ENV_VERSION

    assert done["env_version"] == kept["env_version"] == ENV_VERSION == 2
    ckpt = tmp_path / f"lib_{mode}" / "checkpoint.pt"
    save_checkpoint(ckpt, {k: v for k, v in done.items() if k not in ("env_version", "format_version")})
    with pytest.raises(SystemExit, match=r"trained on version 1 of the env.s rewards, this code has version 2"):
        Trainer(dataclasses.replace(cfg, resume=True), log=_quiet)


def test_the_default_config_is_the_frozen_mode_and_finishes_its_budget_in_two_hours_here():
    """What scripts/train.py runs with no arguments (its budgets are measured in docs/; here only
    that they are the frozen mode's and that its encoder ships)."""
    from agent.config import DEFAULT_ENCODER_WEIGHTS
    from agent.perception import load_encoder

    cfg = TrainConfig()
    assert cfg.mode == "frozen" and cfg.curriculum == "pickup,place_slice" and 0 < cfg.pickup_share < 1
    # updates in a thread of their own in the frozen mode; end to end keeps the loop it was tuned with
    assert cfg.background_update and not preset("end_to_end").background_update
    data = load_encoder(DEFAULT_ENCODER_WEIGHTS, encoder="small", features=512)
    assert data["record"]["config"]["method"] in ("labels", "reconstruction")


def test_background_updates_give_the_same_run_whatever_the_speed_of_their_thread(tmp_path):
    """--background-update: each update runs in a thread of its own while the learner acts on the
    weights as of the update before; a slowed thread changes nothing of what the run learns."""
    import time

    def run(name: str, delay: float) -> tuple[Trainer, dict]:
        cfg = preset("frozen", run_name=name, runs_dir=str(tmp_path), curriculum="pickup", pickup_steps=300,
                     encoder="small", background_update=True, **TINY)
        trainer = Trainer(cfg, log=_quiet)
        update = trainer.learner.update

        def slowed(batch):
            time.sleep(delay)
            return update(batch)

        trainer.learner.update = slowed
        summary = trainer.train()
        trainer.close()
        return trainer, summary

    fast, a = run("fast", 0.0)
    slow, b = run("slow", 0.02)
    assert a["finished"] and b["finished"] and a["updates"] == b["updates"] > 20
    assert a["samples"] == a["updates"] * 16
    for (name, x), y in zip(fast.learner.online.state_dict().items(), slow.learner.online.state_dict().values()):
        assert torch.equal(x, y), name
    n = fast.rb.count[0]
    assert np.array_equal(fast.rb.action[:n], slow.rb.action[:n])
    # the last update was joined before the final save: the actor's copy is the online net
    for x, y in zip(fast.learner.actor.parameters(), fast.learner.online.parameters()):
        assert torch.equal(x, y)
    saved = torch.load(tmp_path / "fast" / "checkpoint.pt", weights_only=True)
    assert saved["learner"]["updates"] == a["updates"] and saved["config"]["background_update"] is True


def test_a_run_with_the_grounding_loss_labels_each_instruction_with_its_tasks_subgoal_objects(tmp_path):
    """--grounding-loss: the replay keeps, per instruction, the object ids of its episode's subgoals
    (both objects of a place or slice, in order), the updates log the supervised term, and a
    resumed run keeps the setting."""
    import csv
    import re

    from kitchen_mj import language, world

    cfg = preset("frozen", run_name="grounded", runs_dir=str(tmp_path), curriculum="pickup,place_slice",
                 pickup_steps=150, place_slice_steps=250, encoder="small", grounding_loss=1.0,
                 **{**TINY, "max_steps": 10})
    trainer = Trainer(cfg, log=_quiet)
    summary = trainer.train()
    trainer.close()
    assert summary["finished"] and summary["updates"] > 10
    rb, names = trainer.rb, {v: k for k, v in world.OBJECT_IDS.items()}
    assert rb.token_labels.shape == (len(rb.token_table), 2)
    kinds = set()
    for row, labels in zip(rb.token_table, rb.token_labels):
        text = " ".join(language.default_vocabulary().words[i] for i in row if i)
        assert labels[0] > 0, text  # every training instruction has its first subgoal's object
        for obj in (names[int(i)] for i in labels if i):  # each labelled object is named in the instruction
            assert re.search(rf"\b(?:{language.TASK_OBJECT_NAMES[obj][0]})\b", text, re.IGNORECASE), (obj, text)
        kinds.add(int(labels[1] > 0))
    assert kinds == {0, 1}  # pickups (one subgoal) and place/slice tasks (two)
    with open(tmp_path / "grounded" / "metrics.csv") as f:
        values = [float(r["value"]) for r in csv.DictReader(f) if r["tag"] == "losses/grounding_loss"]
    assert values and all(np.isfinite(values)) and max(values) > 0
    again = Trainer(dataclasses.replace(TrainConfig(), run_name="grounded", runs_dir=str(tmp_path), resume=True),
                    given={"run_name", "runs_dir", "resume"}, log=_quiet)
    assert again.cfg.grounding_loss == 1.0 and again.learner.grounding_weight == 1.0
    again.close()


def test_a_stage_trains_with_its_own_settings_and_the_next_with_the_runs(tmp_path):
    """--pickup-settings: the pickup stage updates with the grounding term at its own replay ratio,
    the place/slice stage after it without the term at the run's replay ratio and with the batch
    size its --place-slice-settings gives; a resumed run keeps both."""
    import csv

    cfg = preset("frozen", run_name="staged", runs_dir=str(tmp_path), curriculum="pickup,place_slice",
                 pickup_steps=150, place_slice_steps=250, encoder="small", grounding_loss=0.0,
                 pickup_settings="grounding_loss=1.0, replay_ratio=1.0", place_slice_settings="batch_size=24",
                 **{**TINY, "max_steps": 10, "replay_ratio": 0.125})
    trainer = Trainer(cfg, log=_quiet)
    pickup = trainer.train(max_env_steps=150)  # the pickup stage, to its end
    # a step of the 2 envs counts 1 or 2 env steps (an autoreset row is not one), so the stage may end at 151
    assert pickup["stage"] == 0 and 150 <= pickup["env_steps"] <= 151 and trainer.learner.grounding_weight == 1.0
    # one update per env step once the replay holds 60 transitions (its autoreset rows fill it a
    # little sooner than env steps count): about (150 - 60) * 1.0, against 11 at the run's 0.125
    assert 85 <= pickup["updates"] <= 100, pickup
    assert pickup["samples"] == pickup["updates"] * 16  # the run's batch size
    trainer.close()
    again = Trainer(dataclasses.replace(TrainConfig(), run_name="staged", runs_dir=str(tmp_path), resume=True),
                    given={"run_name", "runs_dir", "resume"}, log=_quiet)
    assert again.cfg.pickup_settings == cfg.pickup_settings and again.cfg.replay_ratio == 0.125
    last = again.train()
    again.close()
    assert last["finished"] and again.learner.grounding_weight == 0.0
    assert abs((last["updates"] - pickup["updates"]) - 250 * 0.125) <= 2, (pickup, last)  # the run's ratio
    assert last["samples"] - pickup["samples"] == (last["updates"] - pickup["updates"]) * 24  # the stage's batch
    with open(tmp_path / "staged" / "metrics.csv") as f:
        steps = [int(r["step"]) for r in csv.DictReader(f) if r["tag"] == "losses/grounding_loss"]
    assert steps and max(steps) <= pickup["env_steps"]  # the term only in the pickup stage


def test_the_grounding_loss_is_refused_for_a_model_without_cross_modal_attention(tmp_path):
    cfg = preset("frozen", run_name="bad", runs_dir=str(tmp_path), model="rnn", grounding_loss=1.0, **TINY)
    with pytest.raises(SystemExit, match="--grounding-loss trains the cross-modal attention.*model rnn has not"):
        Trainer(cfg, log=_quiet)
    with pytest.raises(SystemExit, match="--grounding-loss must be a weight >= 0"):
        Trainer(dataclasses.replace(cfg, model="ours", grounding_loss=-0.5), log=_quiet)
