"""DoubleDQN: the update lowers the TD loss, the target is online-argmax over valid actions
evaluated by the target net, epsilon-greedy acts over valid actions only."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn
from torch.nn import functional as F

from agent.dqn import DoubleDQN, linear_schedule
from agent.models import MODEL_NAMES, ModelConfig, ModelOutput, interaction_mask

N, K, L, V = 6, 5, 10, 40
NUM_ACTIONS = 8 + 7 * N


def _obs(b: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
    tokens = torch.randint(2, V, (b, L), generator=gen)
    tokens[:, 7:] = 0
    objects = torch.randint(0, N + 1, (b, K), generator=gen)
    objects[:, 0] = torch.randint(1, N + 1, (b,), generator=gen)  # at least one object in view
    return {
        "rgb": torch.randint(0, 256, (b, 84, 84, 3), dtype=torch.uint8, generator=gen),
        "tokens": tokens,
        "objects": objects,
        "subgoals_done": torch.randint(0, 2, (b,), generator=gen),
    }


def _batch(b: int = 32, seed: int = 0) -> dict:
    gen = torch.Generator().manual_seed(seed)
    obs, nxt = _obs(b, gen), _obs(b, gen)
    mask = interaction_mask(obs["objects"], N)
    action = torch.stack([torch.multinomial(m.float(), 1, generator=gen)[0] for m in mask])
    return {
        "obs": obs, "next_obs": nxt, "action": action,
        "ret": torch.randn(b, generator=gen),
        "discount": torch.where(torch.rand(b, generator=gen) < 0.2, 0.0, 0.99),
    }


def _learner(**kw) -> DoubleDQN:
    torch.manual_seed(0)
    cfg = ModelConfig(name=kw.pop("name", "ours"), num_objects=N, vocab_size=V, encoder="small")
    return DoubleDQN(cfg, **kw)


def test_update_lowers_td_loss_on_fixed_batch():
    learner = _learner(lr=1e-3, target_update_period=10_000)
    batch = _batch()
    with torch.no_grad():
        before = float(learner.loss(batch)[0])
    stats = [learner.update(batch) for _ in range(40)]
    with torch.no_grad():
        after = float(learner.loss(batch)[0])
    assert after < 0.5 * before, (before, after)
    assert stats[-1]["td_loss"] < stats[0]["td_loss"]
    assert set(stats[0]) == {"td_loss", "q_mean", "grad_norm"}
    assert all(np.isfinite(list(s.values())).all() for s in stats)
    assert learner.updates == 40


@pytest.mark.parametrize("max_grad_norm", [1e-3, 1e6, 0.0])  # clipped, not reached, off
def test_update_clips_by_global_norm_then_takes_the_adam_step(max_grad_norm):
    """DoubleDQN.update (fused Adam dividing by the clip factor as it reads the gradients) moves
    every parameter as clip_grad_norm_ followed by a plain Adam step does, and reports the norm
    before clipping."""
    learner = _learner(lr=1e-3, max_grad_norm=max_grad_norm)
    assert learner.optimizer.defaults.get("fused")  # the path under test
    ref = _learner(lr=1e-3, max_grad_norm=max_grad_norm)
    ref.optimizer = torch.optim.Adam(ref.online.parameters(), lr=1e-3, eps=1.5e-4, foreach=False)
    batch = _batch(seed=3)
    for step in range(3):
        stats = learner.update(batch)
        loss, _ = ref.loss(batch)
        ref.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        params = list(ref.online.parameters())
        norm = torch.nn.utils.clip_grad_norm_(params, max_grad_norm if max_grad_norm > 0 else float("inf"))
        ref.optimizer.step()
        assert stats["grad_norm"] == pytest.approx(float(norm), rel=1e-4)
        if max_grad_norm == 1e-3:
            assert float(norm) > 100 * max_grad_norm  # the clip acts
        for (name, p), q in zip(learner.online.named_parameters(), params):
            torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6, msg=f"step {step}: {name}")
    assert not hasattr(learner.optimizer, "grad_scale")  # not left behind for other steps


class _PreferInvalid(nn.Module):
    """The real network, with a huge Q on one interaction whose object is NOT in view."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, rgb, tokens, objects, subgoals_done, **kwargs):
        out = self.net(rgb, tokens, objects, subgoals_done, **kwargs)
        invalid = ~interaction_mask(objects, N)
        first_invalid = invalid.float().argmax(dim=1)
        q = out.q.clone()
        q[torch.arange(len(q)), first_invalid] = 1e9
        return ModelOutput(q, out.text_attention, out.object_attention)


