"""A frozen, pretrained image encoder: perception out of the Q-learning update.

End to end (the paper's setting), every gradient update runs the CNN on the frames of its batch,
and on two CPU cores that CNN is most of the learner's time. Here the encoder is trained once,
before any reinforcement learning, then frozen and shared by every model and seed: the trainer
computes each new frame's features once, the replay stores them (float16, 1 KB a transition
instead of a 21 KB frame), and updates never run a convolution.

How the encoder learns (``PretrainConfig.method``):

* ``labels`` (the default): supervised on what the simulator knows about each frame: the
  agent's grid cell, heading and pitch, the object it holds, the ids visible in the frame (any
  distance), and where each object is relative to the agent (forward and leftward metres, in
  view or not). Frames come from the kitchen's training task types, walked by the privileged
  expert with random actions mixed in, and by random walks.
* ``reconstruction``: self-supervised, no labels: the 512 features must reconstruct a 21x21
  thumbnail of the frame.

Neither is a demonstration of behaviour (no action of the expert is learned from), but neither is
the paper's setting either, whose CNN learns from the reward alone: results in this mode say so.

``pretrain(config)`` collects the frames, trains, and returns the encoder's ``state_dict`` with
held-out metrics; ``save_encoder`` / ``load_encoder`` write and read the small file that
``scripts/train.py --encoder-weights`` takes (``scripts/pretrain_encoder.py`` is the command).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from agent.checkpoint import CheckpointError, atomic_write
from agent.encoders import ENCODERS, ConvEncoder, build_encoder

ENCODER_FILE_KIND = "kitchen_mj frozen image encoder"
ENCODER_FORMAT_VERSION = 1
METHODS = ("labels", "reconstruction")
THUMB = 21  # reconstruction target: a THUMB x THUMB thumbnail of the 84 x 84 frame
REL_SCALE = 5.0  # metres: relative positions are regressed divided by this


@dataclass
class PretrainConfig:
    """How the frozen encoder is made (``scripts/pretrain_encoder.py`` has one flag per field)."""

    seed: int = 1
    """seed of the frame collection and of the training"""
    method: str = "labels"
    """labels (supervised on the simulator's labels of each frame) | reconstruction (self-supervised)"""
    encoder: str = "small"
    """conv stack: small | nature (agent.encoders)"""
    features: int = 512
    """size of the feature vector (the models' cnn_features)"""
    frames: int = 64_000
    """frames to collect (10 % are held out for the metrics)"""
    expert_share: float = 0.5
    """share of the episodes walked by the expert (with random actions mixed in); the rest are random walks"""
    expert_noise: float = 0.25
    """probability of a random valid action at each step of an expert episode"""
    epochs: int = 12
    """passes over the training frames"""
    batch_size: int = 128
    """frames per gradient step"""
    learning_rate: float = 1e-3
    """Adam learning rate (cosine-annealed to zero over the epochs)"""
    threads: int = 2
    """torch threads of the training"""


# ------------------------------------------------------------------ data
def _relative_positions(sim, oids: np.ndarray) -> np.ndarray:
    """(N, 2): each object's position from the camera in the agent's frame (forward, left), metres."""
    cam = sim.camera_position()
    yaw = sim.pose.yaw
    d = np.stack([sim.object_position(int(o))[:2] for o in oids]) - cam[None, :2]
    c, s = math.cos(yaw), math.sin(yaw)
    return np.stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c], axis=1)


