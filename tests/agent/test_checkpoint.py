"""Checkpoints: bit-for-bit round trip (nets, Adam, RNGs), atomic writes with a .prev copy,
refusal of corrupt or mismatched files with a message naming the file; replay files."""

from __future__ import annotations

import dataclasses
import random

import numpy as np
import pytest
import torch

from agent.checkpoint import (FORMAT_VERSION, CheckpointError, CheckpointWriteError, atomic_write, capture_rng,
                              load_checkpoint, load_replay, restore_rng, save_checkpoint, save_replay)
from agent.dqn import DoubleDQN
from agent.models import ModelConfig
from agent.replay import ReplayBuffer
from test_dqn import _batch  # sibling test module (pytest puts tests/agent on sys.path)
from test_replay import VectorStream, _fill, _frame_id

N, V = 6, 40


def _learner(name: str = "ours") -> DoubleDQN:
    return DoubleDQN(ModelConfig(name=name, num_objects=N, vocab_size=V, encoder="small"), lr=1e-3)


def _payload(learner: DoubleDQN, rng: np.random.Generator) -> dict:
    return {
        "learner": learner.state_dict(),
        "counters": {"env_steps": 1234, "updates": learner.updates, "episodes": 7, "stage": 1, "stage_steps": 34},
        "epsilon": 0.25,
        "rng": capture_rng(rng),
        "config": {"model": learner.cfg.name, "seed": 3},
        "model_config": dataclasses.asdict(learner.cfg),
    }


def _expect(cfg: ModelConfig) -> dict:
    return {"name": cfg.name, "num_objects": cfg.num_objects, "vocab_size": cfg.vocab_size, "encoder": cfg.encoder}


def test_round_trip_restores_everything_bit_for_bit(tmp_path):
    torch.manual_seed(0)
    learner = _learner()
    batch = _batch(8, seed=2)
    for _ in range(3):
        learner.update(batch)
    rng = np.random.default_rng(5)
    rng.random(10)
    random.seed(11)
    torch.manual_seed(12)
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, _payload(learner, rng))
    # What the original run draws next, and its next update.
    want_draws = (random.random(), rng.random(), torch.rand(3))

    torch.manual_seed(99)
    other = _learner()
    other_rng = np.random.default_rng(0)
    data = load_checkpoint(path, expect=_expect(learner.cfg))
    assert data["format_version"] == FORMAT_VERSION
    assert data["counters"] == {"env_steps": 1234, "updates": 3, "episodes": 7, "stage": 1, "stage_steps": 34}
    assert data["epsilon"] == 0.25
    other.load_state_dict(data["learner"])
    restore_rng(data["rng"], other_rng)
    got_draws = (random.random(), other_rng.random(), torch.rand(3))
    assert got_draws[0] == want_draws[0] and got_draws[1] == want_draws[1]
    assert torch.equal(got_draws[2], want_draws[2])

    for net in ("online", "target"):
        a, b = getattr(learner, net).state_dict(), getattr(other, net).state_dict()
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    sa, sb = learner.optimizer.state_dict(), other.optimizer.state_dict()
    assert sa["param_groups"] == sb["param_groups"]
    for k in sa["state"]:
        for name, value in sa["state"][k].items():
            assert torch.equal(value, sb["state"][k][name]), (k, name)
    assert other.updates == learner.updates
    # Both continue identically.
    la, lb = learner.update(batch), other.update(batch)
    assert la == lb
    assert all(torch.equal(p, q) for p, q in zip(learner.online.parameters(), other.online.parameters()))


def test_atomic_write_keeps_prev_and_survives_a_failed_write(tmp_path):
    path = tmp_path / "ck.pt"
    atomic_write(path, lambda f: f.write(b"first"))
    atomic_write(path, lambda f: f.write(b"second"))
    assert path.read_bytes() == b"second"
    assert (tmp_path / "ck.pt.prev").read_bytes() == b"first"

    def boom(f):
        f.write(b"half")
        raise OSError("disk full")

    with pytest.raises(CheckpointWriteError, match=r"could not write .*ck\.pt: disk full; .*ck\.pt is left as it was"):
        atomic_write(path, boom)
    assert path.read_bytes() == b"second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck.pt", "ck.pt.prev"]