def test_target_is_online_argmax_over_valid_actions_evaluated_by_target():
    learner = _learner()
    with torch.no_grad():  # make the target net differ from the online net
        for p in learner.target.parameters():
            p.add_(0.05 * torch.randn_like(p))
    batch = _batch(seed=1)
    nxt = batch["next_obs"]
    args = (nxt["rgb"], nxt["tokens"], nxt["objects"], nxt["subgoals_done"])
    mask = interaction_mask(nxt["objects"], N)
    assert (~mask).any(dim=1).all(), "every row needs an invalid action for this test"
    with torch.no_grad():
        q_online = learner.online(*args).q.masked_fill(~mask, -torch.inf)
        q_target = learner.target(*args).q
    a_star = q_online.argmax(dim=1)
    want = batch["ret"] + batch["discount"] * q_target.gather(1, a_star[:, None]).squeeze(1)
    learner.online = _PreferInvalid(learner.online)
    got = learner.td_target(nxt, batch["ret"], batch["discount"])
    torch.testing.assert_close(got, want)
    # Not the target net's own argmax (plain DQN), and not the max over all actions.
    plain = batch["ret"] + batch["discount"] * q_target.masked_fill(~mask, -torch.inf).max(dim=1).values
    assert not torch.allclose(got, plain)
    assert torch.all(mask.gather(1, learner.greedy(nxt)[:, None]))


def test_act_epsilon_greedy_over_valid_actions():
    learner = _learner()
    obs = _obs(8, torch.Generator().manual_seed(3))
    mask = interaction_mask(obs["objects"], N).numpy()
    rng = np.random.default_rng(0)
    rand = np.stack([learner.act(obs, 1.0, rng) for _ in range(200)])
    assert all(mask[i, rand[:, i]].all() for i in range(8)), "random action outside the valid set"
    assert (rand < 8).any() and (rand >= 8).any()
    greedy = learner.act(obs, 0.0, rng)
    np.testing.assert_array_equal(greedy, learner.greedy(obs).numpy())
    assert mask[np.arange(8), greedy].all()


def test_act_explore_mask_narrows_random_actions():
    learner = _learner()
    obs = _obs(4, torch.Generator().manual_seed(5))
    narrow = np.zeros((4, NUM_ACTIONS), bool)
    narrow[:3, [0, 4]] = True  # row 3 allows nothing: falls back to the objects mask
    rng = np.random.default_rng(1)
    rand = np.stack([learner.act(obs, 1.0, rng, explore_mask=narrow) for _ in range(100)])
    assert set(np.unique(rand[:, :3])) == {0, 4}
    mask = interaction_mask(obs["objects"], N).numpy()
    assert mask[3, rand[:, 3]].all() and len(np.unique(rand[:, 3])) > 2


def test_linear_schedule():
    assert linear_schedule(1.0, 0.1, 100, 0) == 1.0
    assert linear_schedule(1.0, 0.1, 100, 50) == pytest.approx(0.55)
    assert linear_schedule(1.0, 0.1, 100, 500) == pytest.approx(0.1)
    assert linear_schedule(1.0, 0.1, 0, 0) == 0.1


