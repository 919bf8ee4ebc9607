"""What does a frozen encoder's feature vector say about each object? Linear probes, per object.

    MUJOCO_GL=egl python scripts/probe_encoder.py                                   # weights/encoder.pt
    MUJOCO_GL=egl python scripts/probe_encoder.py --encoder-weights weights/encoder.pt,untrained --json out.json

The pretraining's held-out ``visible_acc`` (about 0.98) counts every (frame, object) pair, and most
objects are out of view in most frames, so it is carried by easy negatives. This probe asks per
object. It walks the kitchen as the pretraining does (``agent.perception.collect_frames``, another
seed), computes the encoder's features of every frame, and fits linear read-outs on 80 % of the
frames (logistic regression, one output per object) of

- **visible**: the object has pixels in the frame (any distance), and
- **reach**: it is in view and within reach, so that an interaction can act on it;

then scores them on the other 20 %: per object the share of frames where it is visible / in reach,
the median of its pixels when visible, and each read-out's recall and precision (output > 0.5)
and average precision (the area under its precision-recall curve, threshold-free; a read-out
that knows nothing scores about the object's share of frames). The
models' Q-networks are MLPs on the same features, so an object that a linear read-out cannot find
is one the agent has trouble finding too. ``untrained`` in ``--encoder-weights`` is the same conv
stack with its initial (seeded) weights, scaled as pretrained ones are: the floor of what the
architecture gives for free.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch.nn import functional as F  # noqa: E402

from agent.checkpoint import CheckpointError  # noqa: E402
from agent.config import DEFAULT_ENCODER_WEIGHTS  # noqa: E402
from agent.encoders import build_encoder  # noqa: E402
from agent.perception import collect_frames, fold_feature_scale, load_encoder  # noqa: E402

UNTRAINED = "untrained"


def load_all(specs: list[str]) -> list[tuple[str, torch.nn.Module, str]]:
    """(spec, encoder, what it is) for each of ``specs``: an encoder file, or ``untrained`` (the
    conv stack and size of the first file given, else small / 512, with its seeded initial weights)."""
    files = {s: load_encoder(s) for s in specs if s != UNTRAINED}
    like = next(iter(files.values()), {"encoder": "small", "features": 512})
    out = []
    for s in specs:
        if s == UNTRAINED:
            torch.manual_seed(0)
            enc = build_encoder(like["encoder"], like["features"])
            what = f"{like['encoder']}, {like['features']} features, initial weights"
        else:
            data = files[s]
            enc = build_encoder(data["encoder"], data["features"])
            enc.load_state_dict(data["state_dict"])
            method = data.get("record", {}).get("config", {}).get("method", "?")
            what = f"{data['encoder']}, {data['features']} features, {method}, digest {data['digest']}"
        out.append((s, enc.eval(), what))
    return out


@torch.no_grad()
def features(enc: torch.nn.Module, rgb: np.ndarray, batch: int = 512) -> torch.Tensor:
    return torch.cat([enc(torch.from_numpy(rgb[lo: lo + batch])) for lo in range(0, len(rgb), batch)])


def fit_probe(x: torch.Tensor, y: torch.Tensor, epochs: int, seed: int) -> torch.nn.Linear:
    """Logistic regression of each column of y (bool) on x (standardised inside, folded back out)."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    mean, std = x.mean(0), x.std(0).clamp(min=1e-6)
    lin = torch.nn.Linear(x.shape[1], y.shape[1])
    opt = torch.optim.Adam(lin.parameters(), lr=3e-3, weight_decay=1e-5)
    yf = y.float()
    xs = (x - mean) / std
    for _ in range(epochs):
        for rows in torch.randperm(len(x), generator=g).split(256):
            loss = F.binary_cross_entropy_with_logits(lin(xs[rows]), yf[rows])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    with torch.no_grad():  # fold the standardisation into the layer
        lin.weight.div_(std)
        lin.bias.sub_((lin.weight * mean).sum(1))
    return lin


def average_precision(score: np.ndarray, y: np.ndarray) -> float | None:
    """Area under the precision-recall curve (the mean precision at each positive, ranked by score)."""
    if not y.any():
        return None
    hits = y[np.argsort(-score, kind="stable")]
    ranks = np.flatnonzero(hits) + 1
    return float((np.arange(1, len(ranks) + 1) / ranks).mean())


