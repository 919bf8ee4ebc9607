"""The frozen encoder (agent/perception.py): its pretraining on real frames and simulator labels
is reproducible from its seed, its file is checked against the model, and a learner that freezes
it never changes it while the rest trains."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from agent.checkpoint import CheckpointError
from agent.dqn import DoubleDQN
from agent.models import MODEL_NAMES, ModelConfig
from agent.perception import (PretrainConfig, collect_frames, load_encoder, pretrain, save_encoder,
                              state_digest)

TINY = PretrainConfig(frames=120, epochs=2, batch_size=32, threads=1)


@pytest.fixture(scope="module")
def tiny_encoder(tmp_path_factory):
    state, record = pretrain(TINY, log=lambda _: None)
    path = tmp_path_factory.mktemp("enc") / "encoder.pt"
    save_encoder(path, state, record)
    return path, state, record


def test_frames_and_labels_come_from_the_simulator():
    """Labels are the sim's own: a frame's visible ids are the ids in its segmentation, the held
    object shows in the held column, headings and pitches vary over a walk."""
    rgb, labels = collect_frames(150, seed=3, expert_share=1.0, expert_noise=0.0)
    assert rgb.shape == (150, 84, 84, 3) and rgb.dtype == np.uint8 and rgb.std() > 10
    assert labels["visible"].shape == (150, 29) and labels["visible"].any(axis=1).mean() > 0.5
    assert labels["rel"].shape == (150, 29, 2) and np.isfinite(labels["rel"]).all()
    assert (labels["held"] > 0).any(), "the expert picks something up within 150 steps"
    assert len(set(labels["cell"])) > 3 and len(set(labels["heading"])) > 1
    again, labels2 = collect_frames(150, seed=3, expert_share=1.0, expert_noise=0.0)
    assert np.array_equal(rgb, again) and all(np.array_equal(labels[k], labels2[k]) for k in labels)


def test_pretraining_is_reproducible_from_its_seed(tiny_encoder):
    _, state, record = tiny_encoder
    state2, record2 = pretrain(TINY, log=lambda _: None)
    assert state_digest(state) == state_digest(state2)
    assert all(torch.equal(state[k], state2[k]) for k in state)
    assert record["metrics"] == record2["metrics"]
    other, _ = pretrain(dataclasses.replace(TINY, seed=2), log=lambda _: None)
    assert state_digest(other) != state_digest(state)
    # and it learned something: its held-out heading accuracy is above chance (0.25)
    big = dataclasses.replace(TINY, frames=800, epochs=12)
    _, rec = pretrain(big, log=lambda _: None)
    assert rec["metrics"]["heading_acc"] > 0.4, rec["metrics"]


def test_reconstruction_pretraining_runs_without_labels():
    state, record = pretrain(dataclasses.replace(TINY, method="reconstruction"), log=lambda _: None)
    assert "thumb_mse" in record["metrics"] and "cell_acc" not in record["metrics"]
    assert set(state) == set(pretrain(TINY, log=lambda _: None)[0])


def test_encoder_files_that_do_not_fit_are_refused_naming_the_file(tiny_encoder, tmp_path):
    path, state, _ = tiny_encoder
    data = load_encoder(path, encoder="small", features=512)
    assert data["digest"] == state_digest(state)
    with pytest.raises(CheckpointError, match=rf"encoder weights {path} are for the 'small' conv stack with 512 "
                                              r"features; the model has 'nature' with 512"):
        load_encoder(path, encoder="nature", features=512)
    with pytest.raises(CheckpointError, match="the model has 'small' with 256"):
        load_encoder(path, encoder="small", features=256)
    missing = tmp_path / "none.pt"
    with pytest.raises(CheckpointError, match=rf"encoder weights {missing}: no such file"):
        load_encoder(missing)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match=rf"encoder weights {garbage} cannot be read"):
        load_encoder(garbage)
    foreign = tmp_path / "checkpoint.pt"
    torch.save({"learner": {}}, foreign)
    with pytest.raises(CheckpointError, match=rf"{foreign} is not an encoder file"):
        load_encoder(foreign)
    damaged = tmp_path / "damaged.pt"
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["fc.bias"] = payload["state_dict"]["fc.bias"] + 1
    torch.save(payload, damaged)
    with pytest.raises(CheckpointError, match="do not match their digest"):
        load_encoder(damaged)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_a_frozen_encoder_never_changes_while_the_rest_trains(name, tiny_encoder):
    """Updates on a batch of stored features (no frames) leave every weight the encoder's
    image_features read exactly as the file has them, in the online, target and averaged nets,
    and train the rest; the optimiser holds none of the frozen weights."""
    _, state, _ = tiny_encoder
    torch.manual_seed(0)
    cfg = ModelConfig(name, num_objects=29, vocab_size=60, encoder="small")
    learner = DoubleDQN(cfg, lr=1e-3, target_update_period=2, average_horizon=4, encoder_state=state)
    frozen = {id(p) for p in learner.online.perception_parameters()}
    assert frozen and not any(id(p) in frozen for g in learner.optimizer.param_groups for p in g["params"])
    before = {k: v.clone() for k, v in learner.online.state_dict().items()}
    g = torch.Generator().manual_seed(1)
    rgb = torch.randint(0, 256, (16, 84, 84, 3), dtype=torch.uint8, generator=g)
    features = learner.image_features(rgb).half()

    def obs(rows):
        tokens = torch.zeros(len(rows), 12, dtype=torch.long)
        tokens[:, :5] = torch.randint(2, 60, (len(rows), 5), generator=g)[0]
        objects = torch.zeros(len(rows), 29, dtype=torch.long)
        objects[:, :3] = torch.tensor([3, 9, 11])
        return {"features": features[rows], "tokens": tokens, "objects": objects,
                "subgoals_done": torch.randint(0, 2, (len(rows),), generator=g)}

    for step in range(6):
        rows = torch.randint(0, 15, (8,), generator=g)
        batch = {"obs": obs(rows), "next_obs": obs(rows + 1), "action": torch.randint(0, 8, (8,), generator=g),
                 "ret": torch.randn(8, generator=g), "discount": torch.full((8,), 0.9)}
        batch["next_obs"]["tokens"] = batch["obs"]["tokens"]
        learner.update(batch)
    perception = {n for n, p in learner.online.named_parameters() if id(p) in frozen}
    for net in (learner.online, learner.target, learner.averaged):
        after = net.state_dict()
        for key in perception:
            assert torch.equal(after[key], before[key]), key
            assert key.startswith("encoder.") and torch.equal(after[key], state[key[len("encoder."):]]), key
    changed = [k for k, v in learner.online.state_dict().items() if k not in perception and not torch.equal(v, before[k])]
    assert any(k.startswith(("f_nav", "head")) for k in changed), changed
    # and a learner that trains its CNN refuses a batch of features (it needs frames)
    with pytest.raises(ValueError, match="needs a learner with a frozen encoder"):
        DoubleDQN(cfg).loss(batch)