def test_hard_and_polyak_target_updates():
    batch = _batch(8)
    hard = _learner(target_update_period=3, lr=1e-3)
    first = [p.clone() for p in hard.target.parameters()]
    hard.update(batch)
    hard.update(batch)
    assert all(torch.equal(a, b) for a, b in zip(first, hard.target.parameters()))
    hard.update(batch)
    assert all(torch.equal(a, b) for a, b in zip(hard.online.parameters(), hard.target.parameters()))

    soft = _learner(tau=0.5, lr=1e-3)
    old_target = [p.clone() for p in soft.target.parameters()]
    soft.update(batch)
    for t, o, t0 in zip(soft.target.parameters(), soft.online.parameters(), old_target):
        torch.testing.assert_close(t, 0.5 * t0 + 0.5 * o)


def test_fused_adam_and_channels_last():
    learner = _learner()
    assert learner.optimizer.defaults.get("fused") is True  # torch 2.13 CPU has the fused kernel
    conv = [m for m in learner.online.modules() if isinstance(m, nn.Conv2d)]
    assert conv and all(m.weight.is_contiguous(memory_format=torch.channels_last) for m in conv)


def test_amp_bf16_encoder_trains_and_keeps_checkpoint_keys():
    plain = _learner()
    amp = _learner(amp_bf16=True, lr=1e-3, target_update_period=10_000)
    assert plain.online.state_dict().keys() == amp.online.state_dict().keys()
    batch = _batch(16, seed=4)
    with torch.no_grad():
        before = float(amp.loss(batch)[0])
    for _ in range(20):
        amp.update(batch)
    with torch.no_grad():
        after = float(amp.loss(batch)[0])
        e_obs = amp.online.encoder(batch["obs"]["rgb"])
    assert after < before and e_obs.dtype == torch.float32


def test_env_action_mask_narrows_greedy_acting_and_the_target():
    """With the env's action_mask in the observation, a failed (no-op) interaction can never be
    the greedy choice, neither when acting nor in the Double-DQN target."""
    learner = _learner()
    batch = _batch(seed=4)
    nxt = dict(batch["next_obs"])
    env_mask = torch.zeros(32, NUM_ACTIONS, dtype=torch.bool)
    env_mask[:, 4] = True  # only "turn left" can succeed
    learner.online = _PreferInvalid(learner.online)
    assert not (learner.greedy(nxt) == 4).all()
    nxt["action_mask"] = env_mask
    assert (learner.greedy(nxt) == 4).all()
    args = (nxt["rgb"], nxt["tokens"], nxt["objects"], nxt["subgoals_done"])
    with torch.no_grad():
        want = batch["ret"] + batch["discount"] * learner.target(*args).q[:, 4]
    torch.testing.assert_close(learner.td_target(nxt, batch["ret"], batch["discount"]), want)
    rng = np.random.default_rng(0)
    rand = np.stack([learner.act(nxt, 1.0, rng) for _ in range(20)])
    assert (rand == 4).all()


def _reference_loss(learner: DoubleDQN, batch: dict) -> torch.Tensor:
    """The Double-DQN loss written out, every forward pass encoding its own instruction."""
    inputs = lambda o: (o["rgb"], o["tokens"], o["objects"], o["subgoals_done"])  # noqa: E731
    with torch.no_grad():
        valid = interaction_mask(batch["next_obs"]["objects"], N)
        q_next_online = learner.online(*inputs(batch["next_obs"])).q.masked_fill(~valid, -torch.inf)
        a_star = q_next_online.argmax(dim=1)
        q_next = learner.target(*inputs(batch["next_obs"])).q.gather(1, a_star[:, None]).squeeze(1)
        y = batch["ret"] + batch["discount"] * q_next
    q = learner.online(*inputs(batch["obs"])).q.gather(1, batch["action"][:, None]).squeeze(1)
    return torch.nn.functional.smooth_l1_loss(q, y)


