"""Train a kitchen_mj agent with Double DQN along the paper's curriculum.

    MUJOCO_GL=egl python scripts/train.py                        # pickup, then place/slice
    MUJOCO_GL=egl python scripts/train.py --curriculum place_slice   # from scratch, for comparison
    MUJOCO_GL=egl python scripts/train.py --resume --run-name NAME   # continue runs/NAME

Stages: "pickup" pre-trains on the 10 pickup task types (train descriptions), "place_slice"
fine-tunes on the seen place and slice types (Table 2). Every ``--eval-every`` env steps the
greedy policy is evaluated: training and unseen descriptions in the pickup stage, and
unseen descriptions, obj_obj and task_obj in the place/slice stage; the online net's
(``eval/...``), and the moving average of its weights' (``eval_averaged/...``,
``--average-horizon``), which scored higher. Logs go to
``runs/<run_name>/`` (TensorBoard events and ``metrics.csv``: step, tag, value, wall time),
checkpoints to ``runs/<run_name>/checkpoint.pt`` (+ ``replay.npz``). Ctrl-C saves and exits.
"""

from __future__ import annotations

import io
import os

# Read by MuJoCo / Mesa when the GL library loads, so set before anything imports them; the
# AsyncVectorEnv workers inherit both. LP_NUM_THREADS=0 renders inline (faster at 84x84).
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import argparse
import ast
import csv
import dataclasses
import functools
import inspect
import json
import multiprocessing
import random
import shutil
import signal
import sys
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

# Running the script by path puts scripts/ on sys.path, not the repository root.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent import machine  # noqa: E402
from agent.checkpoint import (CheckpointError, CheckpointWriteError, atomic_write, capture_rng,  # noqa: E402
                              check_model_config, load_checkpoint, load_replay, restore_rng, save_checkpoint, save_replay)
from agent.dqn import DoubleDQN, amp_bf16_warning, batch_to_torch, linear_schedule, resolve_amp_bf16  # noqa: E402
from agent.models import ENCODERS, MODEL_NAMES, TEXT_ENCODERS, ModelConfig  # noqa: E402
from agent.obs import ObsEncoder, to_tensors, word_dropout  # noqa: E402
from agent.replay import ReplayBuffer  # noqa: E402

ENV_ID = "kitchen_mj/Kitchen-v0"
STAGES = ("pickup", "place_slice")
# seconds after a Ctrl-C within which another SIGINT is taken for a copy of it, not a second Ctrl-C
SIGINT_COPY_S = 1.0


