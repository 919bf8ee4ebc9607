"""The training loop of the kitchen agent: Double DQN along the paper's curriculum, as a class a
script, a test or a notebook can import.

    from agent.config import TrainConfig
    from agent.trainer import Trainer

    trainer = Trainer(TrainConfig(run_name="demo", pickup_steps=20_000, curriculum="pickup"))
    summary = trainer.train(max_env_steps=5_000)   # 5k env steps, then a checkpoint (resumable)
    summary = trainer.train()                       # on to the end of the budget, evaluate, save

Stages: "pickup" pre-trains on the 10 pickup task types (their training descriptions),
"place_slice" fine-tunes on the seen place and slice types (Table 2) with a share of pickup
episodes (``pickup_share``) so the pickups are not forgotten. Every ``eval_every`` env steps
the greedy policy is evaluated on the stage's splits, with the online weights (``eval/...``)
and their moving average (``eval_averaged/...``). Logs go to ``<runs_dir>/<run_name>/``
(TensorBoard events and ``metrics.csv``: step, tag, value, wall time), checkpoints to
``checkpoint.pt`` (+ ``replay.npz``) there; a Ctrl-C (SIGINT) saves and stops.

Modes (``agent.config``): ``frozen`` computes each new frame's features once with the frozen,
pretrained encoder, stores them in the replay and updates on them; ``end_to_end`` stores frames
and trains the CNN in every update.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import random
import shutil
import signal
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from agent import machine
from agent.checkpoint import (CheckpointError, CheckpointWriteError, capture_rng, check_model_config,
                              load_checkpoint, load_replay, restore_rng, save_checkpoint, save_replay)
from agent.collect import (evaluate, make_envs, make_eval_env, physics_error, record_physics_error, store_step,
                           with_mask)
from agent.config import (DEFAULT_ENCODER_WEIGHTS, RETIRED, TrainConfig, check_config, resumed_config,
                          stage_config, stage_settings)
from agent.dqn import DoubleDQN, amp_bf16_warning, batch_to_torch, linear_schedule, resolve_amp_bf16
from agent.logs import Logger, Profiler
from agent.models import ModelConfig
from agent.obs import ObsEncoder, to_tensors, word_dropout

# seconds after a Ctrl-C within which another SIGINT is taken for a copy of it, not a second Ctrl-C
SIGINT_COPY_S = 1.0
FEATURE_DTYPE = np.float16  # what a replay of frozen features stores


def stage_budget(cfg: TrainConfig, stage: str) -> int:
    return {"pickup": cfg.pickup_steps, "place_slice": cfg.place_slice_steps}[stage]


def eval_splits(cfg: TrainConfig, stage: str) -> list[tuple[str, str]]:
    """(split, task group) of each evaluation of a stage: a split of the stage's task types, or
    ``pickup:<split>`` for the pickup types (how well a later stage keeps them)."""
    text = {"pickup": cfg.eval_splits_pickup, "place_slice": cfg.eval_splits_place_slice}[stage]
    out = []
    for item in (s.strip() for s in text.split(",") if s.strip()):
        group, _, split = item.rpartition(":")
        out.append((split, group or stage))
    return out


def eval_tag(split: str, group: str, stage: str) -> str:
    return split if group == stage else f"{group}_{split}"


def resolve_encoder_weights(cfg: TrainConfig, log=print) -> tuple[Path, dict]:
    """The frozen mode's encoder file, read (``agent.perception.load_encoder``): ``encoder_weights``,
    or the shipped ``weights/encoder.pt``, which is pretrained first (``PretrainConfig()``'s
    defaults, seed 1 whatever the run's seed, so that every run shares it) where it is missing. A
    given ``encoder`` other than the file's conv stack is refused, naming the file."""
    from agent.perception import PretrainConfig, load_encoder, pretrain, save_encoder

    path = Path(cfg.encoder_weights) if cfg.encoder_weights else DEFAULT_ENCODER_WEIGHTS
    if not cfg.encoder_weights and not path.is_file():
        pre = PretrainConfig()
        log(f"encoder: {path} is missing: pretraining it first (as scripts/pretrain_encoder.py --out {path} "
            f"does, seed {pre.seed}; a few minutes), then training on it")
        state, record = pretrain(pre, progress=cfg.progress, log=log)
        save_encoder(path, state, record)
    data = load_encoder(path)
    if cfg.encoder != "auto":
        load_encoder(path, encoder=cfg.encoder, features=data["features"])  # refuses another conv stack
    return path, data


class Trainer:
    """One training run: its config, learner, replay, logs and counters (module docstring).

    ``given``: the config's fields set on the command line (a resumed run takes the others from
    its checkpoint). ``profiler``: per-section wall time (``scripts/bench_train.py``)."""

    def __init__(self, cfg: TrainConfig, given: set[str] = frozenset(), profiler: Profiler | None = None,
                 log=print):
        self.log = log
        self.prof = profiler or Profiler(enabled=True)  # its section times are logged (perf/...)
        checkpoint = None
        from kitchen_mj.core import ENV_VERSION  # (kitchen_mj is imported where it is needed)

        self.env_version = ENV_VERSION  # written into every checkpoint
        if cfg.resume and not cfg.run_name:
            raise SystemExit("--resume needs --run-name (the folder under runs/ to continue)")
        if cfg.resume:
            checkpoint = load_checkpoint(Path(cfg.runs_dir) / cfg.run_name / "checkpoint.pt")
            if checkpoint.get("shipped"):
                raise SystemExit(f"--resume: {Path(cfg.runs_dir) / cfg.run_name / 'checkpoint.pt'} is shipped weights "
                                 f"(scripts/export_weights.py: no target net, optimiser or RNG state); resume "
                                 f"from the training checkpoint it came from, or evaluate it")
            trained_on = checkpoint.get("env_version", 1)  # files from before the key: version 1
            if trained_on != ENV_VERSION:
                raise SystemExit(
                    f"--resume: {Path(cfg.runs_dir) / cfg.run_name / 'checkpoint.pt'} was trained on version "
                    f"{trained_on} of the env's rewards, this code has version {ENV_VERSION} (since 2026-12-18 an "
                    f"undone subgoal takes its reward back; before, each paid once): resuming would fit one "
                    f"network to two reward schemes. Start a new run (another --run-name); the checkpoint can "
                    f"still be evaluated (the observation is the same)")
            cfg = resumed_config(cfg, {k: v for k, v in checkpoint["config"].items() if k not in RETIRED}, given)
        self.stages = check_config(cfg)
        if not cfg.run_name:
            cfg = dataclasses.replace(cfg, run_name=f"{cfg.exp_name}__{cfg.model}__{cfg.mode}__{cfg.seed}__{int(time.time())}")
        self.run_dir = Path(cfg.runs_dir) / cfg.run_name
        self.ckpt_path, self.replay_path = self.run_dir / "checkpoint.pt", self.run_dir / "replay.npz"

        # Seeding, in one place.
        random.seed(cfg.seed)
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        torch.set_num_threads(cfg.torch_threads)
        self.device = torch.device("cuda" if cfg.device == "auto" and torch.cuda.is_available() else
                                   "cpu" if cfg.device == "auto" else cfg.device)

        import kitchen_mj
        from kitchen_mj import language

        self.language = language
        vocab = language.default_vocabulary()
        self.encoder = ObsEncoder(vocab, language.MAX_TOKENS)
        encoder_state, self.encoder_info = None, None
        if cfg.mode == "frozen":
            if checkpoint is not None:  # the weights the run's replay features came from
                online = checkpoint["learner"]["online"]
                encoder_state = {k[len("encoder."):]: v for k, v in online.items() if k.startswith("encoder.")}
                self.encoder_info = checkpoint.get("encoder_weights")
                stack = checkpoint["model_config"]["encoder"]
                features = int(checkpoint["model_config"]["cnn_features"])
            else:
                path, data = resolve_encoder_weights(cfg, log)
                encoder_state = data["state_dict"]
                stack, features = data["encoder"], int(data["features"])
                self.encoder_info = {"path": str(path), "digest": data["digest"],
                                     "method": data["record"]["config"]["method"],
                                     "seed": data["record"]["config"]["seed"]}
                log(f"encoder: frozen, {stack} conv stack with {features} features from {path} "
                    f"({data['record']['config']['method']}, digest {data['digest']})")
            cfg = dataclasses.replace(cfg, encoder=stack)
        else:
            features = ModelConfig.cnn_features
            if cfg.encoder == "auto":
                cfg = dataclasses.replace(cfg, encoder="nature")
        self.cfg = cfg
        self.model_cfg = ModelConfig(name=cfg.model, num_objects=kitchen_mj.NUM_OBJECTS, vocab_size=len(vocab),
                                     encoder=cfg.encoder, text_encoder=cfg.text_encoder, cnn_features=features)
        self.learner = DoubleDQN(self.model_cfg, lr=cfg.learning_rate, adam_eps=cfg.adam_eps,
                                 max_grad_norm=cfg.max_grad_norm, target_update_period=cfg.target_update_period,
                                 tau=cfg.tau, device=self.device, amp_bf16=resolve_amp_bf16(cfg.amp_bf16, self.device),
                                 average_horizon=cfg.average_horizon, encoder_state=encoder_state,
                                 grounding_weight=cfg.grounding_loss)
        warning = amp_bf16_warning(cfg.amp_bf16, self.device) if cfg.mode == "end_to_end" else None
        if warning:
            print(f"warning: {warning}", file=sys.stderr)
        store = dict(obs_key="features", obs_shape=self.learner.online.feature_shape(), obs_dtype=FEATURE_DTYPE) \
            if self.learner.frozen else {}
        self.rb = rb = ReplayBufferFor(cfg, kitchen_mj, language, store)
        # stage_evaluated: the current stage's final evaluation is done (checkpoints from before the
        # counter read as True, as those runs did)
        self.counters = {"env_steps": 0, "updates": 0, "episodes": 0, "stage": 0, "stage_steps": 0,
                         "updates_due": 0.0, "physics_errors": 0, "stage_evaluated": False}
        self.epsilon = cfg.start_e
        if checkpoint is not None:
            checkpoint["model_config"].setdefault("text_encoder", "gru")  # files from before the option
            check_model_config(checkpoint, {
                "name": self.model_cfg.name, "encoder": self.model_cfg.encoder,
                "text_encoder": self.model_cfg.text_encoder, "num_objects": self.model_cfg.num_objects,
                "vocab_size": self.model_cfg.vocab_size}, self.ckpt_path)
            self.learner.load_state_dict(checkpoint["learner"])
            if "optimizer" not in checkpoint["learner"]:
                log(f"optimizer: fresh ({self.ckpt_path} holds no optimizer state: a stage's end, branched from)")
            self.counters.update({"stage_evaluated": True, **checkpoint["counters"]})
            self.epsilon = float(checkpoint["epsilon"])
            restore_rng(checkpoint["rng"], self.rng)
            if cfg.save_replay:
                for path in (self.replay_path, self.replay_path.with_name(self.replay_path.name + ".prev")):
                    try:
                        load_replay(path, rb, expect_meta={"env_steps": self.counters["env_steps"]})
                        log(f"replay: {len(rb)} transitions from {path}")
                        break
                    except CheckpointError as e:
                        log(f"replay not restored: {e}")
                else:
                    log("replay: starting empty (it refills before updates resume)")
            c = self.counters
            log(f"resumed from {self.ckpt_path}: env_steps={c['env_steps']} updates={c['updates']} "
                f"episodes={c['episodes']} stage={self.stages[c['stage']]} stage_steps={c['stage_steps']}")
        # The machine of each start and resume (a run resumed elsewhere trains on with another CPU,
        # and --amp-bf16 auto may then resolve otherwise), and the transitions its replay began with
        # (0 on a resume without the replay: that part learned from a refilled buffer); kept in every
        # checkpoint.
        self.machines = list((checkpoint or {}).get("machines", []))
        self.machines.append({"env_steps": self.counters["env_steps"], **machine.record(), "device": str(self.device),
                              "amp_bf16": self.learner.amp_bf16, "replay": len(rb)})
        recent = (checkpoint or {}).get("recent", {})
        # The last 100 training episodes, for charts/success_rate; a resumed run carries them on.
        self.recent_returns = deque((float(r) for r in recent.get("returns", ())), maxlen=100)
        self.recent_success = deque((bool(x) for x in recent.get("success", ())), maxlen=100)
        self.samples = int((checkpoint or {}).get("counters", {}).get("samples", self.counters["updates"] * cfg.batch_size))
        self.last_checkpoint = self.counters["env_steps"] if checkpoint is not None else None
        self.resumed = checkpoint is not None
        self.logger: Logger | None = None
        self.eval_results: dict[str, float] = {}
        self.obs_b = None  # the observations the envs returned last, not yet stored (a stage in progress)
        self.interrupted = False

    # ----------------------------------------------------------------- inputs
    def model_inputs(self, obs: dict, info: dict) -> dict:
        """A vector env's observations as the replay stores and the learner acts on them: tokens,
        objects, subgoals, the env's action mask, and the frames, or with a frozen encoder their
        features (computed here, once per frame)."""
        obs_b = with_mask(self.encoder(obs), info, self.cfg.env_mask)
        obs_b["subgoal_objects"] = subgoal_labels(info["task"])  # for the grounding loss; the nets never read it
        if self.learner.frozen:
            with self.prof.section("features"):
                rgb = torch.from_numpy(obs_b.pop("rgb")).to(self.device)
                obs_b["features"] = self.learner.image_features(rgb).cpu().numpy().astype(FEATURE_DTYPE)
        return obs_b

    # ------------------------------------------------------------------- saving
    def save(self, pending_obs) -> str | None:
        """Write the replay (with ``save_replay``), then the checkpoint. A file that cannot be
        written (a full disk, say) leaves the one it would replace as it was; the checkpoint is
        still tried when the replay fails. Returns what failed, and what is kept, or None."""
        cfg, c = self.cfg, self.counters
        c["updates"] = self.learner.updates
        c["samples"] = self.samples
        failed = []
        if cfg.save_replay:
            try:
                save_replay(self.replay_path, self.rb, pending_obs, meta={"env_steps": c["env_steps"]})
            except CheckpointWriteError as err:
                failed.append(f"{err} (a run resumed without its replay refills the buffer first)")
        try:
            save_checkpoint(self.ckpt_path, {
                "learner": self.learner.state_dict(), "counters": dict(c), "epsilon": self.epsilon,
                "rng": capture_rng(self.rng), "config": dataclasses.asdict(cfg),
                "model_config": dataclasses.asdict(self.model_cfg),
                "recent": {"returns": [float(r) for r in self.recent_returns],
                           "success": [bool(x) for x in self.recent_success]},
                "machines": self.machines, "encoder_weights": self.encoder_info,
                "env_version": self.env_version,
            })
            self.last_checkpoint = c["env_steps"]
        except CheckpointWriteError as err:
            kept = f"its last complete checkpoint is at {self.last_checkpoint} env steps" \
                if self.last_checkpoint is not None else "this run has no checkpoint yet"
            failed.append(f"{err} ({kept})")
        if not failed:
            return None
        try:
            free = f"{shutil.disk_usage(self.run_dir).free / 1e9:.1f} GB"
        except OSError as err:
            free = f"unknown ({err})"
        return "; ".join(failed) + f"; free space on the disk of {self.run_dir}: {free}"

    def _stage_done(self) -> bool:
        return self.counters["stage_steps"] >= stage_budget(self.cfg, self.stages[self.counters["stage"]])

    # --------------------------------------------------------------- training
    def train(self, max_env_steps: int | None = None) -> dict:
        """Train to the end of the curriculum's budgets, or for ``max_env_steps`` more env steps
        (then save and return, resumable: call again, or ``--resume``), or until a Ctrl-C
        (SIGINT: save, then return). Returns a summary of the run so far."""
        cfg = self.cfg
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if self.logger is None:
            self.logger = Logger(self.run_dir, cfg, resume_step=self.counters["env_steps"] if self.resumed else None)
        self.interrupted = False
        first_sigint = [0.0]

        def on_sigint(signum, frame):
            if self.interrupted:
                # a second Ctrl-C stops at once; a copy of the first (a Ctrl-C reaches table3.py or
                # bench_learning.py and this run together, and the parent passes it on) does not
                if time.monotonic() - first_sigint[0] > SIGINT_COPY_S:
                    raise KeyboardInterrupt
                return
            self.interrupted, first_sigint[0] = True, time.monotonic()
            print("\nCtrl-C: saving a checkpoint, then exiting (Ctrl-C again to abort)", file=sys.stderr)

        main_thread = threading.current_thread() is threading.main_thread()
        old_handler = signal.signal(signal.SIGINT, on_sigint) if main_thread else None
        start_time = time.time()
        start_steps, start_updates, start_samples = self.counters["env_steps"], self.learner.updates, self.samples
        stop_at = None if max_env_steps is None else start_steps + int(max_env_steps)
        try:
            self._loop(stop_at)
        finally:
            if main_thread:
                if self.interrupted:  # a copy of the Ctrl-C still on its way is not taken for a second one
                    time.sleep(max(0.0, first_sigint[0] + SIGINT_COPY_S - time.monotonic()))
                signal.signal(signal.SIGINT, old_handler)
        problem = self.save(self.obs_b)
        self.logger.flush()
        if problem:  # the caller prints it and exits with status 1
            raise CheckpointWriteError(f"the final save of run {cfg.run_name!r} failed: {problem}")
        wall = time.time() - start_time
        c = self.counters
        finished = self._stage_done() and c["stage_evaluated"] and c["stage"] == len(self.stages) - 1
        summary = {
            "run_name": cfg.run_name, "mode": cfg.mode, "env_steps": c["env_steps"], "updates": self.learner.updates,
            "samples": self.samples, "episodes": c["episodes"], "stage": c["stage"], "interrupted": self.interrupted,
            "finished": finished, "physics_errors": c["physics_errors"],
            "success_rate_recent": float(np.mean(self.recent_success)) if self.recent_success else float("nan"),
            "sps": (c["env_steps"] - start_steps) / max(wall, 1e-9),
            "ups": (self.learner.updates - start_updates) / max(wall, 1e-9),
            "samples_per_s": (self.samples - start_samples) / max(wall, 1e-9),
            "eval": dict(self.eval_results), "wall_s": wall, "checkpoint": str(self.ckpt_path),
        }
        return summary

    def close(self) -> None:
        if self.logger is not None:
            self.logger.close()
            self.logger = None

    def _loop(self, stop_at: int | None) -> None:
        cfg, c, rb, learner, prof, logger = self.cfg, self.counters, self.rb, self.learner, self.prof, self.logger
        stages = self.stages
        total_budget = sum(stage_budget(cfg, s) for s in stages)
        done_before = sum(stage_budget(cfg, s) for s in stages[:c["stage"]]) + c["stage_steps"]
        bar = tqdm(total=total_budget, initial=min(done_before, total_budget), disable=not cfg.progress,
                   dynamic_ncols=True, unit="step", smoothing=0.05)
        speed = deque(maxlen=64)  # (time, env_steps, updates)
        shares_from = (time.perf_counter(), dict(prof.totals))  # perf/<section>: shares of the wall time since
        last_losses: dict[str, float] = {}
        start_time = time.time()
        start_steps, start_updates = c["env_steps"], learner.updates
        last_eval_step = [-1]
        learn_after = max(cfg.learning_starts, 2 * (cfg.n_step + 1) * cfg.num_envs)  # transitions before updates
        device = self.device
        background = BackgroundUpdates(learner) if cfg.background_update else None

        def joined() -> None:
            """The update on its way (background_update) done and its weights the actor's: before
            anything reads the networks or the counters (an evaluation, a save, a stage's end)."""
            nonlocal last_losses
            if background is not None:
                with prof.section("update"):
                    last_losses = background.join() or last_losses

        def stopped() -> bool:
            return self.interrupted or (stop_at is not None and c["env_steps"] >= stop_at)

        # A stage's counters stay at its budget until the next stage starts, so a finished run can
        # be resumed with a larger budget. A stage ends with its evaluation: one that a run stopped
        # before (Ctrl-C at the stage's last step, or a resume with a smaller budget) runs on resume.
        try:
            while not stopped():
                if self._stage_done() and c["stage_evaluated"]:
                    if c["stage"] == len(stages) - 1:
                        break
                    c["stage"] += 1
                    c["stage_steps"] = 0
                    c["stage_evaluated"] = False
                    if cfg.reset_replay_each_stage:
                        rb.clear()
                stage = stages[c["stage"]]
                scfg = stage_config(cfg, stage)  # with what --<stage>-settings gives
                joined()
                learner.grounding_weight = scfg.grounding_loss
                budget = stage_budget(cfg, stage)
                stage_start_e = cfg.start_e if c["stage"] == 0 else cfg.finetune_start_e
                training = not self._stage_done()  # False: only the finished stage's evaluation is left
                eval_envs: dict = {}
                if training:
                    own = stage_settings(cfg, stage)  # what scfg took from --<stage>-settings
                    if own:
                        self.log(f"stage {stage}: " + ", ".join(f"{k}={v:g}" for k, v in own.items()) +
                                 f" (--{stage.replace('_', '-')}-settings; the rest as the run's)")
                    if c["stage_steps"] == 0:  # where this stage's rows begin, for plot_learning.py --last-stage
                        logger.scalar("charts/stage_start", c["stage"], c["env_steps"])
                    c["stage_evaluated"] = False
                    self.epsilon = linear_schedule(stage_start_e, cfg.end_e, int(cfg.exploration_fraction * budget),
                                                   c["stage_steps"])
                    groups = self._start_groups(stage, scfg)
                def run_eval() -> bool:
                    """Evaluates the stage's splits at this env step, once; whether that evaluation is
                    complete (False when Ctrl-C stopped it)."""
                    if cfg.eval_episodes <= 0 or last_eval_step[0] == c["env_steps"]:
                        return True
                    joined()
                    with prof.section("eval"):
                        return _evaluate()

                def _evaluate() -> bool:
                    for split, group in eval_splits(cfg, stage):
                        key = (split, group)
                        if key not in eval_envs:
                            eval_envs[key] = make_eval_env(cfg, split, group)
                        tag = eval_tag(split, group, stage)
                        for averaged in (False, True) if learner.averaged is not None else (False,):
                            res = evaluate(learner, self.encoder, eval_envs[key], cfg.eval_episodes, cfg.eval_epsilon,
                                           seed=10_000_019 + 1000 * c["stage"], stop=lambda: self.interrupted,
                                           use_mask=cfg.env_mask, averaged=averaged)
                            if res["episodes"] < cfg.eval_episodes:
                                return False
                            kind = "eval_averaged" if averaged else "eval"
                            self.eval_results[f"{stage}/{tag}" + ("/averaged" if averaged else "")] = res["success_rate"]
                            logger.scalar(f"{kind}/{tag}/success_rate", res["success_rate"], c["env_steps"])
                            logger.scalar(f"{kind}/{tag}/episode_return", res["episode_return"], c["env_steps"])
                    logger.flush()
                    last_eval_step[0] = c["env_steps"]
                    return True

                # The envs step in their processes while the learner stores what they returned last,
                # acts on it and updates (EnvGroup keeps what the loop needs of them).
                k = 0
                while training and c["stage_steps"] < budget and not stopped():
                    g = groups[k]
                    k = (k + 1) % len(groups)
                    with prof.section("env"):
                        next_obs, reward, terminated, truncated, info = g.wait()
                    with prof.section("replay_add"):
                        store_step(rb, g.obs_b, g.actions, reward, terminated, truncated, info, envs=g.rings)
                    g.obs_b, g.info = self.model_inputs(next_obs, info), info

                    # Episode bookkeeping; the step after a done was an autoreset step, not a real one.
                    real = ~g.autoreset
                    n_real = int(real.sum())
                    g.ep_return += np.where(real, reward, 0.0)
                    g.ep_length += real
                    for i in np.flatnonzero((terminated | truncated) & real):
                        self._episode_end(info, i, g.ep_return[i], g.ep_length[i], env=int(g.rings[i]))
                        g.ep_return[i], g.ep_length[i] = 0.0, 0
                    g.autoreset = terminated | truncated

                    prev_steps = c["env_steps"]
                    c["env_steps"] += n_real
                    c["stage_steps"] += n_real
                    if len(rb) >= learn_after:
                        c["updates_due"] += n_real * scfg.replay_ratio
                    else:  # e.g. resumed without its replay, or a stage emptied it
                        c["updates_due"] = 0.0
                    self.epsilon = epsilon = linear_schedule(stage_start_e, cfg.end_e,
                                                             int(cfg.exploration_fraction * budget), c["stage_steps"])
                    if c["stage_steps"] < budget:  # the group's next step, stepping while the learner updates
                        self._act(g, epsilon)
                    n_updates = int(c["updates_due"])
                    c["updates_due"] -= n_updates
                    for _ in range(n_updates):
                        with prof.section("sample"):
                            sample = rb.sample(scfg.batch_size, self.rng)
                            word_dropout(sample, scfg.word_dropout, self.rng, unk=self.language.UNK,
                                         pad=self.language.PAD)
                            batch = batch_to_torch(sample, device)
                        with prof.section("update"):  # with background_update: the wait for the one before
                            if background is None:
                                last_losses = learner.update(batch)
                            else:
                                last_losses = background.submit(batch) or last_losses
                        self.samples += scfg.batch_size
                    bar.update(n_real)
                    prof.tick(c["env_steps"], learner.updates, self.samples)

                    step = c["env_steps"]
                    if step // cfg.log_every != prev_steps // cfg.log_every:
                        now = time.time()
                        speed.append((now, step, learner.updates))
                        t0, s0, u0 = speed[0] if len(speed) > 1 else (start_time, start_steps, start_updates)
                        sps = (step - s0) / max(now - t0, 1e-9)
                        ups = (learner.updates - u0) / max(now - t0, 1e-9)
                        logger.scalar("charts/epsilon", epsilon, step)
                        logger.scalar("charts/sps", sps, step)
                        logger.scalar("charts/updates_per_second", ups, step)
                        logger.scalar("charts/samples_per_second", ups * scfg.batch_size, step)
                        logger.scalar("charts/stage", c["stage"], step)
                        t_now, since = time.perf_counter(), shares_from
                        for name, total in prof.totals.items():
                            logger.scalar(f"perf/{name}", (total - since[1].get(name, 0.0)) / max(t_now - since[0], 1e-9),
                                          step)
                        shares_from = (t_now, dict(prof.totals))
                        logger.scalar("charts/replay_instructions", len(rb.token_table), step)  # distinct ones stored
                        if self.recent_success:
                            logger.scalar("charts/success_rate", float(np.mean(self.recent_success)), step)
                            logger.scalar("charts/mean_episode_return", float(np.mean(self.recent_returns)), step)
                        if last_losses:
                            logger.scalar("losses/td_loss", last_losses["td_loss"], step)
                            logger.scalar("losses/q_mean", last_losses["q_mean"], step)
                            logger.scalar("losses/grad_norm", last_losses["grad_norm"], step)
                            if "grounding_loss" in last_losses:
                                logger.scalar("losses/grounding_loss", last_losses["grounding_loss"], step)
                        rr = self.recent_returns
                        bar.set_postfix_str(
                            f"{stage} sps={sps:.0f} ups={ups:.1f} eps={epsilon:.2f} "
                            f"ret={np.mean(rr) if rr else float('nan'):.2f} "
                            f"succ={np.mean(self.recent_success) if self.recent_success else float('nan'):.2f}",
                            refresh=False)
                        logger.flush()
                    if cfg.eval_every > 0 and step // cfg.eval_every != prev_steps // cfg.eval_every:
                        run_eval()
                    if cfg.save_every > 0 and step // cfg.save_every != prev_steps // cfg.save_every:
                        joined()
                        self.obs_b = self._pending(groups)
                        with prof.section("save"):
                            problem = self.save(self.obs_b)
                        if problem:  # the run goes on: room may be made before the next save
                            tqdm.write(f"warning: at env step {step}: {problem}. Training goes on; the next save "
                                       f"(every {cfg.save_every} env steps, and at the end) tries again.",
                                       file=sys.stderr)

                joined()
                if training:
                    self.obs_b = self._pending(groups)
                    for g in groups:  # a step still on its way is not stored: the streams end before it
                        g.close()
                if not self.interrupted and (self._stage_done() or not training):  # the stage is finished
                    c["stage_evaluated"] = run_eval()
                    if c["stage_evaluated"] and c["stage"] < len(stages) - 1:
                        self._keep_stage_end(stage)
                    if training and c["stage"] < len(stages) - 1:
                        rb.cut(self.obs_b)  # the next stage's envs start fresh streams
                        self.obs_b = None
                for env in eval_envs.values():
                    env.close()
        finally:
            if background is not None:
                background.close()  # an update still on its way finishes before the final save
            bar.close()

    # ------------------------------------------------------------------ env groups
    def _start_groups(self, stage: str, scfg: TrainConfig) -> list["EnvGroup"]:
        """The stage's training envs, reset, their first step on its way. (One group of envs: two
        groups stepping in turn, so that one steps while the learner works on the other's step,
        ran no faster here, 254 against 264 env steps/s: the learner's acting and feature passes
        cost per call, and there were twice as many calls; docs/speed.md.)"""
        envs = make_envs(scfg, stage)  # with the stage's own wrappers' settings (stage_config)
        obs, info = envs.reset(seed=int(self.rng.integers(2**31 - 1)))
        if not all(str(text).strip() for text in obs["instruction"]):
            raise RuntimeError(f"the vector env returned a blank instruction: {obs['instruction']!r}")
        g = EnvGroup(envs, np.arange(self.cfg.num_envs), self.cfg.overlap and hasattr(envs, "step_async"))
        g.obs_b, g.info = self.model_inputs(obs, info), info
        self._act(g, self.epsilon)
        return [g]

    def _act(self, g: "EnvGroup", epsilon: float) -> None:
        """Choose a group's next actions and, with overlap, send them (its envs step meanwhile)."""
        with self.prof.section("act"):
            env_mask = g.info.get("action_mask") if self.cfg.explore_mask == "env" else None
            g.actions = self.learner.act(to_tensors(g.obs_b, self.device), epsilon, self.rng, env_mask)
        if g.overlap:
            with self.prof.section("env"):
                g.envs.step_async(g.actions)
                g.in_flight = True

    @staticmethod
    def _pending(groups: list["EnvGroup"]) -> dict:
        """The observations each env returned last and that are not stored yet, in stream order (a
        save's pending observations, a cut's bootstrap ones)."""
        return {k: np.concatenate([g.obs_b[k] for g in groups]) for k in groups[0].obs_b}

    def _keep_stage_end(self, stage: str) -> None:
        """The networks at the end of a stage that another follows, as ``checkpoint_<stage>.pt``
        (what ``scripts/evaluate.py`` reads; no replay): the pickups' level before the place/slice
        stage, against which forgetting is measured."""
        path = self.run_dir / f"checkpoint_{stage}.pt"
        if path.exists():
            return
        c = self.counters
        try:
            save_checkpoint(path, {
                "learner": {k: v for k, v in self.learner.state_dict().items() if k != "optimizer"},
                "counters": dict(c, updates=self.learner.updates, samples=self.samples), "epsilon": self.epsilon,
                "rng": capture_rng(self.rng), "config": dataclasses.asdict(self.cfg),
                "model_config": dataclasses.asdict(self.model_cfg), "machines": self.machines,
                "encoder_weights": self.encoder_info, "env_version": self.env_version})
        except CheckpointWriteError as err:
            tqdm.write(f"warning: the networks at the end of stage {stage} were not kept: {err}", file=sys.stderr)

    def _episode_end(self, info: dict, i: int, ret: float, length: int, env: int) -> None:
        c, logger = self.counters, self.logger
        success = bool(info["success"][i]) if "success" in info else False
        self.recent_returns.append(ret)
        self.recent_success.append(success)
        c["episodes"] += 1
        logger.scalar("charts/episode_return", ret, c["env_steps"])
        logger.scalar("charts/episode_length", length, c["env_steps"])
        logger.scalar("charts/success", float(success), c["env_steps"])
        error = physics_error(info, i)
        if error:  # the env ended the episode (truncated) on a MuJoCo warning or NaN
            c["physics_errors"] += 1
            logger.scalar("charts/physics_errors", c["physics_errors"], c["env_steps"])
            jsonl = self.run_dir / "physics_errors.jsonl"
            record_physics_error(jsonl, c["env_steps"], info, i)
            if c["physics_errors"] <= 10:
                tqdm.write(f"physics error at env step {c['env_steps']} (env {env}, episode ended): "
                           f"{error}; replay: scripts/replay_episode.py {jsonl}")


class BackgroundUpdates:
    """Gradient updates in a thread of their own (``background_update``), one at a time: each is
    submitted after the learner has acted and runs until the next is submitted (or ``join``), while
    the main thread waits for the envs, stores their step, computes features and acts. Torch lets go
    of the GIL inside its operations, so the two threads overlap. Acting reads the learner's actor
    copy (``DoubleDQN.keep_actor``), which each join refreshes: the actions come from the weights as
    of the update before, whatever the threads' speeds, so a run's results do not depend on them."""

    def __init__(self, learner: DoubleDQN):
        from concurrent.futures import ThreadPoolExecutor

        self.learner = learner
        learner.keep_actor()
        learner.refresh_actor()
        # OpenMP's thread count is per calling thread: the worker takes the learner's
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="update", initializer=torch.set_num_threads,
                                       initargs=(torch.get_num_threads(),))
        self.pending = None

    def submit(self, batch: dict) -> dict | None:
        """Start an update on ``batch`` after the one on its way; that one's losses, or None."""
        losses = self.join()
        self.pending = self.pool.submit(self.learner.update, batch)
        return losses

    def join(self) -> dict | None:
        """Wait for the update on its way (its error is raised here); its losses, or None."""
        if self.pending is None:
            return None
        pending, self.pending = self.pending, None
        losses = pending.result()
        self.learner.refresh_actor()
        return losses

    def close(self) -> None:
        try:
            self.join()
        finally:
            self.pool.shutdown(wait=True)