def collect_frames(frames: int, seed: int, expert_share: float = 0.5, expert_noise: float = 0.25,
                   progress: Callable[[int], None] | None = None,
                   extra: bool = False) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``frames`` egocentric frames of the kitchen's training task types and their labels, the same
    for the same arguments: (rgb uint8 (n, 84, 84, 3), labels). Labels: ``cell`` (index of the
    agent's free grid cell), ``heading`` (0..3), ``pitch`` (0..3, up to down), ``held`` (object id,
    0: none), ``visible`` (n, N) bool (ids with pixels in the frame, at any distance), ``rel``
    (n, N, 2) float32 (each object's forward and leftward offset from the camera, metres).
    ``progress(k)`` is called with the frames collected since its last call. With ``extra``, two
    labels more (for probes, not for the pretraining): ``pixels`` (n, N) int32, each object's pixels
    in the frame, and ``reach`` (n, N) bool, the objects in view and within reach (those that
    interactions can act on)."""
    from kitchen_mj.core import KitchenCore
    from kitchen_mj.expert import Expert
    from kitchen_mj.sim import PITCH_RANGE
    from kitchen_mj.world import NUM_OBJECTS

    rng = np.random.default_rng([seed, 0xF12A])
    core = KitchenCore(split="train")
    try:
        sim = core.sim
        cell_of = {(int(i), int(j)): k for k, (i, j) in enumerate(sim.free_cells())}
        oids = np.arange(1, NUM_OBJECTS + 1)
        rgb = np.zeros((frames, 84, 84, 3), np.uint8)
        labels = {"cell": np.zeros(frames, np.int64), "heading": np.zeros(frames, np.int64),
                  "pitch": np.zeros(frames, np.int64), "held": np.zeros(frames, np.int64),
                  "visible": np.zeros((frames, NUM_OBJECTS), np.bool_),
                  "rel": np.zeros((frames, NUM_OBJECTS, 2), np.float32)}
        if extra:
            labels["pixels"] = np.zeros((frames, NUM_OBJECTS), np.int32)
            labels["reach"] = np.zeros((frames, NUM_OBJECTS), np.bool_)
        expert = Expert(core)
        n = 0
        while n < frames:
            core.reset(rng)
            expert.reset()
            by_expert = rng.random() < expert_share
            done = False
            while not done and n < frames:
                f = sim.frame()
                p = sim.pose
                rgb[n] = f.rgb
                labels["cell"][n] = cell_of[(p.i, p.j)]
                labels["heading"][n] = p.heading
                labels["pitch"][n] = p.pitch - PITCH_RANGE[0]
                labels["held"][n] = sim.held
                labels["visible"][n, f.visible - 1] = True
                labels["rel"][n] = _relative_positions(sim, oids)
                if extra:
                    labels["pixels"][n] = np.bincount(f.ids.ravel(), minlength=NUM_OBJECTS + 1)[1: NUM_OBJECTS + 1]
                    reach = sim.visible_in_reach()
                    labels["reach"][n, reach - 1] = True
                n += 1
                if progress is not None:
                    progress(1)
                mask = sim.action_mask()
                if by_expert and rng.random() >= expert_noise:
                    try:
                        action = expert.act()
                    except RuntimeError:  # no pose to reach its object from: walk at random instead
                        by_expert = False
                        action = int(rng.choice(np.flatnonzero(mask)))
                else:
                    action = int(rng.choice(np.flatnonzero(mask)))
                    expert.plan = []  # replan from wherever the random action leads
                _, _, terminated, truncated, _ = core.step(action)
                done = terminated or truncated
        return rgb, labels
    finally:
        core.close()


# ----------------------------------------------------------------- model
class PretrainNet(nn.Module):
    """The encoder with the heads of its pretraining objective (linear heads on the features, so
    that what they predict is linearly readable from them)."""

    def __init__(self, cfg: PretrainConfig, num_objects: int, num_cells: int):
        super().__init__()
        self.method = cfg.method
        self.encoder: ConvEncoder = build_encoder(cfg.encoder, cfg.features)
        d = cfg.features
        if cfg.method == "labels":
            self.heads = nn.ModuleDict({
                "cell": nn.Linear(d, num_cells), "heading": nn.Linear(d, 4), "pitch": nn.Linear(d, 4),
                "held": nn.Linear(d, num_objects + 1), "visible": nn.Linear(d, num_objects),
                "rel": nn.Linear(d, 2 * num_objects)})
        else:
            self.decoder = nn.Sequential(nn.Linear(d, 1024), nn.ReLU(inplace=True), nn.Linear(1024, THUMB * THUMB * 3))

    def forward(self, rgb: torch.Tensor) -> dict[str, torch.Tensor]:
        e = self.encoder(rgb)
        if self.method == "labels":
            return {k: h(e) for k, h in self.heads.items()}
        return {"thumb": self.decoder(e)}


def thumbnails(rgb: torch.Tensor) -> torch.Tensor:
    """uint8 (B, 84, 84, 3) -> float (B, THUMB * THUMB * 3) in [0, 1], 4 x 4 average pooled."""
    x = rgb.permute(0, 3, 1, 2).float().div_(255.0)
    return F.avg_pool2d(x, 84 // THUMB).permute(0, 2, 3, 1).reshape(len(rgb), -1)


def _losses(out: dict, batch: dict, rgb: torch.Tensor) -> dict[str, torch.Tensor]:
    if "thumb" in out:
        return {"thumb": F.mse_loss(out["thumb"], thumbnails(rgb))}
    n = batch["visible"].shape[1]
    return {
        "cell": F.cross_entropy(out["cell"], batch["cell"]),
        "heading": F.cross_entropy(out["heading"], batch["heading"]),
        "pitch": F.cross_entropy(out["pitch"], batch["pitch"]),
        "held": F.cross_entropy(out["held"], batch["held"]),
        "visible": F.binary_cross_entropy_with_logits(out["visible"], batch["visible"].float()),
        "rel": 10.0 * F.mse_loss(out["rel"].view(-1, n, 2), batch["rel"] / REL_SCALE),
    }


@torch.no_grad()
def _metrics(net: PretrainNet, rgb: np.ndarray, labels: dict, idx: np.ndarray) -> dict[str, float]:
    """Held-out figures: accuracies of cell, heading, pitch and held object, the share of (frame,
    id) pairs whose visibility is right, the mean error of the relative positions (m); or the
    thumbnail's mean squared error."""
    net.eval()
    sums: dict[str, float] = {}
    for lo in range(0, len(idx), 512):
        rows = idx[lo: lo + 512]
        x = torch.from_numpy(rgb[rows])
        out = net(x)
        if "thumb" in out:
            sums["thumb_mse"] = sums.get("thumb_mse", 0.0) + float(F.mse_loss(out["thumb"], thumbnails(x), reduction="sum"))
            continue
        for k in ("cell", "heading", "pitch", "held"):
            sums[f"{k}_acc"] = sums.get(f"{k}_acc", 0.0) + float((out[k].argmax(1).numpy() == labels[k][rows]).sum())
        vis = (out["visible"] > 0).numpy() == labels["visible"][rows]
        sums["visible_acc"] = sums.get("visible_acc", 0.0) + float(vis.mean(axis=1).sum())
        rel = out["rel"].view(len(rows), -1, 2).numpy() * REL_SCALE
        err = np.linalg.norm(rel - labels["rel"][rows], axis=2).mean(axis=1)
        sums["rel_error_m"] = sums.get("rel_error_m", 0.0) + float(err.sum())
    net.train()
    scale = {"thumb_mse": len(idx) * THUMB * THUMB * 3}
    return {k: v / scale.get(k, len(idx)) for k, v in sums.items()}


def check_config(cfg: PretrainConfig) -> None:
    """ValueError naming a bad setting and what is accepted."""
    if cfg.method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}; got {cfg.method!r}")
    if cfg.encoder not in ENCODERS:
        raise ValueError(f"encoder must be one of {', '.join(ENCODERS)}; got {cfg.encoder!r}")
    for name, least in (("features", 1), ("frames", 20), ("epochs", 1), ("batch_size", 1), ("threads", 1)):
        if getattr(cfg, name) < least:
            raise ValueError(f"{name} must be an integer >= {least}; got {getattr(cfg, name)!r}")
    for name in ("expert_share", "expert_noise"):
        if not 0.0 <= getattr(cfg, name) <= 1.0:
            raise ValueError(f"{name} must be a probability in [0, 1]; got {getattr(cfg, name)!r}")
    if not cfg.learning_rate > 0:
        raise ValueError(f"learning_rate must be > 0; got {cfg.learning_rate!r}")