@pytest.mark.parametrize("tau", [1.0, 0.5])
def test_target_tables_kept_between_copies_are_those_of_the_current_target(tau):
    """The target net's instruction tables are kept from one update to the next (TargetTables)
    only while its weights stay the same: before every update, across hard copies every 3 updates
    (or Polyak steps every update) and a reload, the loss is the one written out pass by pass."""
    learner = _learner(target_update_period=3, tau=tau, lr=3e-3)
    batches = [_batch(seed=20 + k) for k in range(4)]
    for b in batches:  # s and s' share their instructions, as replay batches do
        b["next_obs"]["tokens"] = b["obs"]["tokens"].clone()
    for step in range(8):
        batch = batches[step % 4]  # instructions seen before: their tables are in the cache
        loss, _ = learner.loss(batch)
        torch.testing.assert_close(loss, _reference_loss(learner, batch), msg=f"update {step}")
        learner.update(batch)
    assert learner.target_tables.slot or tau < 1.0  # kept since the last copy
    other = _learner(target_update_period=3, tau=tau)
    other.load_state_dict(learner.state_dict())
    other.loss(batches[0])
    other.load_state_dict(_learner().state_dict())  # new weights: the kept tables go
    torch.testing.assert_close(other.loss(batches[0])[0], _reference_loss(other, batches[0]))


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_loss_with_the_shared_instruction_encoding_equals_separate_encodings(name):
    """s and s' of a transition share their instruction, so the update encodes it once; the
    loss and its gradients must be those of encoding it for each forward pass. A batch whose
    s' instructions differ (not possible from the replay, but accepted) is encoded apart."""
    learner = _learner(name=name, target_update_period=10_000)
    with torch.no_grad():  # a target net that differs from the online one
        for p in learner.target.parameters():
            p.add_(0.05 * torch.randn_like(p))
    same = _batch(seed=5)
    same["next_obs"]["tokens"] = same["obs"]["tokens"].clone()
    differ = _batch(seed=6)
    assert not torch.equal(differ["obs"]["tokens"], differ["next_obs"]["tokens"])
    params = list(learner.online.parameters())
    for batch in (same, differ):
        loss, _ = learner.loss(batch)
        want = _reference_loss(learner, batch)
        torch.testing.assert_close(loss, want)
        got_g = torch.autograd.grad(loss, params, allow_unused=True)
        want_g = torch.autograd.grad(want, params, allow_unused=True)
        for g, w in zip(got_g, want_g):
            assert (g is None) == (w is None)
            if g is not None:
                torch.testing.assert_close(g, w)


def test_amp_bf16_setting_resolves_on_off_auto_and_refuses_others():
    from agent.dqn import cpu_has_amx_bf16, resolve_amp_bf16

    assert resolve_amp_bf16("on") is True and resolve_amp_bf16("off") is False
    assert resolve_amp_bf16(True) is True and resolve_amp_bf16(False) is False  # older configs
    assert resolve_amp_bf16("auto", "cpu") is cpu_has_amx_bf16()
    with pytest.raises(ValueError, match="auto, on or off"):
        resolve_amp_bf16("maybe")


def test_amp_target_encoder_weights_are_cast_once_per_target_copy():
    learner = _learner(amp_bf16=True, target_update_period=2, lr=1e-3)
    batch = _batch(8, seed=7)
    learner.update(batch)  # update 1: no copy
    cached = learner.target_lowp()
    assert cached is learner.target_lowp() and all(w.dtype == torch.bfloat16 for w in cached)
    learner.update(batch)  # update 2: hard copy, so the cast weights are stale
    fresh = learner.target_lowp()
    assert fresh is not cached
    for got, want in zip(fresh, learner.target.encoder.lowp_weights()):
        assert torch.equal(got, want)
    assert not all(torch.equal(a, b) for a, b in zip(fresh, cached))
    learner.load_state_dict(_learner(amp_bf16=True).state_dict())
    assert learner.target_lowp() is not fresh
    assert _learner().target_lowp() is None  # float32 learner


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_amp_loss_is_close_to_the_float32_loss(name):
    learner = _learner(name=name, amp_bf16=True)
    with torch.no_grad():
        for p in learner.target.parameters():
            p.add_(0.05 * torch.randn_like(p))
    batch = _batch(seed=8)
    batch["next_obs"]["tokens"] = batch["obs"]["tokens"].clone()
    loss, _ = learner.loss(batch)
    want = _reference_loss(learner, batch)
    torch.testing.assert_close(loss, want, rtol=0.05, atol=1e-3)