class EnvGroup:
    """The training envs (one vector env) with what the loop keeps of them: their streams in the
    replay (``rings``), their last observations and info, the actions on their way, and their
    episodes' bookkeeping."""

    def __init__(self, envs, rings: np.ndarray, overlap: bool):
        self.envs, self.rings, self.overlap = envs, rings, overlap
        n = len(rings)
        self.obs_b: dict = {}
        self.info: dict = {}
        self.actions = None
        self.in_flight = False  # a step sent (step_async) and not yet waited for
        self.autoreset = np.zeros(n, bool)
        self.ep_return = np.zeros(n)
        self.ep_length = np.zeros(n, np.int64)

    def wait(self):
        """The group's step: the one on its way (overlap), or this one, now."""
        if self.overlap:
            self.in_flight = False
            return self.envs.step_wait()
        return self.envs.step(self.actions)

    def close(self) -> None:
        if self.in_flight:
            self.wait()  # the step on its way, dropped
        self.envs.close()


def ReplayBufferFor(cfg: TrainConfig, kitchen_mj, language, store: dict):
    """The run's replay buffer: one ring per env, frames or frozen features (``store``)."""
    from agent.replay import ReplayBuffer

    return ReplayBuffer(cfg.buffer_size, cfg.num_envs, max_objects=kitchen_mj.MAX_VISIBLE,
                        max_tokens=language.MAX_TOKENS, n_step=cfg.n_step, gamma=cfg.gamma,
                        num_actions=kitchen_mj.NUM_ACTIONS if cfg.env_mask else 0,
                        label_width=subgoal_label_width(), **store)