@dataclass
class Args:
    exp_name: str = "ddqn"
    """experiment name, the prefix of the default run name"""
    run_name: str = ""
    """folder under runs/ (default: <exp_name>__<model>__<encoder>__<seed>__<unix time>); needed with --resume"""
    runs_dir: str = "runs"
    """parent folder of the run folders"""
    seed: int = 1
    """seed of python, numpy and torch RNGs and of the envs"""
    torch_threads: int = 2
    """torch.set_num_threads for the learner process"""
    device: str = "cpu"
    """torch device: cpu, cuda, or auto"""
    resume: bool = False
    """continue runs/<run_name>/checkpoint.pt with its counters, stage, RNGs (and replay.npz)"""

    # the network
    model: str = "ours"
    """Q-network: ours | no_cross_modal | full | rnn | gated_attention"""
    encoder: str = "nature"
    """image encoder: nature (the paper's, 1.7M parameters) | small (CPU-friendly)"""
    text_encoder: str = "bigru"
    """instruction encoder: bigru (a second GRU reads it backwards; states summed; held-out descriptions generalise better, see the README) | gru (the paper's)"""
    amp_bf16: str = "auto"
    """the image encoders in bfloat16 inside updates (heads and acting stay float32): on | off | auto (on for a CPU with AMX bf16)"""

    # curriculum and envs
    curriculum: str = "pickup,place_slice"
    """comma-separated stages, run in order: pickup, place_slice"""
    pickup_steps: int = 500_000
    """env-step budget of the pickup stage"""
    place_slice_steps: int = 1_000_000
    """env-step budget of the place/slice stage"""
    num_envs: int = 4
    """parallel envs for collection (4 ran ~10 % more env steps/s than 2 here with the Nature CNN; see the README)"""
    vector: str = "async"
    """async (one spawned process per env) | sync (in-process; for --num-envs 1 or debugging)"""
    overlap: bool = True
    """with --vector async, step the envs in their processes while the learner updates (off: step, then update)"""
    update_thread: bool = False
    """run each env step's updates in a second thread of the learner, beside the env step, the replay writes and the episode bookkeeping (the same results as without: acting waits for them); slower on this 2-core machine (see the README)"""
    max_steps: int = 0
    """episode time limit in env steps (0: the env's default)"""

    # Double DQN
    buffer_size: int = 100_000
    """replay capacity in transitions (~21 KB each: 100k = 2.1 GB)"""
    learning_rate: float = 2.5e-4
    """Adam learning rate (2.5e-4 learned the pickup stage about twice as fast as 1e-4 here)"""
    adam_eps: float = 1.5e-4
    """Adam epsilon"""
    gamma: float = 0.99
    """discount factor"""
    n_step: int = 3
    """n-step returns (1: the plain Double-DQN target)"""
    batch_size: int = 32
    """transitions per gradient update"""
    replay_ratio: float = 0.25
    """gradient updates per env step (0.25: one update per 4 env steps)"""
    update_burst: int = 1
    """run the updates that are due in bursts of this many, back to back (the replay ratio holds on average); no gain measurable above this machine's noise so far"""
    learning_starts: int = 10_000
    """transitions in the replay buffer before updates start"""
    target_update_period: int = 1000
    """updates between hard copies of the online net into the target net"""
    tau: float = 1.0
    """target update: 1.0 hard copies every target_update_period updates; < 1 Polyak averaging every update"""
    max_grad_norm: float = 10.0
    """global gradient-norm clip (0 disables)"""
    average_horizon: int = 2000
    """also keep a moving average of the online weights over about this many updates (0: none), saved in checkpoints and evaluated beside the online net (eval_averaged/...; scripts/evaluate.py --weights averaged); acting and targets never use it. Greedy, it scored well above the online net here (see the README)"""
    start_e: float = 1.0
    """epsilon at the start of the first stage"""
    finetune_start_e: float = 0.5
    """epsilon at the start of a later stage (the agent is pre-trained)"""
    end_e: float = 0.05
    """final epsilon of each stage"""
    exploration_fraction: float = 0.1
    """fraction of a stage's budget over which epsilon anneals linearly"""
    env_mask: bool = True
    """act (greedy and random) and take the Double-DQN target's argmax only over actions the env's info["action_mask"] allows (stored in the replay, 27 B per transition)"""
    explore_mask: str = "objects"
    """random actions drawn from, with --env-mask false: objects (navigation + interactions on the objects in view) | env (the env's info["action_mask"]: what can succeed now); with --env-mask true (the default) both draw from the env's mask"""
    word_dropout: float = 0.0
    """probability of replacing each word of a sampled instruction with <unk> in updates (trains the <unk> embedding that held-out words map to; 0.2 was the default before --name-swap, which it hurts: see the README)"""
    name_swap: float = 0.8
    """probability that a pickup training episode is described by another pickup task's training description with its object renamed to this task's (kitchen_mj.envs.PickupNameSwap; 0: off). Only training envs of a stage with pickup tasks, never evaluation. In 60-minute pickup runs it raised held-out descriptions from 0.51 to 0.87 (seed 1) and from 0.79 to 0.87 (seed 2; see the README)"""
    reset_replay_each_stage: bool = False
    """empty the replay buffer when a new stage starts (default: keep the earlier stage's data)"""

    # evaluation, logging, checkpoints
    eval_every: int = 50_000
    """env steps between greedy evaluations (0: only at the end of each stage)"""
    eval_episodes: int = 20
    """episodes per evaluation split (0: no evaluation)"""
    eval_epsilon: float = 0.0
    """epsilon of the evaluation policy (0: greedy)"""
    eval_splits_pickup: str = "train,unseen_desc"
    """splits evaluated in the pickup stage (train: its training descriptions)"""
    eval_splits_place_slice: str = "unseen_desc,obj_obj,task_obj"
    """held-out splits evaluated in the place/slice stage"""
    log_every: int = 1000
    """env steps between scalar logs of losses, epsilon and speed"""
    save_every: int = 100_000
    """env steps between checkpoints (0: only at the end and on Ctrl-C)"""
    save_replay: bool = True
    """also save the replay buffer (runs/<run>/replay.npz, ~2.1 GB per 100k transitions)"""
    progress: bool = True
    """show a tqdm progress bar"""


# ------------------------------------------------------------------ arguments
def _field_docs(cls) -> dict[str, str]:
    """The docstring under each dataclass field, read from the source (as tyro does)."""
    body = ast.parse(inspect.getsource(cls)).body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant):
            docs[node.target.id] = str(nxt.value.value)
    return docs


def _str2bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def build_parser() -> argparse.ArgumentParser:
    """An argparse parser with one flag per Args field (defaults suppressed, to tell given flags)."""
    # allow_abbrev=False: a shortened flag (--mod) is refused, not read as the one it begins
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    docs = _field_docs(Args)
    defaults = Args()
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        text = f"{docs.get(f.name, '')} (default: {default})".replace("%", "%%")  # argparse %-formats help
        kwargs = dict(default=argparse.SUPPRESS, help=text)
        if isinstance(default, bool):
            parser.add_argument(flag, type=_str2bool, nargs="?", const=True, metavar="BOOL", **kwargs)
        else:
            parser.add_argument(flag, type=type(default), metavar=type(default).__name__.upper(), **kwargs)
    return parser


def parse_args(argv=None) -> tuple[Args, set[str]]:
    """Args from the command line, and the names of the fields given on it."""
    defaults = Args()
    given = vars(build_parser().parse_args(argv))
    args = dataclasses.replace(defaults, **given)
    return args, set(given)