def test_atomic_write_from_several_writers_at_once_leaves_one_whole_file(tmp_path):
    # Two commands over one finished run (table3.py evaluating its averaged weights beside the
    # first) both save its checkpoint: each writer has its own temporary file.
    import threading

    path = tmp_path / "checkpoint.pt"
    payloads = [bytes([i]) * (1 << 20) for i in range(4)]
    errors = []

    def writer(data):
        try:
            for _ in range(10):
                atomic_write(path, lambda f: [f.write(data[k:k + 4096]) for k in range(0, len(data), 4096)])
        except Exception as err:  # noqa: BLE001 - what the test reports
            errors.append(err)

    threads = [threading.Thread(target=writer, args=(p,)) for p in payloads]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert path.read_bytes() in payloads and (tmp_path / "checkpoint.pt.prev").read_bytes() in payloads
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt", "checkpoint.pt.prev"]


@pytest.fixture
def good_checkpoint(tmp_path):
    learner = _learner()
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, _payload(learner, np.random.default_rng(0)))
    return path, learner.cfg


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty", "text", "one_byte", "not_a_dict", "no_keys"])
def test_corrupt_checkpoint_refused(good_checkpoint, damage):
    path, cfg = good_checkpoint
    data = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        path.write_bytes(b"\x00not a checkpoint\xff" * 100)
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "text":  # torch's unpickler: KeyError
        path.write_text("hello")
    elif damage == "one_byte":  # IndexError
        path.write_bytes(b"x")
    elif damage == "not_a_dict":
        torch.save([1, 2, 3], path)
    else:
        torch.save({"weights": torch.zeros(2)}, path)
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path, expect=_expect(cfg))
    assert str(path) in str(e.value)


@pytest.mark.parametrize("field,value", [("name", "rnn"), ("num_objects", N + 1), ("vocab_size", V + 5),
                                         ("encoder", "nature")])
def test_mismatched_checkpoint_refused(good_checkpoint, field, value):
    path, cfg = good_checkpoint
    expect = _expect(cfg) | {field: value}
    with pytest.raises(CheckpointError, match=field) as e:
        load_checkpoint(path, expect=expect)
    assert str(path) in str(e.value)


def test_other_format_version_refused(good_checkpoint):
    path, cfg = good_checkpoint
    data = torch.load(path, weights_only=True)
    data["format_version"] = FORMAT_VERSION + 1
    torch.save(data, path)
    with pytest.raises(CheckpointError, match="format version") as e:
        load_checkpoint(path)
    assert str(path) in str(e.value)


def test_replay_file_round_trip_cuts_streams(tmp_path):
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(200, 2, max_objects=4, max_tokens=6, n_step=3, gamma=0.9)
    stream = VectorStream(2, seed=1)
    pending = _fill(buf, stream, 40, rng)
    stream.length[:] = stream.max_length = 10_000  # both streams are mid-episode at the save
    pending = _fill(buf, stream, 40, rng)
    path = tmp_path / "replay.npz"
    save_replay(path, buf, pending, meta={"env_steps": 160})
    assert path.stat().st_size < 1.2 * buf.bytes_per_slot() * len(buf) + 100_000

    other = ReplayBuffer(200, 2, max_objects=4, max_tokens=6, n_step=3, gamma=0.9)
    with pytest.raises(CheckpointError, match="env_steps"):
        load_replay(path, other, expect_meta={"env_steps": 999})
    load_replay(path, other, expect_meta={"env_steps": 160})
    assert len(other) == len(buf) + 2  # + the pending obs of each env
    b = other.sample(256, rng)
    nxt = set(_frame_id(b["next_obs"]["rgb"]).tolist())
    assert nxt & set(pending["objects"][:, 0].tolist()), "the last transitions bootstrap from the pending obs"

    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(CheckpointError) as e:
        load_replay(path, other)
    assert str(path) in str(e.value)
