"""Tests of the agent's Q-networks (agent/models.py, agent/encoders.py)."""

import pytest
import torch
from torch.nn import functional as F

from agent.models import (
    ENCODERS,
    MASKED_Q,
    MODEL_NAMES,
    NUM_INTERACTIONS,
    NUM_NAV,
    TEXT_ENCODERS,
    InstructionEncoder,
    ModelConfig,
    build_model,
    count_parameters,
    encode_instructions,
    interaction_mask,
)

N = 12  # objects
V = 50  # vocabulary
ATTENTION_MODELS = ("ours", "no_cross_modal", "full")
CROSS_MODAL_MODELS = ("ours", "full")


def make_batch(b=4, L=16, K=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.randint(0, 256, (b, 84, 84, 3), dtype=torch.uint8, generator=g)
    lengths = torch.randint(1, L + 1, (b,), generator=g)
    lengths[0] = L  # one full-length row
    lengths[-1] = 1  # one single-token row
    tokens = torch.randint(1, V, (b, L), generator=g)
    tokens[torch.arange(L)[None, :] >= lengths[:, None]] = 0
    objects = torch.randint(1, N + 1, (b, K), generator=g)
    n_visible = torch.randint(0, K + 1, (b,), generator=g)
    n_visible[0] = K
    n_visible[-1] = 0  # nothing in reach
    objects[torch.arange(K)[None, :] >= n_visible[:, None]] = 0
    subgoals = torch.randint(0, 3, (b,), generator=g)
    subgoals[-1] = 99  # beyond max_subgoals: clipped
    return rgb, tokens, objects, subgoals


def model(name, encoder="small", seed=0, text_encoder="gru"):
    torch.manual_seed(seed)
    return build_model(ModelConfig(name, num_objects=N, vocab_size=V, encoder=encoder, text_encoder=text_encoder))


def test_config_validation_lists_valid_choices():
    with pytest.raises(ValueError, match="gated_attention"):
        ModelConfig("transformer", N, V)
    with pytest.raises(ValueError, match="nature"):
        ModelConfig("ours", N, V, encoder="resnet")
    with pytest.raises(ValueError, match="bigru"):
        ModelConfig("ours", N, V, text_encoder="lstm")
    assert ModelConfig("ours", N, V).num_actions == NUM_NAV + NUM_INTERACTIONS * N


def test_interaction_mask_layout():
    objects = torch.tensor([[3, 0, 1], [0, 0, 0]])
    mask = interaction_mask(objects, N)
    assert mask.shape == (2, NUM_NAV + NUM_INTERACTIONS * N) and mask.dtype == torch.bool
    assert mask[:, :NUM_NAV].all()
    expect = torch.zeros(2, NUM_NAV + NUM_INTERACTIONS * N, dtype=torch.bool)
    expect[:, :NUM_NAV] = True
    for b in range(NUM_INTERACTIONS):
        for o in (1, 3):
            expect[0, NUM_NAV + b * N + (o - 1)] = True
    assert torch.equal(mask, expect)


@pytest.mark.parametrize("encoder", ENCODERS)
@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("L,K", [(16, 5), (32, 1), (3, 9)])
def test_shapes_and_masking(name, encoder, L, K):
    rgb, tokens, objects, subgoals = make_batch(b=4, L=L, K=K)
    m = model(name, encoder)
    with torch.no_grad():
        out = m(rgb, tokens, objects, subgoals)
    q = out.q
    assert q.shape == (4, NUM_NAV + NUM_INTERACTIONS * N) and q.dtype == torch.float32
    valid = interaction_mask(objects, N)
    assert torch.all(q[~valid] == MASKED_Q)
    assert torch.isfinite(q[valid]).all() and (q[valid] > MASKED_Q / 2).all()
    assert (q[:, :NUM_NAV] > MASKED_Q / 2).all()
    if name in ATTENTION_MODELS:
        assert out.text_attention.shape == (4, L)
    else:
        assert out.text_attention is None
    if name in CROSS_MODAL_MODELS:
        assert out.object_attention.shape == (4, K + 1)
    else:
        assert out.object_attention is None


@pytest.mark.parametrize("text_encoder", TEXT_ENCODERS)
@pytest.mark.parametrize("name", ATTENTION_MODELS)
def test_attention_weights_normalised_and_zero_on_padding(name, text_encoder):
    rgb, tokens, objects, subgoals = make_batch(b=6, L=20, K=6, seed=1)
    with torch.no_grad():
        out = model(name, text_encoder=text_encoder)(rgb, tokens, objects, subgoals)
    w = out.text_attention
    assert torch.allclose(w.sum(1), torch.ones(6), atol=1e-5)
    assert torch.all(w[tokens == 0] == 0) and (w[tokens != 0] > 0).all()
    if name in CROSS_MODAL_MODELS:
        wo = out.object_attention
        assert torch.allclose(wo.sum(1), torch.ones(6), atol=1e-5)
        assert torch.all(wo[:, :-1][objects == 0] == 0)
        assert (wo[:, :-1][objects != 0] > 0).all() and (wo[:, -1] > 0).all()
        assert torch.allclose(wo[-1, -1], torch.tensor(1.0))  # no object in reach


def test_nature_encoder_size_matches_paper():
    m = model("ours", "nature")
    n_enc, n_all = count_parameters(m.encoder), count_parameters(m)
    assert 1.5e6 <= n_enc <= 1.9e6
    assert n_enc / n_all >= 0.8
    assert count_parameters(model("ours", "small").encoder) < n_enc


def test_additive_head_generalises_to_unseen_pair():
    """Eq. 7: fit Q(b, o) = A[b] + B[o] on 8 of the 9 pairs b in {0,1,2}, o in {1,2,3};
    the additive model then predicts the held-out pair (b=0, o=3), whose interaction
    and object were each seen with other partners. (The "full" model's output for that
    pair is a separate unit that no training target constrains.)"""
    torch.manual_seed(0)
    A = torch.tensor([0.5, -0.3, 0.2])
    Bo = torch.tensor([0.4, -0.6, 0.1])
    pairs = [(b, o) for b in range(3) for o in (1, 2, 3)]
    held_out = (0, 3)
    train = [p for p in pairs if p != held_out]
    idx = lambda b, o: NUM_NAV + b * N + (o - 1)  # noqa: E731
    tr_idx = torch.tensor([idx(b, o) for b, o in train])
    tr_tgt = torch.stack([A[b] + Bo[o - 1] for b, o in train])

    rgb, tokens, _, _ = make_batch(b=4, L=10, K=3, seed=2)
    tokens = tokens[:1].expand(4, -1)  # one instruction, several views
    objects = torch.tensor([[1, 2, 3]]).expand(4, -1)
    subgoals = torch.zeros(4, dtype=torch.long)
    m = model("ours")
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    for _ in range(300):
        q = m(rgb, tokens, objects, subgoals).q
        loss = (q[:, tr_idx] - tr_tgt).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    m.eval()
    with torch.no_grad():
        q = m(rgb, tokens, objects, subgoals).q
    target = A[held_out[0]] + Bo[held_out[1] - 1]
    scale = torch.cat([A, Bo]).abs().max()
    err = (q[:, idx(*held_out)] - target).abs().max()
    assert err < 0.1 * scale, f"held-out error {err:.3f}"


@pytest.mark.parametrize("text_encoder", TEXT_ENCODERS)
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_gradients_reach_every_parameter(name, text_encoder):
    rgb, tokens, objects, subgoals = make_batch(b=6, L=12, K=6, seed=3)
    m = model(name, text_encoder=text_encoder)
    q = m(rgb, tokens, objects, subgoals).q
    valid = interaction_mask(objects, N)
    w = torch.randn(q.shape, generator=torch.Generator().manual_seed(0))
    (q * w)[valid].sum().backward()
    for pname, p in m.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, pname


@pytest.mark.parametrize("text_encoder", TEXT_ENCODERS)
@pytest.mark.parametrize("encoder", ENCODERS)
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_batch_consistency(name, encoder, text_encoder):
    """A row's outputs do not depend on the other rows (nor, so, on how far its
    instruction is padded to the batch's longest)."""
    rgb, tokens, objects, subgoals = make_batch(b=5, L=14, K=4, seed=4)
    m = model(name, encoder, text_encoder=text_encoder).eval()
    with torch.no_grad():
        full = m(rgb, tokens, objects, subgoals)
        for i in range(5):
            one = m(rgb[i : i + 1], tokens[i : i + 1], objects[i : i + 1], subgoals[i : i + 1])
            for a, b in zip(full, one):
                if a is not None:
                    assert torch.allclose(a[i : i + 1], b, atol=1e-5, rtol=0)


@pytest.mark.parametrize("bidirectional", [False, True])
def test_instruction_encoder_context_and_padding(bidirectional):
    """States at real tokens ignore padding; with the backward GRU, a token's state also
    depends on the words after it (the forward GRU's cannot)."""
    torch.manual_seed(0)
    enc = InstructionEncoder(V, 16, bidirectional=bidirectional)
    a = torch.tensor([[5, 6, 7, 0, 0, 0]])
    with torch.no_grad():
        ha, valid, fa = enc(a)
        hb, _, fb = enc(a[:, :4])  # less padding
        hc, _, fc = enc(torch.tensor([[5, 6, 8, 0]]))  # another last word
    assert ha.shape == (1, 3, 16) and valid.all()
    assert torch.allclose(ha, hb) and torch.allclose(fa, fb)
    first_changed = (ha[0, 0] - hc[0, 0]).abs().max() > 1e-4
    assert bool(first_changed) == bidirectional
    assert (fa - fc).abs().max() > 1e-4


@pytest.mark.parametrize("bidirectional", [False, True])
def test_encode_instructions_of_two_encoders_equals_encoding_apart(bidirectional):
    """The online and target encoders in one stacked recurrence give each its own encoding, and
    gradients reach only the encoder that trains (the target's weights need none)."""
    _, tokens, _, _ = make_batch(b=5, L=11, seed=6)
    torch.manual_seed(1)
    online = InstructionEncoder(V, 16, bidirectional=bidirectional).double()
    target = InstructionEncoder(V, 16, bidirectional=bidirectional).double().requires_grad_(False)
    joint_online, joint_target = encode_instructions([online, target], tokens)
    ref_online, ref_target = online(tokens), target(tokens)
    for got, want in ((joint_online, ref_online), (joint_target, ref_target)):
        torch.testing.assert_close(got.states, want.states, rtol=0, atol=1e-12)
        torch.testing.assert_close(got.final, want.final, rtol=0, atol=1e-12)
        assert torch.equal(got.valid, want.valid)
    assert joint_target.states.requires_grad  # part of the stacked graph, but ...
    loss = lambda t: (t.states * t.valid[..., None]).tanh().sum() + t.final.pow(2).sum()  # noqa: E731
    got = torch.autograd.grad(loss(joint_online), list(online.parameters()))
    want = torch.autograd.grad(loss(ref_online), list(online.parameters()))
    for (name, _), g, w in zip(online.named_parameters(), got, want):
        torch.testing.assert_close(g, w, rtol=1e-10, atol=1e-12, msg=name)
    with pytest.raises(ValueError, match="all uni- or all bidirectional"):
        encode_instructions([online, InstructionEncoder(V, 16, bidirectional=not bidirectional)], tokens)


def _plain_conv_map(encoder, rgb):
    """The conv stack written out with torch's conv2d on the unfolded weights, in float64."""
    x = rgb.permute(0, 3, 1, 2).double() / 255.0
    for m in encoder.conv:
        if isinstance(m, torch.nn.Conv2d):
            x = torch.relu(torch.nn.functional.conv2d(x, m.weight.double(), m.bias.double(), m.stride))
    return x


@pytest.mark.parametrize("encoder", ENCODERS)
def test_folded_first_conv_is_the_plain_convolution(encoder):
    """The width-folded first conv reads the frames without a copy and computes the stack's
    plain convolutions: its map, its gradients and its bfloat16 path match the unfolded ones."""
    torch.manual_seed(3)
    enc = model("ours", encoder).encoder
    assert enc.fold == 4
    rgb = make_batch(b=3, seed=5)[0]
    folded = enc.fold_frames(rgb)
    assert folded.shape == (3, 12, 84, 21) and folded.data_ptr() == rgb.data_ptr()
    assert folded.is_contiguous(memory_format=torch.channels_last)
    # channel dx * 3 + c of column j is channel c of pixel column 4 j + dx
    assert torch.equal(folded[:, 2 * 3 + 1, :, 5], rgb[:, :, 4 * 5 + 2, 1])

    want = _plain_conv_map(enc, rgb)
    got = enc.conv_map(rgb)
    torch.testing.assert_close(got.double(), want, rtol=1e-5, atol=1e-6)
    first = enc._convs()[0].weight
    (g_folded,) = torch.autograd.grad(got.square().sum(), first)
    w64 = first.detach().double().requires_grad_(True)
    x = rgb.permute(0, 3, 1, 2).double() / 255.0
    y = torch.relu(torch.nn.functional.conv2d(x, w64, enc._convs()[0].bias.double(), 4))
    for m in enc._convs()[1:]:
        y = torch.relu(torch.nn.functional.conv2d(y, m.weight.double(), m.bias.double(), m.stride))
    (g_plain,) = torch.autograd.grad(y.square().sum(), w64)
    torch.testing.assert_close(g_folded.double(), g_plain, rtol=1e-4, atol=1e-6)

    lowp_folded = enc.forward_lowp(rgb, enc.lowp_weights())
    enc.fold = 1  # run it plainly
    torch.testing.assert_close(enc.conv_map(rgb).double(), want, rtol=1e-5, atol=1e-6)
    assert enc.lowp_input(rgb).shape == (3, 3, 84, 84)
    torch.testing.assert_close(lowp_folded, enc.forward_lowp(rgb, enc.lowp_weights()), rtol=2e-2, atol=2e-2)


@pytest.mark.parametrize("encoder", ENCODERS)
def test_fused_conv_relu_without_autograd_equals_the_plain_stack(encoder):
    """Passes without autograd run each conv with its ReLU as one oneDNN op (present in this
    torch build; in bfloat16 only where oneDNN runs it on this CPU, else conv2d + relu): the same
    maps, float32 and bfloat16, as the stack with autograd on."""
    from agent import machine
    from agent.encoders import _conv_relu_op

    assert _conv_relu_op() is not None and _conv_relu_op(torch.float32) is _conv_relu_op()
    flags = machine.cpu_flags()
    if flags:  # oneDNN's bfloat16 convolutions need AVX-512 BW/VL/DQ or AVX-NE-CONVERT
        bf16 = {"avx512bw", "avx512vl", "avx512dq"} <= flags or "avx_ne_convert" in flags
        assert (_conv_relu_op(torch.bfloat16) is not None) == bf16
    enc = model("ours", encoder).encoder
    rgb = make_batch(b=4, seed=9)[0]
    weights = enc.lowp_weights()
    want, want_lowp = enc.conv_map(rgb), enc.conv_map_lowp(rgb, weights)  # autograd on: conv2d + relu
    assert want.requires_grad and want_lowp.requires_grad
    with torch.no_grad():
        got, got_lowp = enc.conv_map(rgb), enc.conv_map_lowp(rgb, weights)
        enc.fuse_relu = False
        plain = enc.conv_map(rgb)
    torch.testing.assert_close(got, want.detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(got, plain, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(got_lowp.float(), want_lowp.detach().float(), rtol=1e-2, atol=1e-2)
    assert got.is_contiguous(memory_format=torch.channels_last) and got.dtype == torch.float32
    assert got_lowp.dtype == torch.bfloat16


@pytest.mark.parametrize("encoder", ENCODERS)
def test_low_precision_encoder_equals_autocast_and_trains_the_float32_weights(encoder):
    """forward_lowp with weights cast once is what bfloat16 autocast computes on every call, and
    its gradients reach the float32 master weights."""
    rgb = make_batch(b=3, seed=7)[0]
    m = model("ours", encoder)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        want = m.encoder(rgb).float()
    weights = m.encoder.lowp_weights()
    got = m.encoder.forward_lowp(rgb, weights)
    assert got.dtype == torch.float32 and got.shape == want.shape
    # frames converted once beforehand (what the update does for s') give the same result
    assert torch.equal(m.encoder.forward_lowp(m.encoder.lowp_input(rgb), weights), got)
    torch.testing.assert_close(got, want, rtol=2e-2, atol=2e-2)
    torch.testing.assert_close(got, m.encoder(rgb), rtol=5e-2, atol=5e-2)  # and close to float32
    got.sum().backward()
    for pname, p in m.encoder.named_parameters():
        assert p.dtype == torch.float32 and p.grad is not None and p.grad.abs().sum() > 0, pname


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_forward_from_image_features_equals_forward_from_pixels(name):
    rgb, tokens, objects, subgoals = make_batch(b=4, seed=8)
    m = model(name)
    with torch.no_grad():
        want = m(rgb, tokens, objects, subgoals)
        got = m(None, tokens, objects, subgoals, features=m.image_features(rgb))
    for a, b in zip(got, want):
        assert (a is None) == (b is None)
        if a is not None:
            assert torch.equal(a, b)


def reference_q(m, rgb, tokens, objects, subgoals):
    """Eq. 1-8 written out per sample, as a direct reading of the paper (and of this module before
    its two-phase pass): every sample encodes its own instruction, attends over its own object
    slots, and concatenates [e_obs, t_sg, v_sg] for the MLPs."""
    cfg, n = m.cfg, m.cfg.num_objects
    objects = objects.long()
    h, valid, final = m.text(tokens)
    s_emb = m.subgoal_embedding(subgoals.long().clamp(0, cfg.max_subgoals))
    mask = ~interaction_mask(objects, n)
    if cfg.name in ("rnn", "gated_attention"):
        if cfg.name == "rnn":
            q = m.head(torch.cat([m.encoder(rgb), final, s_emb], dim=1))
        else:
            gate = torch.sigmoid(m.gate(final))[:, :, None, None]
            q = m.head(torch.cat([m.encoder.project(m.encoder.conv_map(rgb) * gate), s_emb], dim=1))
        return q.masked_fill(mask, MASKED_Q), None, None
    sa = m.subgoal_attention
    logits = torch.einsum("bd,bld->bl", sa.q(s_emb), sa.k(h)).masked_fill(~valid, float("-inf"))
    w_text = torch.softmax(logits, dim=-1)
    t_sg = torch.einsum("bl,bld->bd", w_text, sa.v(h))
    e_obs = m.encoder(rgb)
    ctx, w_obj = [e_obs, t_sg], None
    if m.cross_modal:
        ca = m.cross_attention
        o = torch.cat([m.object_embedding(objects), ca.no_object.expand(len(objects), 1, -1)], dim=1)
        ok = torch.cat([objects != 0, torch.ones(len(objects), 1, dtype=torch.bool)], dim=1)
        lo = torch.einsum("bd,bkd->bk", ca.q(t_sg), ca.k(o)).masked_fill(~ok, float("-inf"))
        w_obj = torch.softmax(lo, dim=-1)
        ctx.append(torch.einsum("bk,bkd->bd", w_obj, ca.v(o)))
    ctx = torch.cat(ctx, dim=1)
    q_nav = m.f_nav(ctx)
    if m.additive:
        o_score = m.f_int_o(t_sg) @ m.object_embedding.weight[1:].t()
        q_int = (m.f_int_a(ctx)[:, :, None] + o_score[:, None, :]).reshape(len(objects), -1)
    else:
        q_int = m.f_int(ctx)
    w_text = F.pad(w_text, (0, tokens.shape[1] - w_text.shape[1]))
    return torch.cat([q_nav, q_int], dim=1).masked_fill(mask, MASKED_Q), w_text, w_obj


@pytest.mark.parametrize("text_encoder", TEXT_ENCODERS)
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_two_phase_forward_equals_the_equations_written_out(name, text_encoder):
    """The model's pass (instruction tables, then per-sample Q-values; ids weighted by how often
    they are in view) computes what Eq. 1-8 written out per sample compute, values and gradients,
    duplicate ids in view included; and a batch that carries each distinct instruction once
    (``instr_index``) gets the same as one that repeats them."""
    rgb, tokens, objects, subgoals = make_batch(b=7, L=15, K=6, seed=11)
    objects[1, 1] = objects[1, 0]  # an id in two slots
    m = model(name, text_encoder=text_encoder)
    got = m(rgb, tokens, objects, subgoals)
    want = reference_q(m, rgb, tokens, objects, subgoals)
    for a, b in zip(got, want):
        assert (a is None) == (b is None)
        if a is not None:
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    w = torch.randn(got.q.shape, generator=torch.Generator().manual_seed(1))
    valid = interaction_mask(objects, N)
    grads = torch.autograd.grad((got.q * w)[valid].sum(), list(m.parameters()), allow_unused=True)
    ref = torch.autograd.grad((want[0] * w)[valid].sum(), list(m.parameters()), allow_unused=True)
    for (pname, _), g, r in zip(m.named_parameters(), grads, ref):
        if r is None:
            assert g is None or not g.any(), pname
        else:
            torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-6, msg=pname)
    # each distinct instruction once: rows 0, 2, 4 repeat as 3, 5, 6
    rep = torch.tensor([0, 1, 2, 0, 2, 0, 1])
    tok = tokens[rep]
    uniq, inverse = torch.unique(tok, dim=0, return_inverse=True)
    with torch.no_grad():
        full = m(rgb, tok, objects, subgoals)
        indexed = m(rgb, uniq, objects, subgoals, instr_index=inverse)
    torch.testing.assert_close(indexed.q, full.q)
    if full.text_attention is not None:
        torch.testing.assert_close(indexed.text_attention[:, :uniq.shape[1]], full.text_attention[:, :uniq.shape[1]])