def check_args(args: Args) -> list[str]:
    if args.model not in MODEL_NAMES:
        raise SystemExit(f"--model must be one of {', '.join(MODEL_NAMES)}, got {args.model!r}")
    if args.encoder not in ENCODERS:
        raise SystemExit(f"--encoder must be one of {', '.join(ENCODERS)}, got {args.encoder!r}")
    if args.text_encoder not in TEXT_ENCODERS:
        raise SystemExit(f"--text-encoder must be one of {', '.join(TEXT_ENCODERS)}, got {args.text_encoder!r}")
    stages = [s.strip() for s in args.curriculum.split(",") if s.strip()]
    bad = [s for s in stages if s not in STAGES]
    if not stages or bad:
        raise SystemExit(f"--curriculum takes stages from {', '.join(STAGES)}, got {args.curriculum!r}")
    if args.explore_mask not in ("objects", "env"):
        raise SystemExit(f"--explore-mask must be objects or env, got {args.explore_mask!r}")
    try:
        resolve_amp_bf16(args.amp_bf16)
    except ValueError as err:
        raise SystemExit(f"--amp-bf16: {err}") from None
    if not 0.0 <= args.word_dropout < 1.0:
        raise SystemExit(f"--word-dropout must be in [0, 1), got {args.word_dropout}")
    if not 0.0 <= args.name_swap <= 1.0:
        raise SystemExit(f"--name-swap must be a probability in [0, 1], got {args.name_swap}")
    if args.update_burst < 1:
        raise SystemExit(f"--update-burst must be >= 1, got {args.update_burst}")
    if args.average_horizon != 0 and args.average_horizon < DoubleDQN.AVERAGE_EVERY:
        raise SystemExit(f"--average-horizon must be 0 (no average) or at least {DoubleDQN.AVERAGE_EVERY} "
                         f"updates, got {args.average_horizon}")
    if args.vector not in ("async", "sync"):
        raise SystemExit(f"--vector must be async or sync, got {args.vector!r}")
    return stages


# ------------------------------------------------------------------------ envs
def _env_thunk(split: str, tasks, max_steps: int, ignore_sigint: bool, name_swap: float = 0.0):
    # Ctrl-C is for the learner, which saves and then closes the workers. (AsyncVectorEnv also
    # calls this thunk once in the learner itself, for the spaces.)
    if ignore_sigint and multiprocessing.parent_process() is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    import kitchen_mj  # noqa: F401  (registers the env id)
    from kitchen_mj.envs import PickupNameSwap

    kwargs = {"max_steps": max_steps} if max_steps > 0 else {}
    env = gym.make(ENV_ID, split=split, tasks=tasks, **kwargs)
    # Renaming changes only pickup episodes: a stage without any runs as if it were off.
    pickups = any(t.kind == "pickup" for t in env.unwrapped.core.choices)
    return PickupNameSwap(env, name_swap) if name_swap > 0 and pickups else env


def make_envs(args: Args, split: str, tasks) -> gym.vector.VectorEnv:
    """The training envs (``--name-swap`` applies to these only)."""
    if args.vector == "sync":
        fns = [functools.partial(_env_thunk, split, tasks, args.max_steps, False, args.name_swap)] * args.num_envs
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    fns = [functools.partial(_env_thunk, split, tasks, args.max_steps, True, args.name_swap)] * args.num_envs
    # shared_memory=False: gymnasium 1.4 reads a Text space out of shared memory only once, at
    # construction, so with shared memory every batched instruction would stay blank
    # (tests/kitchen_mj/test_vector_env.py shows it). Pipes carry the real instruction.
    return gym.vector.AsyncVectorEnv(fns, context="spawn", shared_memory=False,
                                     autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)


def make_eval_env(args: Args, split: str, tasks) -> gym.Env:
    """The evaluation env of a split, in the learner's process: never renamed, whatever
    ``--name-swap`` says, so each split is evaluated on its own descriptions."""
    return _env_thunk(split, tasks, args.max_steps, False, name_swap=0.0)


def physics_error(info: dict, i: int) -> str:
    """Env ``i``'s physics error in a vector env's batched ``info`` ("" when none)."""
    if "physics_error" not in info or not info["_physics_error"][i]:
        return ""
    return str(info["physics_error"][i])


def store_step(rb: ReplayBuffer, obs_b: dict, actions, reward, terminated, truncated, info: dict) -> None:
    """Store one vector step. A step that ended its episode on a physics error is taken back
    (``ReplayBuffer.drop_last``): what it returned shows a broken world, so the episode's last
    transition is the step before, bootstrapping from the observation the failed step acted on."""
    rb.add(obs_b, actions, reward, terminated, truncated)
    errors = [i for i in range(len(terminated)) if physics_error(info, i)] if "physics_error" in info else []
    if errors:
        rb.drop_last(errors)


def record_physics_error(path: Path, env_steps: int, info: dict, i: int) -> bool:
    """Append env ``i``'s episode that ended on a physics error, from a vector env's batched
    ``info``, to ``path`` as one JSON line that ``scripts/replay_episode.py`` replays:
    ``{"env_steps", "error", "record"}``. Returns False (and writes nothing) when the info holds
    no error or no episode record for that env."""
    error = physics_error(info, i)
    if not error or "episode_record" not in info or not info["_episode_record"][i]:
        return False
    line = json.dumps({"env_steps": int(env_steps), "error": error, "record": json.loads(info["episode_record"][i])})
    with open(path, "a") as f:
        f.write(line + "\n")
    return True


