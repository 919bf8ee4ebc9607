"""The trainer's settings: one dataclass with a docstring per field, its command line, and the
presets of the two training modes. No torch here (``scripts/table3.py`` reads the defaults).

    from agent.config import TrainConfig, preset
    cfg = TrainConfig(pickup_steps=50_000)                  # frozen encoder (the default mode)
    cfg = preset("end_to_end", pickup_steps=50_000)         # the paper's: the CNN learns from reward

Modes (``mode``):

* ``frozen`` (the default): a pretrained image encoder (``agent.perception``; the repository
  ships one in ``weights/encoder.pt``) is frozen and shared; each frame's features are computed
  once when it arrives and the replay stores them, so no update runs a CNN. Perception is
  pretrained on simulator labels: not the paper's setting, and results say so.
* ``end_to_end``: the paper's setting, the CNN trained from the reward with the rest.

The dataclass's defaults are the frozen mode's; ``MODE_PRESETS["end_to_end"]`` holds the values
that mode was tuned with (the Nature CNN, batches of 32 every 4 env steps, a 100k replay, ...).
On the command line ``--mode end_to_end`` applies them to every setting not given explicitly.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import sys
from dataclasses import dataclass
from pathlib import Path

MODES = ("frozen", "end_to_end")
STAGES = ("pickup", "place_slice")
ROOT = Path(__file__).resolve().parents[1]
DEFAULT_ENCODER_WEIGHTS = ROOT / "weights" / "encoder.pt"


@dataclass
class TrainConfig:
    exp_name: str = "ddqn"
    """experiment name, the prefix of the default run name"""
    run_name: str = ""
    """folder under runs/ (default: <exp_name>__<model>__<mode>__<seed>__<unix time>); needed with --resume"""
    runs_dir: str = "runs"
    """parent folder of the run folders"""
    seed: int = 1
    """seed of python, numpy and torch RNGs and of the envs"""
    torch_threads: int = 1
    """torch.set_num_threads for the learner process (the env workers take the other core)"""
    device: str = "cpu"
    """torch device: cpu, cuda, or auto"""
    resume: bool = False
    """continue runs/<run_name>/checkpoint.pt with its counters, stage, RNGs (and replay.npz)"""

    # the network and its perception
    mode: str = "frozen"
    """frozen (a pretrained image encoder, frozen; the replay stores its features and updates run no CNN) | end_to_end (the paper's: the CNN learns from the reward; --mode end_to_end also sets that mode's tuned defaults)"""
    encoder_weights: str = ""
    """with --mode frozen: the encoder file (scripts/pretrain_encoder.py); default: the one the repository ships, weights/encoder.pt, which is pretrained first when missing"""
    model: str = "ours"
    """Q-network: ours | no_cross_modal | full | rnn | gated_attention"""
    encoder: str = "auto"
    """image encoder: nature (the paper's, 1.7M parameters) | small (CPU-friendly) | auto (frozen: the encoder file's; end_to_end: nature)"""
    text_encoder: str = "bigru"
    """instruction encoder: bigru (a second GRU reads it backwards; states summed; held-out descriptions generalise better, see docs/) | gru (the paper's)"""
    amp_bf16: str = "auto"
    """end to end: the image encoders in bfloat16 inside updates (heads and acting stay float32): on | off | auto (on for a CPU with AMX bf16)"""

    # curriculum and envs
    curriculum: str = "pickup,place_slice"
    """comma-separated stages, run in order: pickup, place_slice"""
    pickup_steps: int = 250_000
    """env-step budget of the pickup stage"""
    place_slice_steps: int = 900_000
    """env-step budget of the place/slice stage"""
    pickup_share: float = 0.2
    """share of the place/slice stage's training episodes that are pickups (their training descriptions, renamed as by --name-swap), so the pickups are not forgotten (0: place/slice tasks only)"""
    num_envs: int = 8
    """parallel envs for collection (spawned processes; 8 ran about a quarter more env steps/s than 4 here, see docs/speed.md)"""
    vector: str = "async"
    """async (one spawned process per env) | sync (in-process; for --num-envs 1 or debugging)"""
    overlap: bool = True
    """with --vector async, step the envs in their processes while the learner updates (off: step, then update)"""
    background_update: bool = True
    """run each gradient update in a thread of its own, from one update to the next, while the learner waits for the envs, stores, encodes and acts: acting then uses the weights as of the update before (an actor's copy), and a run gives the same results at any speed of the thread (the frozen mode's default since 2026-12-24: 1.24-1.35x the env steps/s on the AMD EPYC, see docs/speed.md; off: update, then act, as before)"""
    max_steps: int = 0
    """episode time limit in env steps (0: the env's default)"""

    # Double DQN
    buffer_size: int = 1_000_000
    """replay capacity in transitions (frozen: ~1.1 KB each, 1M = 1.1 GB; end to end: ~21 KB each, 100k = 2.1 GB)"""
    learning_rate: float = 2.5e-4
    """Adam learning rate"""
    adam_eps: float = 1.5e-4
    """Adam epsilon"""
    gamma: float = 0.99
    """discount factor"""
    n_step: int = 3
    """n-step returns (1: the plain Double-DQN target)"""
    batch_size: int = 256
    """transitions per gradient update (a stage's --pickup-settings / --place-slice-settings may set its own)"""
    replay_ratio: float = 0.0625
    """gradient updates per env step (0.0625: one update of --batch-size every 16 env steps; a stage's settings may set its own)"""
    learning_starts: int = 10_000
    """transitions in the replay buffer before updates start"""
    target_update_period: int = 500
    """updates between hard copies of the online net into the target net"""
    tau: float = 1.0
    """target update: 1.0 hard copies every target_update_period updates; < 1 Polyak averaging every update"""
    max_grad_norm: float = 10.0
    """global gradient-norm clip (0 disables)"""
    average_horizon: int = 1000
    """also keep a moving average of the online weights over about this many updates (0: none), saved in checkpoints and evaluated beside the online net (eval_averaged/...; scripts/evaluate.py --weights averaged); acting and targets never use it"""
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
    """probability of replacing each word of a sampled instruction with <unk> in updates (trains the <unk> embedding that held-out words map to)"""
    name_swap: float = 0.8
    """probability that a pickup training episode is described by another pickup task's training description with its object renamed to this task's (kitchen_mj.envs.PickupNameSwap; 0: off). Training envs only, never evaluation"""
    task_swap: float = 0.5
    """probability that a seen place/slice training episode is described by another seen task's training description of its kind (place or slice) with both objects renamed to this task's (kitchen_mj.envs.PickupNameSwap's task_p; 0: off, as before 2026-12-23). Training envs only, never evaluation; never into an unseen task type"""
    landmark_swap: float = 0.5
    """probability that a pickup training episode whose description (renamed or its own) names a landmark ("the toaster") has each landmark replaced by another object's name ("the butter knife between the apple and the lettuce"; kitchen_mj.language.swap_landmarks; 0: off). Training envs only, never evaluation"""
    grounding_loss: float = 0.0
    """weight of a supervised term in each update beside the TD loss: cross-entropy of the cross-modal attention's object logits against the object of each subgoal of the sampled instructions' tasks, which the training episodes know (DoubleDQN.grounding_loss; models ours and full; 0: off, the paper's reward-only setting). Training descriptions only, never a held-out one or an unseen task type"""
    pickup_settings: str = "grounding_loss=1.0,replay_ratio=0.125"
    """settings the pickup stage trains with instead of the run's, as key=value pairs separated by commas; keys: replay_ratio, batch_size, grounding_loss, landmark_swap, name_swap, task_swap, word_dropout ('': the run's settings). The default's grounding term is left out for a model without cross-modal attention (rnn, gated_attention, no_cross_modal) unless this is given"""
    place_slice_settings: str = ""
    """the same for the place/slice stage, e.g. batch_size=1024,replay_ratio=0.03125 ('': the run's settings)"""
    reset_replay_each_stage: bool = False
    """empty the replay buffer when a new stage starts (default: keep the earlier stage's data)"""

    # evaluation, logging, checkpoints
    eval_every: int = 250_000
    """env steps between greedy evaluations (0: only at the end of each stage)"""
    eval_episodes: int = 20
    """episodes per evaluation split (0: no evaluation)"""
    eval_epsilon: float = 0.0
    """epsilon of the evaluation policy (0: greedy)"""
    eval_splits_pickup: str = "train,unseen_desc"
    """splits evaluated in the pickup stage (train: its training descriptions)"""
    eval_splits_place_slice: str = "train,unseen_desc,obj_obj,task_obj,pickup:train,pickup:unseen_desc"
    """splits evaluated in the place/slice stage (train: its training descriptions; pickup:<split>: the pickup tasks', to see whether they are kept)"""
    log_every: int = 1000
    """env steps between scalar logs of losses, epsilon and speed"""
    save_every: int = 100_000
    """env steps between checkpoints (0: only at the end and on Ctrl-C)"""
    save_replay: bool = True
    """also save the replay buffer (runs/<run>/replay.npz)"""
    progress: bool = True
    """show a tqdm progress bar"""


# What --mode end_to_end sets (the settings that mode was tuned with: see docs/experiments.md).
MODE_PRESETS: dict[str, dict] = {
    "frozen": {},
    "end_to_end": {"torch_threads": 2, "num_envs": 4, "pickup_steps": 500_000, "place_slice_steps": 1_000_000, "pickup_share": 0.0,
                   "buffer_size": 100_000, "batch_size": 32, "replay_ratio": 0.25, "target_update_period": 1000,
                   "average_horizon": 2000, "eval_every": 50_000,
                   "eval_splits_place_slice": "unseen_desc,obj_obj,task_obj", "task_swap": 0.0,
                   "background_update": False, "landmark_swap": 0.0, "pickup_settings": "",
                   "place_slice_settings": ""},
}

# Settings added since older checkpoints were written, with the value that trains as those runs did
# (a default that is on now would otherwise switch on halfway through a resumed run).
ABSENT_FROM_OLDER_CHECKPOINTS = {"name_swap": 0.0, "task_swap": 0.0, "landmark_swap": 0.0, "mode": "end_to_end", "pickup_share": 0.0, "encoder_weights": "",
                                 "background_update": False, "grounding_loss": 0.0,
                                 "pickup_settings": "", "place_slice_settings": ""}
# The models with cross-modal attention, whose object logits --grounding-loss trains.
GROUNDED_MODELS = ("ours", "full")
# Settings of older checkpoints that this code no longer has (measured not to pay; ignored on resume).
RETIRED = ("update_thread", "update_burst")


def preset(mode: str, **overrides) -> TrainConfig:
    """A config of ``mode`` with that mode's preset values, then ``overrides``; for a model without
    cross-modal attention, the default ``pickup_settings`` without its grounding term (``for_model``)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}; got {mode!r}")
    cfg = dataclasses.replace(TrainConfig(), mode=mode, **{**MODE_PRESETS[mode], **overrides})
    return for_model(cfg, set(overrides))[0]


def without_grounding(settings: str) -> str:
    """A stage's settings string with its ``grounding_loss`` pair left out."""
    return ",".join(item for item, key, _, _ in _settings_items(settings) if key != "grounding_loss")


def for_model(cfg: TrainConfig, given: set[str] = frozenset()) -> tuple[TrainConfig, str]:
    """``cfg``, with the default ``pickup_settings``' grounding term left out when the model has no
    cross-modal attention for it to train and ``pickup_settings`` was not ``given``; and a line
    saying so ('' when nothing changed). A term asked for explicitly is left for check_config to refuse."""
    if cfg.model in GROUNDED_MODELS or "pickup_settings" in given:
        return cfg, ""
    kept = without_grounding(cfg.pickup_settings)
    if kept == cfg.pickup_settings:
        return cfg, ""
    return (dataclasses.replace(cfg, pickup_settings=kept),
            f"model {cfg.model} has no cross-modal attention: the pickup stage trains without the default's "
            f"grounding term (--pickup-settings {kept!r})")


def field_docs(cls=TrainConfig) -> dict[str, str]:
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


def _shown(value) -> str:
    return "''" if value == "" else f"{value}"


def build_parser(description: str = "") -> argparse.ArgumentParser:
    """An argparse parser with one flag per TrainConfig field (defaults suppressed, to tell given flags)."""
    # allow_abbrev=False: a shortened flag (--mod) is refused, not read as the one it begins
    parser = argparse.ArgumentParser(description=description, allow_abbrev=False,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    docs = field_docs(TrainConfig)
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        shown = _shown(default) + "".join(f"; {m}: {_shown(p[f.name])}" for m, p in MODE_PRESETS.items() if f.name in p)
        text = f"{docs.get(f.name, '')} (default: {shown})".replace("%", "%%")  # argparse %-formats help
        kwargs = dict(default=argparse.SUPPRESS, help=text)
        if isinstance(default, bool):
            parser.add_argument(flag, type=_str2bool, nargs="?", const=True, metavar="BOOL", **kwargs)
        else:
            parser.add_argument(flag, type=type(default), metavar=type(default).__name__.upper(), **kwargs)
    return parser


def parse_args(argv=None, description: str = "") -> tuple[TrainConfig, set[str]]:
    """The config from the command line (its mode's preset under the flags given), and the names of
    the fields given on it."""
    given = vars(build_parser(description).parse_args(argv))
    mode = given.get("mode", TrainConfig.mode)
    if mode not in MODES:
        raise SystemExit(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
    cfg, note = for_model(dataclasses.replace(TrainConfig(), **{**MODE_PRESETS[mode], **given}), set(given))
    if note:
        print(note, file=sys.stderr)
    return cfg, set(given)


def resumed_config(cfg: TrainConfig, saved: dict, given: set[str] = frozenset()) -> TrainConfig:
    """The settings of a resumed run: its checkpoint's ``config``, except those ``given`` again on
    this command line; a setting the checkpoint predates takes ``ABSENT_FROM_OLDER_CHECKPOINTS``'s
    value, or else this command's."""
    saved = {**ABSENT_FROM_OLDER_CHECKPOINTS, **saved}
    saved = {k: v for k, v in saved.items() if k not in given and k != "resume" and k in TrainConfig.__dataclass_fields__}
    return dataclasses.replace(cfg, **saved, resume=True)


def _settings_items(text: str):
    """A stage's settings string, read as ``(item, key, '=', value)`` per non-empty comma-separated
    item, stripped, with the key's dashes read as underscores (``sep`` is '' where there is no '=')."""
    for item in str(text).split(","):
        if item.strip():
            key, sep, value = (part.strip() for part in item.partition("="))
            yield item.strip(), key.replace("-", "_"), sep, value


# The settings a stage can train with otherwise (--pickup-settings, --place-slice-settings).
STAGE_SETTINGS = ("replay_ratio", "batch_size", "grounding_loss", "landmark_swap", "name_swap", "task_swap", "word_dropout")
# Of those, the ones that take a whole number.
INTEGER_STAGE_SETTINGS = ("batch_size",)


def stage_settings(cfg: TrainConfig, stage: str) -> dict[str, float | int]:
    """What ``--<stage>-settings`` sets, parsed; SystemExit naming the flag and what it accepts."""
    flag = f"--{stage.replace('_', '-')}-settings"
    text = getattr(cfg, f"{stage}_settings")
    out: dict[str, float] = {}
    for item, key, sep, value in _settings_items(text):
        if not sep or key not in STAGE_SETTINGS:
            raise SystemExit(f"{flag} takes key=value pairs separated by commas, with keys from "
                             f"{', '.join(STAGE_SETTINGS)}; got {item!r} in {text!r}")
        if key in out:
            raise SystemExit(f"{flag} sets {key} twice in {text!r}")
        try:
            out[key] = int(value) if key in INTEGER_STAGE_SETTINGS else float(value)
        except ValueError:
            kind = "a whole number" if key in INTEGER_STAGE_SETTINGS else "a number"
            raise SystemExit(f"{flag}: {key} takes {kind}, got {value!r} in {text!r}") from None
    return out


def stage_config(cfg: TrainConfig, stage: str) -> TrainConfig:
    """The settings a stage trains with: the run's, with those its ``--<stage>-settings`` gives."""
    return dataclasses.replace(cfg, **stage_settings(cfg, stage))


def stages_of(cfg: TrainConfig) -> list[str]:
    return [s.strip() for s in cfg.curriculum.split(",") if s.strip()]


def check_config(cfg: TrainConfig) -> list[str]:
    """The curriculum's stages; SystemExit with a message naming a bad setting and what is accepted."""
    from agent.models import ENCODERS, MODEL_NAMES, TEXT_ENCODERS  # torch: only when training

    if cfg.mode not in MODES:
        raise SystemExit(f"--mode must be one of {', '.join(MODES)}, got {cfg.mode!r}")
    if cfg.model not in MODEL_NAMES:
        raise SystemExit(f"--model must be one of {', '.join(MODEL_NAMES)}, got {cfg.model!r}")
    if cfg.encoder not in (*ENCODERS, "auto"):
        raise SystemExit(f"--encoder must be one of {', '.join(ENCODERS)} or auto, got {cfg.encoder!r}")
    if cfg.text_encoder not in TEXT_ENCODERS:
        raise SystemExit(f"--text-encoder must be one of {', '.join(TEXT_ENCODERS)}, got {cfg.text_encoder!r}")
    stages = stages_of(cfg)
    bad = [s for s in stages if s not in STAGES]
    if not stages or bad:
        raise SystemExit(f"--curriculum takes stages from {', '.join(STAGES)}, got {cfg.curriculum!r}")
    if cfg.explore_mask not in ("objects", "env"):
        raise SystemExit(f"--explore-mask must be objects or env, got {cfg.explore_mask!r}")
    if str(cfg.amp_bf16).strip().lower() not in ("auto", "on", "off", "true", "false", "1", "0", "yes", "no"):
        raise SystemExit(f"--amp-bf16 must be auto, on or off; got {cfg.amp_bf16!r}")
    if not 0.0 <= cfg.word_dropout < 1.0:
        raise SystemExit(f"--word-dropout must be in [0, 1), got {cfg.word_dropout}")
    for name in ("name_swap", "task_swap", "landmark_swap", "pickup_share"):
        if not 0.0 <= getattr(cfg, name) <= 1.0:
            raise SystemExit(f"--{name.replace('_', '-')} must be a probability in [0, 1], got {getattr(cfg, name)}")
    if cfg.pickup_share == 1.0 and "place_slice" in stages:
        raise SystemExit("--pickup-share 1 would leave the place/slice stage no place or slice episode: give a share < 1")
    if cfg.average_horizon != 0 and cfg.average_horizon < 4:
        raise SystemExit(f"--average-horizon must be 0 (no average) or at least 4 updates, got {cfg.average_horizon}")
    if cfg.vector not in ("async", "sync"):
        raise SystemExit(f"--vector must be async or sync, got {cfg.vector!r}")
    for name, least in (("num_envs", 1), ("batch_size", 1), ("buffer_size", 1), ("torch_threads", 1), ("n_step", 1),
                        ("target_update_period", 1), ("log_every", 1)):
        if getattr(cfg, name) < least:
            raise SystemExit(f"--{name.replace('_', '-')} must be an integer >= {least}, got {getattr(cfg, name)}")
    if not cfg.grounding_loss >= 0:
        raise SystemExit(f"--grounding-loss must be a weight >= 0 (0: off), got {cfg.grounding_loss}")
    if cfg.grounding_loss > 0 and cfg.model not in GROUNDED_MODELS:
        raise SystemExit(f"--grounding-loss trains the cross-modal attention's object logits, which models "
                         f"{', '.join(GROUNDED_MODELS)} have and model {cfg.model} has not; use --grounding-loss 0 "
                         f"with it")
    if not cfg.replay_ratio >= 0:
        raise SystemExit(f"--replay-ratio must be >= 0 (updates per env step), got {cfg.replay_ratio}")
    if cfg.mode == "end_to_end" and cfg.encoder_weights:
        raise SystemExit("--encoder-weights is for --mode frozen; end to end the CNN starts from random weights")
    for stage in STAGES:  # also a stage this curriculum leaves out: its settings are checked all the same
        overrides = stage_settings(cfg, stage)
        if overrides:
            try:
                check_config(dataclasses.replace(cfg, **overrides, pickup_settings="", place_slice_settings=""))
            except SystemExit as err:
                raise SystemExit(f"--{stage.replace('_', '-')}-settings {getattr(cfg, f'{stage}_settings')!r}: "
                                 f"{err}") from None
    return stages
