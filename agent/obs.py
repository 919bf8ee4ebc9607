"""Observation dicts of the kitchen env (single or vector) -> batched model inputs.

The env observes ``rgb`` uint8 (84,84,3), ``objects`` int64 (K,), ``instruction`` str and
``subgoals_done`` int; a gymnasium vector env batches them (``instruction`` as a tuple of str).
The model wants ``rgb`` (B,84,84,3) uint8, ``tokens`` (B,L) int64, ``objects`` (B,K) int64 and
``subgoals_done`` (B,) int64. Instructions repeat all the time, so each distinct string is
encoded once and cached.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch


class ObsEncoder:
    """Turns env observations into model inputs (numpy), caching instruction encodings.

    ``vocab`` is a ``kitchen_mj.language.Vocabulary`` (default: ``default_vocabulary()``).
    """

    def __init__(self, vocab=None, max_tokens: int | None = None):
        if vocab is None or max_tokens is None:
            from kitchen_mj import language

            vocab = vocab if vocab is not None else language.default_vocabulary()
            max_tokens = max_tokens if max_tokens is not None else language.MAX_TOKENS
        self.vocab = vocab
        self.max_tokens = int(max_tokens)
        self._cache: dict[str, np.ndarray] = {}

    def encode_text(self, text: str) -> np.ndarray:
        row = self._cache.get(text)
        if row is None:
            row = np.asarray(self.vocab.encode(text, max_len=self.max_tokens), np.int64)
            row.setflags(write=False)
            self._cache[text] = row
        return row

    def tokens(self, instructions: Any) -> np.ndarray:
        if isinstance(instructions, (str, np.str_)):
            instructions = [instructions]
        return np.stack([self.encode_text(str(t)) for t in np.asarray(instructions, dtype=object).reshape(-1)])

    def __call__(self, obs: Mapping[str, Any]) -> dict[str, np.ndarray]:
        rgb = np.asarray(obs["rgb"], np.uint8)
        single = rgb.ndim == 3
        if single:
            rgb = rgb[None]
        objects = np.asarray(obs["objects"], np.int64).reshape(len(rgb), -1)
        subgoals = np.asarray(obs["subgoals_done"], np.int64).reshape(len(rgb))
        return {
            "rgb": np.ascontiguousarray(rgb),
            "tokens": self.tokens(obs["instruction"]),
            "objects": objects,
            "subgoals_done": subgoals,
        }


def to_tensors(batch: Mapping[str, np.ndarray], device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """Numpy model inputs -> torch tensors on ``device`` (zero-copy on the CPU)."""
    return {k: torch.as_tensor(np.ascontiguousarray(v)).to(device, non_blocking=True) for k, v in batch.items()}


def word_dropout(batch: Mapping[str, Any], rate: float, rng: np.random.Generator, unk: int = 1, pad: int = 0) -> None:
    """Replace each real token of a sampled replay batch with ``unk`` with probability ``rate``,
    in place, the same way in ``obs`` and ``next_obs`` (a transition's s and s' share one
    instruction). Every word of the training descriptions is in the vocabulary, so without this
    the ``<unk>`` embedding is never trained, yet held-out descriptions map their new words to
    it. Padding is left alone."""
    if not 0.0 <= rate < 1.0:
        raise ValueError(f"word dropout rate must be in [0, 1), got {rate}")
    if rate == 0.0:
        return
    tokens = batch["obs"]["tokens"]
    nxt = batch["next_obs"]["tokens"]
    same = np.all(tokens == nxt, axis=1)
    drop = (tokens != pad) & (rng.random(tokens.shape) < rate)
    tokens[drop] = unk
    nxt[same] = tokens[same]