def stage_budget(args: Args, stage: str) -> int:
    return {"pickup": args.pickup_steps, "place_slice": args.place_slice_steps}[stage]


def eval_splits(args: Args, stage: str) -> list[str]:
    text = {"pickup": args.eval_splits_pickup, "place_slice": args.eval_splits_place_slice}[stage]
    return [s.strip() for s in text.split(",") if s.strip()]


def with_mask(obs_b: dict, info: dict, use: bool) -> dict:
    """Model inputs plus the env's action mask (batched or single), when the run uses it."""
    if use:
        mask = np.asarray(info["action_mask"], np.bool_)
        obs_b["action_mask"] = mask.reshape(len(obs_b["rgb"]), -1)
    return obs_b


def evaluate(learner: DoubleDQN, encoder: ObsEncoder, env: gym.Env, episodes: int, epsilon: float, seed: int,
             stop=lambda: False, use_mask: bool = True, averaged: bool = False) -> dict[str, float]:
    """Success rate and mean return of the (epsilon-)greedy policy over fixed-seed episodes
    (``averaged``: of the learner's averaged weights)."""
    rng = np.random.default_rng(seed)
    successes, returns = [], []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed + ep)
        done, ret = False, 0.0
        while not done and not stop():
            action = learner.act(to_tensors(with_mask(encoder(obs), info, use_mask), learner.device), epsilon, rng,
                                 averaged=averaged)[0]
            obs, reward, terminated, truncated, info = env.step(int(action))
            ret += float(reward)
            done = terminated or truncated
        if not done:
            break
        successes.append(bool(info.get("success", False)))
        returns.append(ret)
    return {"success_rate": float(np.mean(successes)) if successes else float("nan"),
            "episode_return": float(np.mean(returns)) if returns else float("nan"), "episodes": len(successes)}


# --------------------------------------------------------------------- logging
class Logger:
    """Scalars to TensorBoard and to metrics.csv (step, tag, value, wall_time).

    ``resume_step``: the env steps of the checkpoint a resumed run continues from. A run that
    died after its last checkpoint (killed, out of memory, a power cut) had logged steps past it,
    which the resumed run logs again; so those are dropped: metrics.csv keeps its rows up to
    ``resume_step`` (rewritten atomically), and TensorBoard hides the earlier events after it
    (``SummaryWriter(purge_step=)``)."""

    def __init__(self, run_dir: Path, args: Args, resume_step: int | None = None):
        path = run_dir / "metrics.csv"
        purge = None
        if resume_step is not None:
            purge = resume_step + 1  # TensorBoard hides steps >= purge_step
            if path.exists():
                _drop_csv_rows_after(path, resume_step)
        self.writer = SummaryWriter(str(run_dir), purge_step=purge)
        new = not path.exists()
        self.file = open(path, "a", newline="")
        self.csv = csv.writer(self.file)
        if new:
            self.csv.writerow(["step", "tag", "value", "wall_time"])
            self.writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(
                f"|{k}|{v}|" for k, v in dataclasses.asdict(args).items()))

    def scalar(self, tag: str, value: float, step: int) -> None:
        self.writer.add_scalar(tag, value, step)
        self.csv.writerow([step, tag, f"{value:.6g}", f"{time.time():.3f}"])

    def flush(self) -> None:
        self.writer.flush()
        self.file.flush()

    def close(self) -> None:
        self.writer.close()
        self.file.close()


