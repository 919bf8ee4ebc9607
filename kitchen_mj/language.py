"""Language data and tokenizer for kitchen_mj.

The instruction file ``kitchen_mj/data/instructions.json`` holds five
free-form English descriptions for each of the 35 task types (10 *pickup*,
15 *place*, 10 *slice*).  Each description carries a split that follows the
paper's evaluation protocol:

* ``train``       -- four descriptions of every seen task type (pickup and
  seen place/slice types); the only text the agent is trained on.
* ``unseen_desc`` -- the fifth description of every seen task type.
* ``obj_obj``     -- all descriptions of task types built from an unseen
  combination of (individually seen) objects.
* ``task_obj``    -- all descriptions of task types that combine a task with
  an object never seen in that task during training.

The vocabulary used by the agent (:func:`default_vocabulary`) is built from the
``train`` split only, so words that appear only in held-out descriptions map to
``<unk>``.  Nothing here depends on torch.
"""

from __future__ import annotations

import functools
import json
import os
import re
import string
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

__all__ = [
    "PAD",
    "UNK",
    "MAX_TOKENS",
    "SPLITS",
    "TASK_TYPES",
    "DEFAULT_PATH",
    "Description",
    "load_instructions",
    "descriptions",
    "tokenize",
    "words_read",
    "Vocabulary",
    "default_vocabulary",
    "CHARSET",
    "sanitize",
    "PICKUP_OBJECT_NAMES",
    "mentions_pickup_object",
    "rename_pickup_object",
    "renamed_pickup_descriptions",
    "has_landmark",
    "swap_landmarks",
]

PAD, UNK = 0, 1
PAD_WORD, UNK_WORD = "<pad>", "<unk>"
MAX_TOKENS = 32
SPLITS = ("train", "unseen_desc", "obj_obj", "task_obj")
FILE_VERSION = 1

DEFAULT_PATH = Path(__file__).resolve().parent / "data" / "instructions.json"

#: The 35 task types of the paper (Table 2 plus the 10 pickup types).
TASK_TYPES: tuple[str, ...] = (
    # pickup
    "pickup apple", "pickup bread", "pickup tomato", "pickup potato",
    "pickup lettuce", "pickup spoon", "pickup knife", "pickup butterknife",
    "pickup plate", "pickup pot",
    # seen place
    "place apple in plate", "place butterknife in plate", "place spoon in plate",
    "place butterknife in pan", "place potato in pan", "place spoon in pan",
    "place apple in pot", "place butterknife in pot", "place potato in pot",
    # seen slice
    "slice apple with knife", "slice tomato with knife", "slice bread with knife",
    "slice apple with butterknife", "slice potato with butterknife",
    "slice bread with butterknife",
    # unseen, obj-obj
    "place potato in plate", "place apple in pan", "place spoon in pot",
    "slice potato with knife", "slice tomato with butterknife",
    # unseen, task-obj
    "place knife in plate", "place knife in pan", "place knife in pot",
    "slice lettuce with knife", "slice lettuce with butterknife",
)


@dataclass(frozen=True)
class Description:
    """One natural-language description of a task type."""

    task: str
    text: str
    split: str
    index: int  # position (0-4) of the description within its task type


# --------------------------------------------------------------------------
# Tokenizer
# --------------------------------------------------------------------------

# Text is NFKC-normalised and lowercased; a token is then a maximal run of
# letters or digits (any script).  Everything else (punctuation, whitespace,
# symbols, emoji, control characters) separates tokens.  Apostrophes inside a
# word are dropped first so "fridge's" stays a single token.
_APOSTROPHE_RE = re.compile(r"(?<=[^\W_])['\u2019](?=[^\W_])")
_TOKEN_RE = re.compile(r"[^\W_]+")


def tokenize(text: str) -> list[str]:
    """Split ``text`` into lowercase word/number tokens; punctuation is dropped.

    Works on any ``str`` (empty, very long, non-ASCII, control characters);
    anything that is not a ``str`` raises ``TypeError``.
    """
    if not isinstance(text, str):
        raise TypeError(f"tokenize() expects str, got {type(text).__name__}")
    # NFKC folds compatibility forms (full-width letters, ligatures) first.
    text = _APOSTROPHE_RE.sub("", unicodedata.normalize("NFKC", text).lower())
    return _TOKEN_RE.findall(text)