def test_averaged_weights_move_towards_the_online_net_every_few_updates_and_never_train_it():
    """With average_horizon H, every AVERAGE_EVERY = k updates the averaged weights move k/H of
    the way to the online weights (checked against the formula after every update); the online
    net trains exactly as without an average; greedy(averaged=True) is the averaged net's argmax."""
    horizon, k = 16, DoubleDQN.AVERAGE_EVERY
    learner = _learner(lr=1e-3, average_horizon=horizon)
    plain = _learner(lr=1e-3)
    expected = [p.detach().clone() for p in learner.online.parameters()]
    batch = _batch(seed=4)
    for step in range(1, 3 * k + 2):
        learner.update(batch)
        plain.update(batch)
        if step % k == 0:
            expected = [e + (k / horizon) * (p.detach() - e) for e, p in zip(expected, learner.online.parameters())]
        for e, a in zip(expected, learner.averaged.parameters()):
            torch.testing.assert_close(a, e, rtol=1e-5, atol=1e-7)
    for a, b in zip(learner.online.parameters(), plain.online.parameters()):
        assert torch.equal(a, b)  # the average is never read by the update
    moved = [not torch.equal(a, o) for a, o in zip(learner.averaged.parameters(), learner.online.parameters())]
    assert all(moved) and not any(p.requires_grad for p in learner.averaged.parameters())

    obs = _batch(64, seed=5)["obs"]
    with torch.no_grad():
        own = learner._argmax_valid(learner.averaged(obs["rgb"], obs["tokens"], obs["objects"],
                                                     obs["subgoals_done"]).q, obs)
    assert torch.equal(learner.greedy(obs, averaged=True), own)
    assert not torch.equal(learner.greedy(obs, averaged=True), learner.greedy(obs))  # it is another net
    with pytest.raises(ValueError, match="keeps no averaged weights"):
        plain.greedy(obs, averaged=True)


def test_averaged_weights_are_saved_and_restored_or_started_from_the_online_net():
    learner = _learner(lr=1e-3, average_horizon=8)
    for _ in range(8):
        learner.update(_batch(seed=6))
    state = learner.state_dict()
    assert set(state) == {"online", "target", "optimizer", "updates", "averaged"}
    restored = _learner(lr=1e-3, average_horizon=8)
    restored.load_state_dict(state)
    for a, b in zip(restored.averaged.state_dict().values(), learner.averaged.state_dict().values()):
        assert torch.equal(a, b)
    # A state saved without an average (an older run) starts the average from its online weights.
    older = {k: v for k, v in state.items() if k != "averaged"}
    started = _learner(lr=1e-3, average_horizon=8)
    started.load_state_dict(older)
    for a, b in zip(started.averaged.state_dict().values(), learner.online.state_dict().values()):
        assert torch.equal(a, b)
    assert "averaged" not in _learner().state_dict()


@pytest.mark.parametrize("bad", [-1, 2, 2.5, True, "100"])
def test_bad_average_horizon_refused(bad):
    with pytest.raises(ValueError, match=r"average_horizon must be 0 \(no average\) or an integer number of updates >= 4"):
        _learner(average_horizon=bad)