def _drop_csv_rows_after(path: Path, step: int) -> None:
    """Rewrite metrics.csv without its rows past ``step`` and without partial ones (the last line
    of a run killed while writing it), through a temporary file, then a rename; left as it is
    when it has neither."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))

    def kept(row: list[str]) -> bool:
        return len(row) == 4 and row[0].isdigit() and int(row[0]) <= step

    keep = [row for row in rows[1:] if kept(row)]
    if len(keep) == len(rows) - 1:
        return
    text = io.StringIO(newline="")
    csv.writer(text).writerows(rows[:1] + keep)
    atomic_write(path, lambda f: f.write(text.getvalue().encode()), keep_prev=False)


class Profiler:
    """Wall time per section of the loop; a no-op unless ``enabled`` (used by bench_train.py)."""

    def __init__(self, enabled: bool = False):
        self.enabled = enabled
        self.totals: dict[str, float] = {}

    def section(self, name: str):
        return _Section(self, name) if self.enabled else _NULL

    def tick(self, env_steps: int, updates: int) -> None:
        """Called once per loop iteration."""


class _Section:
    __slots__ = ("prof", "name", "t0")

    def __init__(self, prof: Profiler, name: str):
        self.prof, self.name = prof, name

    def __enter__(self):
        self.t0 = time.perf_counter()

    def __exit__(self, *exc):
        self.prof.totals[self.name] = self.prof.totals.get(self.name, 0.0) + time.perf_counter() - self.t0


class _NullSection:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False


_NULL = _NullSection()


def run_updates(learner: DoubleDQN, batches: list) -> dict:
    """One env step's updates, in order; the last one's losses ({} for none)."""
    losses = {}
    for batch in batches:
        losses = learner.update(batch)
    return losses


class UpdateThread:
    """Runs the learner's updates in one background thread, one env step's worth at a time.

    ``submit`` hands over batches already sampled (so the RNG draws keep their order);
    ``wait`` returns the last update's losses. The loop calls ``wait`` before it acts again,
    evaluates or saves, so every network read sees the same weights as without the thread, and
    the run's results are the same. torch releases the GIL inside its operations, so the
    update's arithmetic runs beside the loop's Python: stepping the envs, writing the replay."""

    def __init__(self, learner: DoubleDQN, torch_threads: int):
        self.learner = learner
        self.pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="update",
                                       initializer=torch.set_num_threads, initargs=(torch_threads,))
        self.future = None

    def submit(self, batches: list) -> None:
        if self.future is not None:
            raise RuntimeError("UpdateThread.submit: the previous updates were not waited for")
        self.future = self.pool.submit(run_updates, self.learner, batches)

    def wait(self) -> dict | None:
        """The losses of the updates submitted last (None if none are pending); re-raises their error."""
        future, self.future = self.future, None
        return None if future is None else future.result()

    def close(self) -> None:
        self.wait()
        self.pool.shutdown()


# ------------------------------------------------------------------------ main
# Settings added since older checkpoints were written, with the value that trains as those runs did
# (a default that is on now would otherwise switch on halfway through a resumed run).
ABSENT_FROM_OLDER_CHECKPOINTS = {"name_swap": 0.0}


def resumed_args(args: Args, config: dict, given: set[str] = frozenset()) -> Args:
    """The settings of a resumed run: its checkpoint's ``config``, except those ``given`` again on
    this command line; a setting the checkpoint predates takes ``ABSENT_FROM_OLDER_CHECKPOINTS``'s
    value, or else this command's."""
    saved = {**ABSENT_FROM_OLDER_CHECKPOINTS, **config}
    saved = {k: v for k, v in saved.items() if k not in given and k != "resume" and k in Args.__dataclass_fields__}
    return dataclasses.replace(args, **saved, resume=True)


