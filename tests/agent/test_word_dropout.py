"""Word dropout of sampled instructions: real tokens only, the same in s and s', at the rate asked."""

from __future__ import annotations

import numpy as np
import pytest

from agent.obs import word_dropout
from kitchen_mj import language


def _batch(rows: int = 2000, length: int = 20, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    tokens = rng.integers(2, 140, (rows, length))
    lengths = rng.integers(3, length, rows)
    tokens[np.arange(length)[None, :] >= lengths[:, None]] = language.PAD
    nxt = tokens.copy()
    nxt[:5, 0] = 2 + (nxt[:5, 0] - 1) % 137  # a few rows whose s' differs (kept apart)
    return {"obs": {"tokens": tokens}, "next_obs": {"tokens": nxt}}


def test_word_dropout_replaces_real_tokens_with_unk_at_the_rate_and_keeps_s_and_s_prime_equal():
    batch = _batch()
    before = {k: v["tokens"].copy() for k, v in batch.items()}
    word_dropout(batch, 0.2, np.random.default_rng(1), unk=language.UNK, pad=language.PAD)
    tok, nxt = batch["obs"]["tokens"], batch["next_obs"]["tokens"]
    real = before["obs"] != language.PAD
    changed = tok != before["obs"]
    assert np.all(tok[changed] == language.UNK)
    assert not np.any(changed & ~real)  # padding untouched
    assert abs(changed[real].mean() - 0.2) < 0.01
    same = np.all(before["obs"] == before["next_obs"], axis=1)
    np.testing.assert_array_equal(nxt[same], tok[same])
    np.testing.assert_array_equal(nxt[~same], before["next_obs"][~same])


def test_word_dropout_zero_is_the_identity_and_bad_rates_are_refused():
    batch = _batch(rows=50)
    before = batch["obs"]["tokens"].copy()
    word_dropout(batch, 0.0, np.random.default_rng(0))
    np.testing.assert_array_equal(batch["obs"]["tokens"], before)
    for bad in (-0.1, 1.0, 1.5):
        with pytest.raises(ValueError, match=r"\[0, 1\)"):
            word_dropout(batch, bad, np.random.default_rng(0))