def test_acting_reads_the_actor_copy_until_it_is_refreshed():
    """keep_actor(): act() reads a copy of the online weights that updates do not touch (so an
    update may run in another thread), until refresh_actor()."""
    learner = _learner(lr=1e-2, target_update_period=10_000)
    obs = _obs(64, torch.Generator().manual_seed(5))
    rng = np.random.default_rng(0)
    learner.keep_actor()
    before = learner.act(obs, 0.0, rng)
    np.testing.assert_array_equal(before, learner.greedy(obs).numpy())
    for seed in range(20):
        learner.update(_batch(seed=seed))
    assert not np.array_equal(learner.greedy(obs).numpy(), before), "the updates did not change the greedy actions"
    np.testing.assert_array_equal(learner.act(obs, 0.0, rng), before)  # the copy as it was
    learner.refresh_actor()
    np.testing.assert_array_equal(learner.act(obs, 0.0, rng), learner.greedy(obs).numpy())
    for a, b in zip(learner.actor.parameters(), learner.online.parameters()):
        assert torch.equal(a, b) and a.data_ptr() != b.data_ptr()


def _labelled(batch: dict, seed: int = 0) -> dict:
    """``batch`` with subgoal labels: the same object ids for every sample of an instruction."""
    gen = torch.Generator().manual_seed(seed)
    tokens = batch["obs"]["tokens"]
    rows, index = torch.unique(tokens, dim=0, return_inverse=True)
    per_row = torch.randint(1, N + 1, (len(rows), 2), generator=gen)
    per_row[::2, 1] = 0  # half of them one subgoal only (a pickup)
    obs = {**batch["obs"], "subgoal_objects": per_row[index]}
    return {**batch, "obs": obs}


def test_grounding_loss_is_the_cross_entropy_of_each_instructions_object_logits():
    batch = _labelled(_batch(32, seed=3))
    plain, grounded = _learner(), _learner(grounding_weight=0.5)
    parts: dict = {}
    loss, _ = grounded.loss(batch, parts)
    td, _ = plain.loss(batch)  # the same weights (seeded): the TD term is the plain loss
    assert parts["td_loss"] == pytest.approx(float(td.detach()), rel=1e-6)
    # by hand, one instruction at a time, from a plain forward pass of its text subgoals
    net, want, count = grounded.online, 0.0, 0
    tokens, labels = batch["obs"]["tokens"], batch["obs"]["subgoal_objects"]
    rows, first = np.unique(tokens.numpy(), axis=0, return_index=True)
    for i in first:
        text = net.text(tokens[i: i + 1])
        for s in range(2):
            if labels[i, s] == 0:
                continue
            t_sg, _ = net.subgoal_attention(net.subgoal_embedding(torch.tensor([s])), text.states, text.valid)
            ca = net.cross_attention
            logits = ca.q(t_sg) @ ca.k(net.object_embedding.weight[1:]).t()
            want += float(F.cross_entropy(logits, labels[i: i + 1, s] - 1).detach())
            count += 1
    assert parts["grounding_loss"] == pytest.approx(want / count, rel=1e-5)
    assert float(loss.detach()) == pytest.approx(parts["td_loss"] + 0.5 * parts["grounding_loss"], rel=1e-5)


def test_grounding_loss_teaches_the_object_logits_and_needs_labels_and_a_cross_modal_model():
    batch = _labelled(_batch(32, seed=4))
    learner = _learner(grounding_weight=1.0, lr=1e-3, target_update_period=10_000)
    first = learner.update(batch)["grounding_loss"]
    for _ in range(60):
        last = learner.update(batch)["grounding_loss"]
    assert last < 0.5 * first
    # samples without labels (zeros) add nothing
    unlabelled = {**batch, "obs": {**batch["obs"], "subgoal_objects": torch.zeros(32, 2, dtype=torch.long)}}
    parts: dict = {}
    learner.loss(unlabelled, parts)
    assert parts["grounding_loss"] == 0.0
    with pytest.raises(ValueError, match="subgoal objects"):
        learner.loss(_batch(32, seed=4))
    with pytest.raises(ValueError, match="needs a model with cross-modal attention.*'rnn'"):
        _learner(name="rnn", grounding_weight=1.0)
    with pytest.raises(ValueError, match="grounding_weight must be a number >= 0"):
        _learner(grounding_weight=-1.0)