@functools.cache
def subgoal_label_width() -> int:
    """Subgoal labels per instruction for the grounding loss: the most subgoals of a task type."""
    from kitchen_mj import tasks

    return max(t.num_subgoals for t in tasks.TASKS)


@functools.cache
def _subgoal_rows() -> dict[str, np.ndarray]:
    """Each task type's subgoal object ids, in order, 0-padded to ``subgoal_label_width()``."""
    from kitchen_mj import tasks, world

    width = subgoal_label_width()
    return {t.name: np.asarray([world.OBJECT_IDS[obj] for _, obj in t.subgoals] + [0] * (width - t.num_subgoals),
                               np.int16) for t in tasks.TASKS}


def subgoal_labels(task_names) -> np.ndarray:
    """(B, W) int16: the object id of each subgoal of each named task, in order, 0 past its last
    (pickup apple: [apple, 0]; slice bread with knife: [knife, bread]; W: the most subgoals of a task
    type), what the replay keeps per instruction for the grounding loss."""
    rows = _subgoal_rows()
    return np.stack([rows[str(t)] for t in np.asarray(task_names, dtype=object).reshape(-1)])


def summary_line(summary: dict) -> str:
    evals = " ".join(f"{k}={v:.2f}" for k, v in summary["eval"].items())
    how = "interrupted" if summary["interrupted"] else ("done" if summary["finished"] else "paused")
    return (f"{how}: run={summary['run_name']} env_steps={summary['env_steps']} "
            f"updates={summary['updates']} episodes={summary['episodes']} physics_errors={summary['physics_errors']} "
            f"train_success(last 100)={summary['success_rate_recent']:.2f} {evals} "
            f"sps={summary['sps']:.1f} ups={summary['ups']:.1f} samples/s={summary['samples_per_s']:.0f} "
            f"wall={summary['wall_s']:.0f}s mode={summary['mode']} checkpoint={summary['checkpoint']}")