def main(args: Args, given: set[str] = frozenset(), profiler: Profiler | None = None) -> dict:
    prof = profiler or Profiler()
    checkpoint = None
    if args.resume and not args.run_name:
        raise SystemExit("--resume needs --run-name (the folder under runs/ to continue)")
    if args.resume:
        checkpoint = load_checkpoint(Path(args.runs_dir) / args.run_name / "checkpoint.pt")
        args = resumed_args(args, checkpoint["config"], given)
    stages = check_args(args)
    if not args.run_name:
        args.run_name = f"{args.exp_name}__{args.model}__{args.encoder}__{args.seed}__{int(time.time())}"
    run_dir = Path(args.runs_dir) / args.run_name
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path, replay_path = run_dir / "checkpoint.pt", run_dir / "replay.npz"

    # Seeding, in one place.
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    torch.set_num_threads(args.torch_threads)
    device = torch.device("cuda" if args.device == "auto" and torch.cuda.is_available() else
                          "cpu" if args.device == "auto" else args.device)

    import kitchen_mj
    from kitchen_mj import language

    vocab = language.default_vocabulary()
    encoder = ObsEncoder(vocab, language.MAX_TOKENS)
    model_cfg = ModelConfig(name=args.model, num_objects=kitchen_mj.NUM_OBJECTS, vocab_size=len(vocab),
                            encoder=args.encoder, text_encoder=args.text_encoder)
    learner = DoubleDQN(model_cfg, lr=args.learning_rate, adam_eps=args.adam_eps, max_grad_norm=args.max_grad_norm,
                        target_update_period=args.target_update_period, tau=args.tau, device=device,
                        amp_bf16=resolve_amp_bf16(args.amp_bf16, device), average_horizon=args.average_horizon)
    warning = amp_bf16_warning(args.amp_bf16, device)
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    rb = ReplayBuffer(args.buffer_size, args.num_envs, max_objects=kitchen_mj.MAX_VISIBLE,
                      max_tokens=language.MAX_TOKENS, n_step=args.n_step, gamma=args.gamma,
                      num_actions=kitchen_mj.NUM_ACTIONS if args.env_mask else 0)
    # stage_evaluated: the current stage's final evaluation is done (checkpoints from before the
    # counter read as True, as those runs did)
    counters = {"env_steps": 0, "updates": 0, "episodes": 0, "stage": 0, "stage_steps": 0, "updates_due": 0.0,
                "physics_errors": 0, "stage_evaluated": False}
    epsilon = args.start_e

    if checkpoint is not None:
        checkpoint["model_config"].setdefault("text_encoder", "gru")  # files from before the option
        check_model_config(checkpoint, {
            "name": model_cfg.name, "encoder": model_cfg.encoder, "text_encoder": model_cfg.text_encoder,
            "num_objects": model_cfg.num_objects, "vocab_size": model_cfg.vocab_size}, ckpt_path)
        learner.load_state_dict(checkpoint["learner"])
        counters.update({"stage_evaluated": True, **checkpoint["counters"]})
        epsilon = float(checkpoint["epsilon"])
        restore_rng(checkpoint["rng"], rng)
        if args.save_replay:
            for path in (replay_path, replay_path.with_name(replay_path.name + ".prev")):
                try:
                    load_replay(path, rb, expect_meta={"env_steps": counters["env_steps"]})
                    print(f"replay: {len(rb)} transitions from {path}")
                    break
                except CheckpointError as e:
                    print(f"replay not restored: {e}")
            else:
                print("replay: starting empty (it refills before updates resume)")
        print(f"resumed from {ckpt_path}: env_steps={counters['env_steps']} updates={counters['updates']} "
              f"episodes={counters['episodes']} stage={stages[counters['stage']]} "
              f"stage_steps={counters['stage_steps']}")

    # The machine of each start and resume (a run resumed elsewhere trains on with another CPU,
    # and --amp-bf16 auto may then resolve otherwise), and the transitions its replay began with
    # (0 on a resume without the replay: that part learned from a refilled buffer); kept in every
    # checkpoint.
    machines = list((checkpoint or {}).get("machines", []))
    machines.append({"env_steps": counters["env_steps"], **machine.record(), "device": str(device),
                     "amp_bf16": learner.amp_bf16, "replay": len(rb)})

    logger = Logger(run_dir, args, resume_step=counters["env_steps"] if checkpoint is not None else None)
    interrupted = False
    first_sigint = 0.0

    def on_sigint(signum, frame):
        nonlocal interrupted, first_sigint
        if interrupted:
            # a second Ctrl-C stops at once; a copy of the first (a Ctrl-C reaches table3.py or
            # bench_learning.py and this run together, and the parent passes it on) does not
            if time.monotonic() - first_sigint > SIGINT_COPY_S:
                raise KeyboardInterrupt
            return
        interrupted, first_sigint = True, time.monotonic()
        print("\nCtrl-C: saving a checkpoint, then exiting (Ctrl-C again to abort)", file=sys.stderr)

    old_handler = signal.signal(signal.SIGINT, on_sigint)

    last_checkpoint = counters["env_steps"] if checkpoint is not None else None  # env steps of the last one written

    def save(pending_obs) -> str | None:
        """Write the replay (with --save-replay), then the checkpoint. A file that cannot be
        written (a full disk, say) leaves the one it would replace as it was; the checkpoint is
        still tried when the replay fails. Returns what failed, and what is kept, or None."""
        nonlocal last_checkpoint
        counters["updates"] = learner.updates
        failed = []
        if args.save_replay:
            try:
                save_replay(replay_path, rb, pending_obs, meta={"env_steps": counters["env_steps"]})
            except CheckpointWriteError as err:
                failed.append(f"{err} (a run resumed without its replay refills the buffer first)")
        try:
            save_checkpoint(ckpt_path, {
                "learner": learner.state_dict(), "counters": dict(counters), "epsilon": epsilon,
                "rng": capture_rng(rng), "config": dataclasses.asdict(args),
                "model_config": dataclasses.asdict(model_cfg),
                "recent": {"returns": [float(r) for r in recent_returns], "success": [bool(x) for x in recent_success]},
                "machines": machines,
            })
            last_checkpoint = counters["env_steps"]
        except CheckpointWriteError as err:
            kept = f"its last complete checkpoint is at {last_checkpoint} env steps" if last_checkpoint is not None else \
                "this run has no checkpoint yet"
            failed.append(f"{err} ({kept})")
        if not failed:
            return None
        try:
            free = f"{shutil.disk_usage(run_dir).free / 1e9:.1f} GB"
        except OSError as err:
            free = f"unknown ({err})"
        return "; ".join(failed) + f"; free space on the disk of {run_dir}: {free}"

    total_budget = sum(stage_budget(args, s) for s in stages)
    done_before = sum(stage_budget(args, s) for s in stages[:counters["stage"]]) + counters["stage_steps"]
    bar = tqdm(total=total_budget, initial=min(done_before, total_budget), disable=not args.progress,
               dynamic_ncols=True, unit="step", smoothing=0.05)
    # The last 100 training episodes, for charts/success_rate; a resumed run carries them on
    # (checkpoints from before they were saved start empty).
    recent = (checkpoint or {}).get("recent", {})
    recent_returns = deque((float(r) for r in recent.get("returns", ())), maxlen=100)
    recent_success = deque((bool(x) for x in recent.get("success", ())), maxlen=100)
    speed = deque(maxlen=64)  # (time, env_steps, updates)
    eval_results: dict[str, float] = {}
    last_losses: dict[str, float] = {}
    start_time = time.time()
    start_steps, start_updates = counters["env_steps"], learner.updates
    obs_b = None
    last_eval_step = -1

    learn_after = max(args.learning_starts, 2 * (args.n_step + 1) * args.num_envs)  # transitions before updates
    updater = UpdateThread(learner, args.torch_threads) if args.update_thread else None

    def stage_done() -> bool:
        return counters["stage_steps"] >= stage_budget(args, stages[counters["stage"]])

    # A stage's counters stay at its budget until the next stage starts, so a finished run can
    # be resumed with a larger budget. A stage ends with its evaluation: one that a run stopped
    # before (Ctrl-C at the stage's last step, or a resume with a smaller budget) runs on resume.
    while not interrupted:
        if stage_done() and counters["stage_evaluated"]:
            if counters["stage"] == len(stages) - 1:
                break
            counters["stage"] += 1
            counters["stage_steps"] = 0
            counters["stage_evaluated"] = False
            if args.reset_replay_each_stage:
                rb.clear()
        stage = stages[counters["stage"]]
        budget = stage_budget(args, stage)
        stage_start_e = args.start_e if counters["stage"] == 0 else args.finetune_start_e
        training = not stage_done()  # False: only the finished stage's evaluation is left
        eval_envs: dict[str, gym.Env] = {}
        if training:
            if counters["stage_steps"] == 0:  # where this stage's rows begin, for plot_learning.py --last-stage
                logger.scalar("charts/stage_start", counters["stage"], counters["env_steps"])
            counters["stage_evaluated"] = False
            envs = make_envs(args, "train", stage)
            obs, info = envs.reset(seed=int(rng.integers(2**31 - 1)))
            if not all(str(text).strip() for text in obs["instruction"]):
                raise RuntimeError(f"the vector env returned a blank instruction: {obs['instruction']!r}")
            obs_b = with_mask(encoder(obs), info, args.env_mask)
            autoreset = np.zeros(args.num_envs, bool)
            ep_return = np.zeros(args.num_envs)
            ep_length = np.zeros(args.num_envs, np.int64)
            can_overlap = args.overlap and hasattr(envs, "step_async")

        def run_eval() -> bool:
            """Evaluates the stage's splits at this env step, once; whether that evaluation is
            complete (False when Ctrl-C stopped it)."""
            nonlocal last_eval_step
            if args.eval_episodes <= 0 or last_eval_step == counters["env_steps"]:
                return True
            for split in eval_splits(args, stage):
                if split not in eval_envs:
                    eval_envs[split] = make_eval_env(args, split, stage)
                for averaged in (False, True) if learner.averaged is not None else (False,):
                    res = evaluate(learner, encoder, eval_envs[split], args.eval_episodes, args.eval_epsilon,
                                   seed=10_000_019 + 1000 * counters["stage"], stop=lambda: interrupted,
                                   use_mask=args.env_mask, averaged=averaged)
                    if res["episodes"] < args.eval_episodes:
                        return False
                    kind = "eval_averaged" if averaged else "eval"
                    eval_results[f"{stage}/{split}" + ("/averaged" if averaged else "")] = res["success_rate"]
                    logger.scalar(f"{kind}/{split}/success_rate", res["success_rate"], counters["env_steps"])
                    logger.scalar(f"{kind}/{split}/episode_return", res["episode_return"], counters["env_steps"])
            logger.flush()
            last_eval_step = counters["env_steps"]
            return True

        while training and counters["stage_steps"] < budget and not interrupted:
            epsilon = linear_schedule(stage_start_e, args.end_e, int(args.exploration_fraction * budget),
                                      counters["stage_steps"])
            with prof.section("act"):
                env_mask = info.get("action_mask") if args.explore_mask == "env" else None
                actions = learner.act(to_tensors(obs_b, device), epsilon, rng, env_mask)

            # Step the envs in their processes while the learner updates on what is stored.
            with prof.section("env"):
                if can_overlap:
                    envs.step_async(actions)
            if len(rb) < learn_after:  # e.g. resumed without its replay, or a stage emptied it
                counters["updates_due"] = 0.0
            n_updates = int(counters["updates_due"])
            if n_updates < args.update_burst:
                n_updates = 0
            counters["updates_due"] -= n_updates
            batches = []
            for _ in range(n_updates):
                with prof.section("sample"):
                    sample = rb.sample(args.batch_size, rng)
                    word_dropout(sample, args.word_dropout, rng, unk=language.UNK, pad=language.PAD)
                    batches.append(batch_to_torch(sample, device))
            if batches and updater is not None:
                updater.submit(batches)  # waited for below, after the env step and the replay writes
            elif batches:
                with prof.section("update"):
                    last_losses = run_updates(learner, batches)
            with prof.section("env"):
                next_obs, reward, terminated, truncated, info = envs.step_wait() if can_overlap else envs.step(actions)
            with prof.section("replay_add"):
                store_step(rb, obs_b, actions, reward, terminated, truncated, info)
                next_obs_b = with_mask(encoder(next_obs), info, args.env_mask)

            # Episode bookkeeping; the step after a done was an autoreset step, not a real one.
            real = ~autoreset
            n_real = int(real.sum())
            ep_return += np.where(real, reward, 0.0)
            ep_length += real
            done = (terminated | truncated) & real
            for i in np.flatnonzero(done):
                success = bool(info["success"][i]) if "success" in info else False
                recent_returns.append(ep_return[i])
                recent_success.append(success)
                counters["episodes"] += 1
                logger.scalar("charts/episode_return", ep_return[i], counters["env_steps"])
                logger.scalar("charts/episode_length", ep_length[i], counters["env_steps"])
                logger.scalar("charts/success", float(success), counters["env_steps"])
                error = physics_error(info, i)
                if error:  # the env ended the episode (truncated) on a MuJoCo warning or NaN
                    counters["physics_errors"] += 1
                    logger.scalar("charts/physics_errors", counters["physics_errors"], counters["env_steps"])
                    jsonl = run_dir / "physics_errors.jsonl"
                    record_physics_error(jsonl, counters["env_steps"], info, i)
                    if counters["physics_errors"] <= 10:
                        tqdm.write(f"physics error at env step {counters['env_steps']} (env {i}, episode ended): "
                                   f"{error}; replay: scripts/replay_episode.py {jsonl}")
                ep_return[i], ep_length[i] = 0.0, 0
            autoreset = terminated | truncated
            obs_b = next_obs_b
            if updater is not None:
                with prof.section("update"):  # with the thread: the part of the updates the loop waits for
                    last_losses = updater.wait() or last_losses

            prev_steps = counters["env_steps"]
            counters["env_steps"] += n_real
            counters["stage_steps"] += n_real
            if len(rb) >= learn_after:
                counters["updates_due"] += n_real * args.replay_ratio
            counters["updates"] = learner.updates
            bar.update(n_real)
            prof.tick(counters["env_steps"], learner.updates)

            step = counters["env_steps"]
            if step // args.log_every != prev_steps // args.log_every:
                now = time.time()
                speed.append((now, step, learner.updates))
                t0, s0, u0 = speed[0] if len(speed) > 1 else (start_time, start_steps, start_updates)
                sps = (step - s0) / max(now - t0, 1e-9)
                ups = (learner.updates - u0) / max(now - t0, 1e-9)
                logger.scalar("charts/epsilon", epsilon, step)
                logger.scalar("charts/sps", sps, step)
                logger.scalar("charts/updates_per_second", ups, step)
                logger.scalar("charts/stage", counters["stage"], step)
                if recent_success:
                    logger.scalar("charts/success_rate", float(np.mean(recent_success)), step)
                    logger.scalar("charts/mean_episode_return", float(np.mean(recent_returns)), step)
                if last_losses:
                    logger.scalar("losses/td_loss", last_losses["td_loss"], step)
                    logger.scalar("losses/q_mean", last_losses["q_mean"], step)
                    logger.scalar("losses/grad_norm", last_losses["grad_norm"], step)
                bar.set_postfix_str(
                    f"{stage} sps={sps:.0f} ups={ups:.1f} eps={epsilon:.2f} "
                    f"ret={np.mean(recent_returns) if recent_returns else float('nan'):.2f} "
                    f"succ={np.mean(recent_success) if recent_success else float('nan'):.2f}", refresh=False)
                logger.flush()
            if args.eval_every > 0 and step // args.eval_every != prev_steps // args.eval_every:
                run_eval()
            if args.save_every > 0 and step // args.save_every != prev_steps // args.save_every:
                problem = save(obs_b)
                if problem:  # the run goes on: room may be made before the next save
                    tqdm.write(f"warning: at env step {step}: {problem}. Training goes on; the next save "
                               f"(every {args.save_every} env steps, and at the end) tries again.", file=sys.stderr)

        if not interrupted:  # the stage is finished
            counters["stage_evaluated"] = run_eval()
            if training and counters["stage"] < len(stages) - 1:
                rb.cut(obs_b)  # the next stage's envs start fresh streams
                obs_b = None
        if training:
            envs.close()
        for env in eval_envs.values():
            env.close()

    bar.close()
    if updater is not None:
        updater.close()
    problem = save(obs_b)
    logger.close()
    if interrupted:  # a copy of the Ctrl-C still on its way is not taken for a second one by the caller
        time.sleep(max(0.0, first_sigint + SIGINT_COPY_S - time.monotonic()))
    signal.signal(signal.SIGINT, old_handler)
    if problem:  # after the logs are closed; __main__ prints it and exits with status 1
        raise CheckpointWriteError(f"the final save of run {args.run_name!r} failed: {problem}")
    wall = time.time() - start_time
    summary = {
        "run_name": args.run_name, "env_steps": counters["env_steps"], "updates": learner.updates,
        "episodes": counters["episodes"], "stage": counters["stage"], "interrupted": interrupted,
        "physics_errors": counters["physics_errors"],
        "success_rate_recent": float(np.mean(recent_success)) if recent_success else float("nan"),
        "sps": (counters["env_steps"] - start_steps) / max(wall, 1e-9),
        "ups": (learner.updates - start_updates) / max(wall, 1e-9), "eval": eval_results, "wall_s": wall,
    }
    evals = " ".join(f"{k}={v:.2f}" for k, v in eval_results.items())
    print(f"{'interrupted' if interrupted else 'done'}: run={args.run_name} env_steps={summary['env_steps']} "
          f"updates={summary['updates']} episodes={summary['episodes']} physics_errors={summary['physics_errors']} "
          f"train_success(last 100)={summary['success_rate_recent']:.2f} {evals} "
          f"sps={summary['sps']:.1f} ups={summary['ups']:.1f} wall={wall:.0f}s checkpoint={ckpt_path}")
    print(f"  {machine.describe()}")
    return summary


if __name__ == "__main__":
    cli_args, cli_given = parse_args()
    try:
        result = main(cli_args, cli_given)
    except CheckpointError as err:
        raise SystemExit(f"error: {err}") from None
    sys.exit(130 if result["interrupted"] else 0)