def scores(score: np.ndarray, y: np.ndarray) -> dict[str, float | None]:
    """Recall, precision and F1 of ``score > 0``, and the threshold-free average precision."""
    pred = score > 0
    tp = float((pred & y).sum())
    recall = tp / y.sum() if y.sum() else None
    precision = tp / pred.sum() if pred.sum() else None
    f1 = 2 * recall * precision / (recall + precision) if recall and precision else (0.0 if y.sum() else None)
    return {"recall": recall, "precision": precision, "f1": f1, "ap": average_precision(score, y)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--encoder-weights", default=str(DEFAULT_ENCODER_WEIGHTS),
                   help=f"comma-separated encoder files, or '{UNTRAINED}' (default: {DEFAULT_ENCODER_WEIGHTS})")
    p.add_argument("--frames", type=int, default=16_000, help="frames to collect (default: 16000)")
    p.add_argument("--seed", type=int, default=7, help="seed of the walk and of the probes (default: 7; "
                   "the shipped encoder was pretrained on seed 1)")
    p.add_argument("--epochs", type=int, default=15, help="passes of the probes' training (default: 15)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    p.add_argument("--json", default=None, help="write the figures to this file")
    a = p.parse_args(argv)
    if a.frames < 100:
        p.error(f"--frames must be >= 100; got {a.frames}")
    if a.epochs < 1:
        p.error(f"--epochs must be >= 1; got {a.epochs}")
    torch.set_num_threads(a.threads)
    from kitchen_mj.world import OBJECTS

    specs = [s.strip() for s in a.encoder_weights.split(",") if s.strip()]
    try:
        encoders = load_all(specs)
    except CheckpointError as e:
        p.error(str(e))
    t0 = time.time()
    rgb, labels = collect_frames(a.frames, a.seed, extra=True)
    collect_s = time.time() - t0
    order = np.random.default_rng([a.seed, 0x9B0]).permutation(len(rgb))
    test, train = np.sort(order[: len(rgb) // 5]), np.sort(order[len(rgb) // 5:])
    out = {"frames": len(rgb), "seed": a.seed, "test_frames": len(test), "collect_s": round(collect_s, 1),
           "objects": {}, "encoders": {}}
    for k, o in enumerate(OBJECTS):
        vis = labels["visible"][:, k]
        px = labels["pixels"][vis, k]
        out["objects"][o.name] = {"visible_share": float(vis.mean()), "reach_share": float(labels["reach"][:, k].mean()),
                                  "median_pixels": float(np.median(px)) if len(px) else None}
    for spec, enc, what in encoders:
        t1 = time.time()
        if spec == UNTRAINED:
            fold_feature_scale(enc, rgb[train[:8192]])
        x = features(enc, rgb)
        row = {"what": what, "objects": {}}
        for target in ("visible", "reach"):
            y = torch.from_numpy(labels[target])
            lin = fit_probe(x[train], y[train], a.epochs, a.seed)
            with torch.no_grad():
                score = lin(x[test]).numpy()
            yt = labels[target][test]
            for k, o in enumerate(OBJECTS):
                row["objects"].setdefault(o.name, {})[target] = scores(score[:, k], yt[:, k])
            aps = [row["objects"][o.name][target]["ap"] for o in OBJECTS if row["objects"][o.name][target]["ap"] is not None]
            row[f"{target}_mean_ap"] = float(np.mean(aps))
            row[f"{target}_pair_accuracy"] = float(((score > 0) == yt).mean())
        row["probe_s"] = round(time.time() - t1, 1)
        out["encoders"][spec] = row

    print(f"{len(rgb)} frames (seed {a.seed}) collected in {collect_s:.0f} s; probes fitted on {len(train)}, "
          f"scored on {len(test)}")
    for spec, row in out["encoders"].items():
        print(f"\n{spec}: {row['what']}  (probes {row['probe_s']:.0f} s)")
        print(f"  (frame, object) pairs right: visible {row['visible_pair_accuracy']:.3f}, reach "
              f"{row['reach_pair_accuracy']:.3f}; mean average precision over objects: visible "
              f"{row['visible_mean_ap']:.3f}, reach {row['reach_mean_ap']:.3f}")
        print(f"  {'object':<28} {'in view':>7} {'px':>5} | {'visible R / P / AP':>20} | {'reach R / P / AP':>20}"
              f" {'in reach':>8}")

        def fmt(s):
            return " / ".join("  - " if v is None else f"{v:4.2f}" for v in (s["recall"], s["precision"], s["ap"]))

        for name, obj in out["objects"].items():
            r = row["objects"][name]
            px = "-" if obj["median_pixels"] is None else f"{obj['median_pixels']:.0f}"
            print(f"  {name:<28} {obj['visible_share']:7.3f} {px:>5} | {fmt(r['visible']):>20} | "
                  f"{fmt(r['reach']):>20} {obj['reach_share']:8.3f}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
        print(f"\nwrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