def pretrain(cfg: PretrainConfig, progress: bool = False, log: Callable[[str], None] = print) -> tuple[dict, dict]:
    """Collect the frames, train the encoder, and return (its ``state_dict``, a record: the config,
    held-out metrics after each epoch, timings). The same config gives the same weights on the same
    machine and torch build (seeded collection, seeded training, fixed threads)."""
    check_config(cfg)
    from tqdm import tqdm

    from kitchen_mj.world import NUM_OBJECTS

    t0 = time.time()
    bar = tqdm(total=cfg.frames, desc="encoder: collecting frames", unit="frame", disable=not progress,
               dynamic_ncols=True, smoothing=0.05)
    rgb, labels = collect_frames(cfg.frames, cfg.seed, cfg.expert_share, cfg.expert_noise, progress=bar.update)
    bar.close()
    collect_s = time.time() - t0
    from kitchen_mj.core import KitchenCore  # the number of free cells, not the largest one seen

    core = KitchenCore(split="train")
    num_cells = len(core.sim.free_cells())
    core.close()

    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        g = torch.Generator().manual_seed(cfg.seed)
        torch.manual_seed(cfg.seed)
        net = PretrainNet(cfg, NUM_OBJECTS, num_cells)
        order = np.random.default_rng([cfg.seed, 0x5EED]).permutation(len(rgb))
        held_out = np.sort(order[: len(rgb) // 10])
        train_idx = order[len(rgb) // 10:]
        opt = torch.optim.Adam(net.parameters(), lr=cfg.learning_rate)
        steps = cfg.epochs * math.ceil(len(train_idx) / cfg.batch_size)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.5 * (1 + math.cos(math.pi * min(k, steps) / steps)))
        tensors = {k: torch.from_numpy(v) for k, v in labels.items()}
        history = []
        bar = tqdm(total=steps, desc=f"encoder: training ({cfg.method})", unit="step", disable=not progress,
                   dynamic_ncols=True)
        t1 = time.time()
        for epoch in range(cfg.epochs):
            perm = train_idx[torch.randperm(len(train_idx), generator=g).numpy()]
            total = 0.0
            for lo in range(0, len(perm), cfg.batch_size):
                rows = np.sort(perm[lo: lo + cfg.batch_size])
                x = torch.from_numpy(rgb[rows])
                batch = {k: v[rows] for k, v in tensors.items()}
                losses = _losses(net(x), batch, x)
                loss = sum(losses.values())
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                sched.step()
                total += float(loss.detach()) * len(rows)
                bar.update(1)
            m = _metrics(net, rgb, labels, held_out)
            history.append({"epoch": epoch + 1, "train_loss": total / len(train_idx), **m})
            bar.set_postfix_str(" ".join(f"{k}={v:.3f}" for k, v in m.items()), refresh=False)
        bar.close()
        train_s = time.time() - t1
    finally:
        torch.set_num_threads(threads)
    rms = fold_feature_scale(net.encoder, rgb[train_idx[:8192]])
    active = rms > 1e-6
    state = {k: v.detach().clone() for k, v in net.encoder.state_dict().items()}
    record = {"config": dataclasses.asdict(cfg), "metrics": history[-1], "history": history,
              "frames": len(rgb), "held_out": len(held_out), "collect_s": collect_s, "train_s": train_s,
              "features_active": int(active.sum()), "feature_rms_before_scaling": float(np.median(rms[active]))}
    log(f"encoder: {cfg.method}, {len(rgb)} frames collected in {collect_s:.0f} s, trained in {train_s:.0f} s; held out: "
        + " ".join(f"{k}={v:.3f}" for k, v in history[-1].items() if k != "epoch"))
    return state, record


@torch.no_grad()
def fold_feature_scale(encoder: ConvEncoder, rgb: np.ndarray, batch: int = 512) -> np.ndarray:
    """Rescale the encoder's features to unit root-mean-square each over ``rgb``, in place, by folding
    a positive scale per feature into the last Linear (a positive factor passes through the ReLU).
    The pretraining heads see features of any scale; the Q-networks' MLPs, initialised for inputs of
    unit size, would see them drown the instruction's 32-dimensional inputs (pretrained features have
    a norm of about 80). Features never active on ``rgb`` are left as they are (zero). Returns the
    RMS before the scaling."""
    sq = torch.zeros(encoder.features)
    for lo in range(0, len(rgb), batch):
        sq += encoder(torch.from_numpy(rgb[lo: lo + batch])).pow(2).sum(0)
    rms = (sq / len(rgb)).sqrt()
    scale = torch.where(rms > 1e-6, 1.0 / rms.clamp(min=1e-6), torch.ones_like(rms))
    encoder.fc.weight.mul_(scale[:, None])
    encoder.fc.bias.mul_(scale)
    return rms.numpy()


# ------------------------------------------------------------------ files
def state_digest(state: dict[str, torch.Tensor]) -> str:
    """A short hash of an encoder's weights (names, shapes and values)."""
    h = hashlib.sha256()
    for k in sorted(state):
        t = state[k].detach().cpu().contiguous()
        h.update(k.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()[:16]


def save_encoder(path: str | Path, state: dict[str, torch.Tensor], record: dict) -> Path:
    """Write the encoder file atomically: its weights, the conv stack and feature size they are
    for, their digest, and how they were made (``record``)."""
    cfg = record["config"]
    payload = {"kind": ENCODER_FILE_KIND, "format": ENCODER_FORMAT_VERSION, "encoder": cfg["encoder"],
               "features": int(cfg["features"]), "digest": state_digest(state), "state_dict": state,
               "record": record}
    buf = io.BytesIO()
    torch.save(payload, buf)
    return atomic_write(path, lambda f: f.write(buf.getvalue()), keep_prev=False)


def load_encoder(path: str | Path, encoder: str | None = None, features: int | None = None) -> dict[str, Any]:
    """Read an encoder file: {"encoder", "features", "digest", "state_dict", "record"}. With
    ``encoder`` / ``features`` (a model's ``ModelConfig.encoder`` and ``cnn_features``), weights made
    for another stack or size are refused with a ``CheckpointError`` that names the file and both."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"encoder weights {path}: no such file (make one with scripts/pretrain_encoder.py "
                              f"--out {path})")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same message
        raise CheckpointError(f"encoder weights {path} cannot be read ({type(e).__name__}: {e}); it is not a file "
                              f"of scripts/pretrain_encoder.py") from None
    if not isinstance(data, dict) or data.get("kind") != ENCODER_FILE_KIND:
        raise CheckpointError(f"{path} is not an encoder file of scripts/pretrain_encoder.py (a training checkpoint? "
                              f"those go to --resume or evaluate.py --checkpoint)")
    if data.get("format") != ENCODER_FORMAT_VERSION:
        raise CheckpointError(f"encoder weights {path} have format {data.get('format')}, this code reads "
                              f"{ENCODER_FORMAT_VERSION}")
    if encoder is not None and data["encoder"] != encoder or features is not None and data["features"] != features:
        raise CheckpointError(
            f"encoder weights {path} are for the {data['encoder']!r} conv stack with {data['features']} features; "
            f"the model has {encoder!r} with {features}: train with --encoder {data['encoder']}, or give weights "
            f"made for {encoder!r} with {features} features (scripts/pretrain_encoder.py --encoder {encoder} "
            f"--features {features})")
    if state_digest(data["state_dict"]) != data["digest"]:
        raise CheckpointError(f"encoder weights {path} do not match their digest (damaged?)")
    probe = build_encoder(data["encoder"], data["features"]).state_dict()
    if set(probe) != set(data["state_dict"]) or any(probe[k].shape != data["state_dict"][k].shape for k in probe):
        raise CheckpointError(f"encoder weights {path} do not fit the {data['encoder']!r} conv stack of this code")
    return data