def words_read(text: str) -> list[str]:
    """The words a model reads of ``text``, one per token position: its tokens up to
    ``MAX_TOKENS``, or ``["<unk>"]`` for text with no word (what a text attention weighs)."""
    return tokenize(text)[:MAX_TOKENS] or [UNK_WORD]


# --------------------------------------------------------------------------
# Instruction file
# --------------------------------------------------------------------------


def _resolve(path: str | os.PathLike | None) -> Path:
    return DEFAULT_PATH if path is None else Path(path).expanduser().resolve()


def load_instructions(
    path: str | os.PathLike | None = None,
) -> dict[str, tuple[Description, ...]]:
    """Load and validate an instruction file (default: the packaged one).

    Returns ``{task type: (Description, ...)}`` with task types sorted.  The
    parsed file is cached (keyed by path, modification time and size); each
    call returns a fresh dict over the same immutable tuples.  A missing,
    unreadable or malformed file raises ``ValueError`` naming the file and the
    problem.
    """
    p = _resolve(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise ValueError(f"instruction file {str(p)!r} cannot be read: {exc}") from exc
    return dict(_load_cached(str(p), st.st_mtime_ns, st.st_size))


@functools.lru_cache(maxsize=16)
def _load_cached(path: str, _mtime_ns: int, _size: int) -> Mapping[str, tuple[Description, ...]]:
    def bad(msg: str) -> ValueError:
        return ValueError(f"instruction file {path!r}: {msg}")

    try:
        with open(path, "r", encoding="utf-8") as fh:
            raw = fh.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise bad(f"cannot be read ({exc})") from exc
    try:
        data = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise bad(f"is not valid JSON ({exc})") from exc

    if not isinstance(data, dict):
        raise bad(f"top level must be an object, got {type(data).__name__}")
    if data.get("version") != FILE_VERSION:
        raise bad(f"'version' must be {FILE_VERSION}, got {data.get('version')!r}")
    tasks = data.get("tasks")
    if not isinstance(tasks, dict) or not tasks:
        raise bad("'tasks' must be a non-empty object mapping task type -> list of descriptions")

    out: dict[str, tuple[Description, ...]] = {}
    for task in sorted(tasks):
        entries = tasks[task]
        if not task.strip():
            raise bad("empty task type name")
        if not isinstance(entries, list) or not entries:
            raise bad(f"task {task!r}: descriptions must be a non-empty list")
        seen_texts: set[str] = set()
        descs = []
        for i, entry in enumerate(entries):
            where = f"task {task!r}, entry {i}"
            if not isinstance(entry, dict):
                raise bad(f"{where}: must be an object with 'text' and 'split'")
            extra = set(entry) - {"text", "split"}
            if extra:
                raise bad(f"{where}: unexpected keys {sorted(extra)}")
            text, split = entry.get("text"), entry.get("split")
            if not isinstance(text, str) or not tokenize(text):
                raise bad(f"{where}: 'text' must be a string containing at least one word")
            if split not in SPLITS:
                raise bad(f"{where}: 'split' is {split!r}, must be one of {list(SPLITS)}")
            key = " ".join(tokenize(text))
            if key in seen_texts:
                raise bad(f"{where}: duplicate description {text!r}")
            seen_texts.add(key)
            descs.append(Description(task=task, text=text, split=split, index=i))
        out[task] = tuple(descs)
    return out


def descriptions(
    split: str | None = None,
    task: str | None = None,
    path: str | os.PathLike | None = None,
) -> tuple[Description, ...]:
    """All descriptions, optionally filtered by ``split`` and/or ``task``.

    Ordered by task type (sorted) then by index.  An unknown ``split`` or
    ``task`` raises ``ValueError``.
    """
    if split is not None and split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; valid splits are {list(SPLITS)}")
    data = load_instructions(path)
    if task is not None:
        if task not in data:
            raise ValueError(f"unknown task type {task!r}; known task types are {sorted(data)}")
        pool: Iterable[Description] = data[task]
    else:
        pool = (d for ds in data.values() for d in ds)
    return tuple(d for d in pool if split is None or d.split == split)


# --------------------------------------------------------------------------
# Vocabulary
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Vocabulary:
    """Word <-> id table.  ``words[0] == "<pad>"``, ``words[1] == "<unk>"``,
    the remaining words are unique and sorted."""

    words: tuple[str, ...]
    _index: Mapping[str, int] = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        words = tuple(self.words)
        if len(words) < 2 or words[0] != PAD_WORD or words[1] != UNK_WORD:
            raise ValueError(f"vocabulary must start with {PAD_WORD!r}, {UNK_WORD!r}")
        rest = words[2:]
        if not all(isinstance(w, str) and w for w in rest):
            raise ValueError("vocabulary words must be non-empty strings")
        if list(rest) != sorted(set(rest)):
            raise ValueError("vocabulary words after <pad>/<unk> must be unique and sorted")
        if PAD_WORD in rest or UNK_WORD in rest:
            raise ValueError("special tokens may appear only at positions 0 and 1")
        object.__setattr__(self, "words", words)
        object.__setattr__(self, "_index", {w: i for i, w in enumerate(words)})

    @classmethod
    def from_texts(cls, texts: Iterable[str]) -> "Vocabulary":
        if isinstance(texts, str):
            raise TypeError("from_texts() expects an iterable of strings, not a single str")
        found: set[str] = set()
        for t in texts:
            found.update(tokenize(t))
        return cls((PAD_WORD, UNK_WORD, *sorted(found)))

    def __len__(self) -> int:
        return len(self.words)

    def __contains__(self, word: object) -> bool:
        return isinstance(word, str) and word in self._index

    def index(self, word: str) -> int:
        """Id of ``word`` (``UNK`` if unknown)."""
        return self._index.get(word, UNK)

    def encode(self, text: str, max_len: int = MAX_TOKENS) -> np.ndarray:
        """Encode ``text`` to an int64 array of shape ``(max_len,)``.

        Unknown words become ``UNK``, the sequence is truncated to ``max_len``
        and right-padded with ``PAD``.  Text with no words encodes to
        ``[UNK, PAD, ...]`` so there is always at least one real token.
        """
        if isinstance(max_len, bool) or not isinstance(max_len, (int, np.integer)) or max_len < 1:
            raise ValueError(f"max_len must be a positive int, got {max_len!r}")
        max_len = int(max_len)
        ids = [self._index.get(w, UNK) for w in tokenize(text)[:max_len]] or [UNK]
        out = np.zeros(max_len, dtype=np.int64)
        out[: len(ids)] = ids
        return out

    def decode(self, ids: Sequence[int] | np.ndarray) -> list[str]:
        """Map ids back to words, dropping ``PAD``.  Out-of-range ids raise."""
        arr = np.asarray(ids).reshape(-1)
        if arr.size and not np.issubdtype(arr.dtype, np.integer):
            raise TypeError(f"decode() expects integer ids, got dtype {arr.dtype}")
        words = []
        for i in arr.tolist():
            if i == PAD:
                continue
            if not 0 <= i < len(self.words):
                raise ValueError(f"token id {i} out of range for vocabulary of size {len(self)}")
            words.append(self.words[i])
        return words


@functools.lru_cache(maxsize=1)
def default_vocabulary() -> Vocabulary:
    """Vocabulary of the packaged file, built from ``train`` descriptions only."""
    return Vocabulary.from_texts(d.text for d in descriptions(split="train"))


# --------------------------------------------------------------------------
# Character set (for a gymnasium ``Text`` space)
# --------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _charset() -> str:
    # every printable ASCII character, so users' own paraphrases survive intact
    chars = set(string.ascii_letters + string.digits + string.punctuation + " ")
    for d in descriptions():
        chars.update(d.text)
    return "".join(sorted(chars))


def __getattr__(name: str):  # PEP 562: CHARSET is computed on first access
    if name == "CHARSET":
        return _charset()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def sanitize(text: str, max_chars: int) -> str:
    """Replace characters outside ``CHARSET`` with a space and clip the
    result to ``max_chars`` characters, so it fits a gymnasium ``Text`` space
    built with ``charset=CHARSET``."""
    if not isinstance(text, str):
        raise TypeError(f"sanitize() expects str, got {type(text).__name__}")
    if isinstance(max_chars, bool) or not isinstance(max_chars, (int, np.integer)) or max_chars < 0:
        raise ValueError(f"max_chars must be a non-negative int, got {max_chars!r}")
    allowed = frozenset(_charset())
    # fold accents first ("café" -> "cafe"), then blank whatever is left outside the charset
    folded = "".join(c for c in unicodedata.normalize("NFKD", text) if not unicodedata.combining(c))
    return "".join(c if c in allowed else " " for c in folded[: int(max_chars)])


# --------------------------------------------------------------------------
# Object-name swaps (a training-time augmentation of the pickup descriptions)
# --------------------------------------------------------------------------

#: How the descriptions name each pickup task's object: (pattern of its mentions, the name put in
#: when another description is renamed to it). "knife" alone is the kitchen knife; the butter
#: knife is always "butter knife".
PICKUP_OBJECT_NAMES: Mapping[str, tuple[str, str]] = {
    "apple": (r"apple", "apple"),
    "bread": (r"loaf of bread|bread", "bread"),
    "butterknife": (r"butter knife", "butter knife"),
    "knife": (r"(?<!butter )knife", "knife"),
    "lettuce": (r"lettuce", "lettuce"),
    "plate": (r"plate", "plate"),
    "pot": (r"pot", "pot"),
    "potato": (r"potato", "potato"),
    "spoon": (r"spoon", "spoon"),
    "tomato": (r"tomato", "tomato"),
}


@functools.lru_cache(maxsize=None)
def _mention(obj: str) -> re.Pattern:
    """The whole-word, case-blind pattern of the pickup object's mentions (``PICKUP_OBJECT_NAMES``)."""
    if obj not in PICKUP_OBJECT_NAMES:
        raise ValueError(f"unknown pickup object {obj!r}; valid: {', '.join(PICKUP_OBJECT_NAMES)}")
    return re.compile(rf"\b(?:{PICKUP_OBJECT_NAMES[obj][0]})\b", re.IGNORECASE)


def mentions_pickup_object(text: str, obj: str) -> bool:
    """Whether ``text`` names the pickup object ``obj`` (a key of ``PICKUP_OBJECT_NAMES``)."""
    return _mention(obj).search(text) is not None


def rename_pickup_object(text: str, old: str, new: str) -> str:
    """``text``, a description of "pickup <old>", with every mention of that object renamed to
    ``new`` (both keys of ``PICKUP_OBJECT_NAMES``); other objects' names are left alone. A
    text that never names ``old`` raises ``ValueError``."""
    _mention(new)  # checks the name
    out, n = _mention(old).subn(PICKUP_OBJECT_NAMES[new][1], text)
    if n == 0:
        raise ValueError(f"{text!r} does not name the {old}")
    return out


@functools.lru_cache(maxsize=None)
def renamed_pickup_descriptions(obj: str) -> tuple[str, ...]:
    """Every ``train`` description of every pickup task, with its object renamed to ``obj``
    (the object's own descriptions unchanged): 40 descriptions of "pickup <obj>" made only from
    training text, so no held-out word or description enters through them."""
    _mention(obj)  # checks the name
    out = []
    for old in sorted(PICKUP_OBJECT_NAMES):
        for d in descriptions(split="train", task=f"pickup {old}"):
            out.append(d.text if old == obj else rename_pickup_object(d.text, old, obj))
    return tuple(out)


#: The landmarks of the pickup tasks' training descriptions: a noun phrase, article included, that
#: says where the object is ("the chrome toaster", "the sink") and is not itself a pickup object.
LANDMARK_PHRASE = re.compile(
    r"\bthe (?:(?:chrome|grey|tall white|black|four) )?"
    r"(?:sink|toaster|microwave|trashcan|lamp|fridge|stove|oven|spatula|fork|salt and pepper shakers|"
    r"vegetables|burners|cooktop)\b", re.IGNORECASE)

#: What ``swap_landmarks`` puts in a landmark's place: the pickup objects' names and two more of the
#: kitchen's objects that the training descriptions name (all training words).
LANDMARK_NAMES: Mapping[str, str] = {**{o: name for o, (_, name) in PICKUP_OBJECT_NAMES.items()},
                                     "pan": "frying pan", "mug": "mug"}


def has_landmark(text: str) -> bool:
    """Whether ``text`` has a landmark phrase that ``swap_landmarks`` would replace."""
    return LANDMARK_PHRASE.search(text) is not None


def swap_landmarks(text: str, obj: str, rng) -> str:
    """``text``, a description of "pickup <obj>", with each landmark phrase (``LANDMARK_PHRASE``)
    replaced by "the <name>" of another object, drawn with ``rng`` (a numpy Generator) from
    ``LANDMARK_NAMES`` without ``obj`` and without repeats. A training-time augmentation: in the
    training text a pickup object is almost never named beside the one to take, so an agent learns
    that any object name it reads is the target; this puts other objects' names where the landmarks
    were, so the sentence's role, not the name's presence, says which to take. The landmark is false
    then (the tomato is not beside the toaster); the words are all training words. Text without a
    landmark comes back unchanged."""
    _mention(obj)  # checks the name
    phrases = LANDMARK_PHRASE.findall(text)
    if not phrases:
        return text
    names = [n for o, n in LANDMARK_NAMES.items() if o != obj]
    picks = iter(rng.choice(len(names), size=len(phrases), replace=False))
    return LANDMARK_PHRASE.sub(lambda m: f"the {names[next(picks)]}", text)


# --------------------------------------------------------------------------
# Task renaming (the same augmentation for the two-subgoal task types)
# --------------------------------------------------------------------------

#: How the descriptions of the place and slice tasks name each object that fills one of their two
#: roles: the pickup names, plus the pan ("frying pan") and the bread as "the loaf" alone.
TASK_OBJECT_NAMES: Mapping[str, tuple[str, str]] = {
    **PICKUP_OBJECT_NAMES,
    "bread": (r"loaf of bread|bread|loaf", "bread"),
    "pan": (r"frying pan|pan", "pan"),
}


def _seen_two_subgoal_task(task: str) -> tuple[str, str, str]:
    """(verb, object, target) of a seen place or slice task type, else ``ValueError``."""
    from kitchen_mj import tasks as tasks_mod  # tasks imports world; language stays import-light

    t = tasks_mod.TASKS_BY_NAME.get(task)
    if t is None or t.tag != "seen":
        seen = [x.name for x in tasks_mod.TASKS if x.tag == "seen"]
        raise ValueError(f"task renaming is for the seen place and slice task types (an unseen one would "
                         f"leak into training); got {task!r}; valid: {', '.join(seen)}")
    return t.kind, t.obj, t.target


def rename_task_objects(text: str, old: Mapping[str, str]) -> str:
    """``text`` with every mention of each key of ``old`` (a ``TASK_OBJECT_NAMES`` key) renamed to
    its value, all in one pass (so apple -> potato and potato -> apple swap). Each old object must
    be named, else ``ValueError``; other objects' names are left alone."""
    for o in (*old, *old.values()):
        if o not in TASK_OBJECT_NAMES:
            raise ValueError(f"unknown object {o!r}; valid: {', '.join(TASK_OBJECT_NAMES)}")
    groups = {f"o{i}": o for i, o in enumerate(old)}
    pattern = re.compile("|".join(rf"(?P<{g}>\b(?:{TASK_OBJECT_NAMES[o][0]})\b)" for g, o in groups.items()),
                         re.IGNORECASE)
    seen: set[str] = set()

    def put(m: re.Match) -> str:
        seen.add(groups[m.lastgroup])
        return TASK_OBJECT_NAMES[old[groups[m.lastgroup]]][1]

    out = pattern.sub(put, text)
    missing = [o for o in old if o not in seen]
    if missing:
        raise ValueError(f"{text!r} does not name the {' or the '.join(missing)}")
    return out


@functools.lru_cache(maxsize=None)
def renamed_task_descriptions(task: str) -> tuple[str, ...]:
    """Every ``train`` description of every seen task type of ``task``'s kind (place or slice), with
    its two objects renamed to ``task``'s (its own four unchanged): descriptions of a seen task made
    only from training text, so no held-out description or task type enters through them. A
    description that already names one of the new objects in another role (a landmark: "the potato
    between the lettuce and the tomato", renamed to slice the tomato) is left out, as it would
    name that object twice."""
    from kitchen_mj import tasks as tasks_mod

    kind, obj, target = _seen_two_subgoal_task(task)
    out = []
    for t in tasks_mod.TASKS:
        if t.tag != "seen" or t.kind != kind:
            continue
        for d in descriptions(split="train", task=t.name):
            if t.name == task:
                out.append(d.text)
                continue
            rename = {t.obj: obj, t.target: target}
            landmarks = [new for old, new in rename.items() if new not in rename
                         and re.search(rf"\b(?:{TASK_OBJECT_NAMES[new][0]})\b", d.text, re.IGNORECASE)]
            if not landmarks:
                out.append(rename_task_objects(d.text, rename))
    return tuple(out)
