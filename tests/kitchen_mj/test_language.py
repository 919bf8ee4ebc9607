"""Tests for kitchen_mj.language and the packaged instruction file."""

from __future__ import annotations

import json
import re
from collections import Counter

import numpy as np
import pytest

from kitchen_mj import language as L
from kitchen_mj.language import (
    MAX_TOKENS,
    PAD,
    SPLITS,
    TASK_TYPES,
    UNK,
    Description,
    Vocabulary,
    default_vocabulary,
    descriptions,
    load_instructions,
    sanitize,
    tokenize,
)

PICKUP = [t for t in TASK_TYPES if t.startswith("pickup ")]
SEEN_LONG = TASK_TYPES[10:25]
OBJ_OBJ = (
    "place potato in plate", "place apple in pan", "place spoon in pot",
    "slice potato with knife", "slice tomato with butterknife",
)
TASK_OBJ = (
    "place knife in plate", "place knife in pan", "place knife in pot",
    "slice lettuce with knife", "slice lettuce with butterknife",
)

# How a person may name each object; each alternative is a token sequence.
SYNONYMS = {
    "apple": [["apple"]],
    "bread": [["bread"], ["loaf"]],
    "tomato": [["tomato"]],
    "potato": [["potato"]],
    "lettuce": [["lettuce"]],
    "spoon": [["spoon"]],
    "knife": [["knife"]],  # checked separately: must not be "butter knife"
    "butterknife": [["butter", "knife"], ["butterknife"]],
    "plate": [["plate"]],
    "pot": [["pot"]],
    "pan": [["pan"], ["skillet"]],
}


def _objects(task: str) -> list[str]:
    words = task.split()
    if words[0] == "pickup":
        return [words[1]]
    return [words[1], words[3]]


def _has_phrase(tokens: list[str], phrase: list[str]) -> bool:
    n = len(phrase)
    return any(tokens[i : i + n] == phrase for i in range(len(tokens) - n + 1))


def _mentions(tokens: list[str], obj: str) -> bool:
    if obj == "knife":  # a plain knife, not the butter knife
        return any(w == "knife" and (i == 0 or tokens[i - 1] != "butter") for i, w in enumerate(tokens))
    return any(_has_phrase(tokens, p) for p in SYNONYMS[obj])


# ---------------------------------------------------------------- the data


def test_task_types_and_counts():
    data = load_instructions()
    assert len(TASK_TYPES) == 35 and len(set(TASK_TYPES)) == 35
    assert sorted(data) == sorted(TASK_TYPES)
    for task, descs in data.items():
        assert len(descs) == 5, task
        assert [d.index for d in descs] == list(range(5))
        assert all(isinstance(d, Description) and d.task == task for d in descs)
        assert len({" ".join(tokenize(d.text)) for d in descs}) == 5, task
    assert len(descriptions()) == 175


def test_file_is_canonical_json(tmp_path):
    raw = L.DEFAULT_PATH.read_text(encoding="utf-8")
    data = json.loads(raw)
    assert data["version"] == 1
    assert list(data["tasks"]) == sorted(data["tasks"])
    assert raw.rstrip("\n") == json.dumps(data, indent=2, sort_keys=True)


def test_split_protocol():
    data = load_instructions()
    held_positions = set()
    for task in PICKUP + list(SEEN_LONG):
        splits = [d.split for d in data[task]]
        assert Counter(splits) == {"train": 4, "unseen_desc": 1}, task
        held_positions.add(splits.index("unseen_desc"))
    assert len(held_positions) >= 3  # the held-out position varies
    for task in OBJ_OBJ:
        assert [d.split for d in data[task]] == ["obj_obj"] * 5, task
    for task in TASK_OBJ:
        assert [d.split for d in data[task]] == ["task_obj"] * 5, task
    counts = Counter(d.split for d in descriptions())
    assert counts == {"train": 100, "unseen_desc": 25, "obj_obj": 25, "task_obj": 25}
    for split in SPLITS:
        assert all(d.split == split for d in descriptions(split=split))


def test_descriptions_mention_their_objects():
    for d in descriptions():
        toks = tokenize(d.text)
        for obj in _objects(d.task):
            assert _mentions(toks, obj), (d.task, d.text, obj)
        # A plain-knife task never mentions the butter knife (ambiguous).
        if "knife" in _objects(d.task):
            assert not _has_phrase(toks, ["butter", "knife"]), d.text
        # pot and pan are different containers.
        objs = _objects(d.task)
        if "pot" in objs:
            assert not _mentions(toks, "pan"), d.text
        if "pan" in objs:
            assert not _mentions(toks, "pot"), d.text


def test_length_and_vocabulary_size():
    lengths = [len(tokenize(d.text)) for d in descriptions()]
    assert 9 <= np.mean(lengths) <= 15
    assert min(lengths) >= 4 and max(lengths) <= 25
    assert max(lengths) <= MAX_TOKENS
    all_words = {w for d in descriptions() for w in tokenize(d.text)}
    assert len(all_words) <= 400
    assert len(default_vocabulary()) <= 402


def test_verb_variety():
    words = Counter(w for d in descriptions() for w in tokenize(d.text))
    for verb in ("grab", "get", "take", "pick", "fetch", "put", "place", "move",
                 "drop", "set", "bring", "cut", "slice", "chop"):
        assert words[verb] > 0, verb
    assert any(tokenize(d.text)[0] == "first" for d in descriptions())


def test_filters():
    assert len(descriptions(task="pickup apple")) == 5
    assert len(descriptions(split="train", task="pickup apple")) == 4
    assert descriptions(split="unseen_desc", task="place knife in pot") == ()
    with pytest.raises(ValueError, match="unknown task"):
        descriptions(task="juggle apples")


def test_unknown_split_names_valid_ones():
    with pytest.raises(ValueError) as exc:
        descriptions(split="validation")
    for s in SPLITS:
        assert s in str(exc.value)


def test_load_returns_fresh_dict():
    a = load_instructions()
    a.clear()
    assert len(load_instructions()) == 35


# ------------------------------------------------------- file validation


def _write(tmp_path, content, name="instructions.json"):
    p = tmp_path / name
    p.write_text(content if isinstance(content, str) else json.dumps(content), encoding="utf-8")
    return p


def test_corrupt_json_names_the_file(tmp_path):
    p = _write(tmp_path, '{"version": 1, "tasks": {"pickup apple": [', "broken.json")
    with pytest.raises(ValueError, match="broken.json"):
        load_instructions(p)


def test_missing_file_names_the_file(tmp_path):
    with pytest.raises(ValueError, match="nowhere.json"):
        load_instructions(tmp_path / "nowhere.json")


@pytest.mark.parametrize(
    "content, problem",
    [
        ([], "top level"),
        ({"version": 2, "tasks": {}}, "version"),
        ({"version": 1}, "tasks"),
        ({"version": 1, "tasks": {"pickup apple": []}}, "non-empty list"),
        ({"version": 1, "tasks": {"pickup apple": ["grab it"]}}, "entry 0"),
        ({"version": 1, "tasks": {"pickup apple": [{"text": "grab the apple", "split": "dev"}]}}, "split"),
        ({"version": 1, "tasks": {"pickup apple": [{"text": "?!", "split": "train"}]}}, "text"),
        ({"version": 1, "tasks": {"pickup apple": [{"text": 3, "split": "train"}]}}, "text"),
        ({"version": 1, "tasks": {"pickup apple": [{"text": "a b", "split": "train", "x": 1}]}}, "unexpected"),
        ({"version": 1, "tasks": {"pickup apple": [{"text": "Get apple", "split": "train"},
                                                    {"text": "get apple.", "split": "train"}]}}, "duplicate"),
    ],
)
def test_bad_entries_raise(tmp_path, content, problem):
    p = _write(tmp_path, content, "bad.json")
    with pytest.raises(ValueError) as exc:
        load_instructions(p)
    assert "bad.json" in str(exc.value)
    assert problem in str(exc.value)


def test_valid_custom_file(tmp_path):
    p = _write(tmp_path, {"version": 1, "tasks": {
        "pickup apple": [{"text": "Get the apple", "split": "train"},
                         {"text": "Apple, please", "split": "unseen_desc"}]}})
    data = load_instructions(p)
    assert data == {"pickup apple": (
        Description("pickup apple", "Get the apple", "train", 0),
        Description("pickup apple", "Apple, please", "unseen_desc", 1))}
    assert descriptions(split="unseen_desc", path=p)[0].text == "Apple, please"


# --------------------------------------------------------------- tokenizer


def test_tokenize_basics():
    assert tokenize("Grab the RED apple, then put it in the pot!") == [
        "grab", "the", "red", "apple", "then", "put", "it", "in", "the", "pot"]
    assert tokenize("cut it into 4 pieces") == ["cut", "it", "into", "4", "pieces"]
    assert tokenize("butter-knife") == ["butter", "knife"]
    assert tokenize("the fridge's door") == ["the", "fridges", "door"]
    assert tokenize("") == []
    assert tokenize("?!... ,;") == []
    assert tokenize("under_score") == ["under", "score"]
    assert tokenize("ＡＰＰＬＥ") == ["apple"]  # full-width folded by NFKC


@pytest.mark.parametrize("bad", [None, 3, b"apple", ["apple"]])
def test_tokenize_rejects_non_str(bad):
    with pytest.raises(TypeError):
        tokenize(bad)


# -------------------------------------------------------------- vocabulary


def test_vocabulary_layout():
    v = default_vocabulary()
    assert v is default_vocabulary()  # cached
    assert v.words[0] == "<pad>" and v.words[1] == "<unk>"
    assert list(v.words[2:]) == sorted(set(v.words[2:]))
    assert "apple" in v and "zebra" not in v and 5 not in v
    with pytest.raises(Exception):
        v.words = ()  # frozen
    with pytest.raises(ValueError):
        Vocabulary(("b", "a"))
    with pytest.raises(ValueError):
        Vocabulary(("<pad>", "<unk>", "b", "a"))


def test_vocabulary_is_train_only():
    v = default_vocabulary()
    train = {w for d in descriptions(split="train") for w in tokenize(d.text)}
    held = {w for d in descriptions() if d.split != "train" for w in tokenize(d.text)}
    assert set(v.words[2:]) == train
    held_only = held - train
    assert held_only, "expected some words that occur only in held-out descriptions"
    for w in held_only:
        assert w not in v
    word = sorted(held_only)[0]
    assert v.encode(word)[0] == UNK
    # A held-out description containing such a word has an UNK in its encoding.
    d = next(d for d in descriptions() if d.split != "train" and word in tokenize(d.text))
    assert UNK in v.encode(d.text)


def test_all_task_objects_in_train_vocabulary():
    v = default_vocabulary()
    for w in ("apple", "bread", "tomato", "potato", "lettuce", "spoon", "knife",
              "butter", "plate", "pot", "pan"):
        assert w in v, w


def test_encode_decode_roundtrip():
    v = default_vocabulary()
    d = descriptions(split="train")[0]
    ids = v.encode(d.text)
    assert ids.dtype == np.int64 and ids.shape == (MAX_TOKENS,)
    assert v.decode(ids) == tokenize(d.text)
    assert v.decode(list(ids)) == tokenize(d.text)
    n = len(tokenize(d.text))
    assert (ids[n:] == PAD).all() and (ids[:n] != PAD).all()


def test_encode_unknown_and_truncation():
    v = default_vocabulary()
    ids = v.encode("pick up the zucchini")
    assert ids[3] == UNK and ids[4] == PAD
    long_ids = v.encode("apple " * 100, max_len=8)
    assert long_ids.shape == (8,) and (long_ids == v.index("apple")).all()
    assert v.encode("apple", max_len=1).tolist() == [v.index("apple")]
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError):
            v.encode("apple", max_len=bad)
    with pytest.raises(TypeError):
        v.encode(None)
    with pytest.raises(ValueError):
        v.decode([len(v)])


@pytest.mark.parametrize(
    "text",
    ["", "x" * 10_000, "apple " * 2_000, "ünïcödé 🍎", "\n\t\r\x00", "?!.,;:'\"()[]{}-_/\\",
     "   ", "\u200b\ufeff", "ＡＰＰＬＥ", "グラブ the apple"],
)
def test_hostile_text_encodes(text):
    v = default_vocabulary()
    ids = v.encode(text)
    assert isinstance(ids, np.ndarray) and ids.dtype == np.int64 and ids.shape == (MAX_TOKENS,)
    assert ((ids >= 0) & (ids < len(v))).all()
    assert ids[0] != PAD  # at least one real token
    n = int((ids != PAD).sum())
    assert (ids[:n] != PAD).all() and (ids[n:] == PAD).all()
    assert isinstance(v.decode(ids), list)


def test_no_word_text_is_single_unk():
    v = default_vocabulary()
    for t in ("", "...", "\x00\n"):
        assert v.encode(t).tolist() == [UNK] + [PAD] * (MAX_TOKENS - 1)


def test_from_texts():
    v = Vocabulary.from_texts(["Take the pot.", "take THE pan"])
    assert v.words == ("<pad>", "<unk>", "pan", "pot", "take", "the")
    assert len(v) == 6
    assert v.encode("take the spoon", max_len=4).tolist() == [4, 5, UNK, PAD]
    with pytest.raises(TypeError):
        Vocabulary.from_texts("take the pot")


# ----------------------------------------------------------------- charset


def test_charset_covers_descriptions():
    cs = L.CHARSET
    assert " " in cs and len(set(cs)) == len(cs)
    for d in descriptions():
        assert set(d.text) <= set(cs)
        assert sanitize(d.text, 1000) == d.text


@pytest.mark.parametrize("text", ["", "ünïcödé 🍎", "\n\t\r\x00", "x" * 10_000, "Grab the apple!"])
def test_sanitize(text):
    out = sanitize(text, 64)
    assert len(out) <= 64
    assert set(out) <= set(L.CHARSET)
    assert len(out) == min(len(text), 64)


def test_sanitize_rejects_bad_args():
    with pytest.raises(TypeError):
        sanitize(None, 10)
    with pytest.raises(ValueError):
        sanitize("apple", -1)


def test_charset_fits_gymnasium_text_space():
    import gymnasium as gym
    space = gym.spaces.Text(max_length=200, min_length=0, charset=L.CHARSET)
    for d in descriptions():
        assert space.contains(d.text)
    assert space.contains(sanitize("ünïcödé 🍎\n" * 50, 200))


def test_renamed_pickup_descriptions_name_only_the_new_object_and_use_training_words():
    """Each pickup object gets all 40 training descriptions of the pickup tasks, its own four
    unchanged and the others with their object renamed to it; no mention of the old object is
    left, other objects' names are kept, and every word is in the (training) vocabulary."""
    vocab = L.default_vocabulary()
    names = L.PICKUP_OBJECT_NAMES
    assert {f"pickup {o}" for o in names} == {t for t in L.TASK_TYPES if t.startswith("pickup ")}
    for obj in names:
        pool = L.renamed_pickup_descriptions(obj)
        own = [d.text for d in descriptions(split="train", task=f"pickup {obj}")]
        assert len(pool) == 40 and len(own) == 4 and set(own) <= set(pool)
        for text in pool:
            # checked with this file's own list of how objects are named, not the renamer's pattern
            assert _mentions(L.tokenize(text), obj) and L.mentions_pickup_object(text, obj), text
            assert all(w in vocab for w in L.tokenize(text)), text
        for old in names:
            if old != obj:
                for d in descriptions(split="train", task=f"pickup {old}"):
                    renamed = L.rename_pickup_object(d.text, old, obj)
                    assert renamed in pool, renamed
                    assert not _mentions(L.tokenize(renamed), old), (d.text, renamed)
                    assert not L.mentions_pickup_object(renamed, old), (d.text, renamed)
    # distractors stay; "knife" alone is the kitchen knife, never the butter knife
    assert L.rename_pickup_object("Get the leafy lettuce next to the potato.", "lettuce", "tomato") == \
        "Get the leafy tomato next to the potato."
    assert L.rename_pickup_object("Get the butter knife near the knife.", "knife", "spoon") == \
        "Get the butter knife near the spoon."
    assert L.rename_pickup_object("There is a loaf of bread.", "bread", "butterknife") == "There is a butter knife."
    # a name the renamer does not know would leave the old object in the text: it refuses instead
    with pytest.raises(ValueError, match="does not name the bread"):
        L.rename_pickup_object("Pick up the loaf.", "bread", "apple")


def test_rename_pickup_object_refuses_unknown_objects_and_texts_without_the_object():
    with pytest.raises(ValueError, match="does not name the apple"):
        L.rename_pickup_object("Pick up the spoon.", "apple", "pot")
    with pytest.raises(ValueError, match="unknown pickup object 'fork'"):
        L.rename_pickup_object("Pick up the fork.", "fork", "pot")
    with pytest.raises(ValueError, match="valid: apple"):
        L.renamed_pickup_descriptions("pan")


def test_renamed_task_descriptions_rename_both_objects_into_seen_types_only():
    """Each seen place or slice type gets the training descriptions of the seen types of its kind
    with both objects renamed to its own (its own four unchanged): each names its two objects, no
    old object is left in either role, every word is a training word, no held-out description is
    among them, and a description that names a new object as a landmark is left out."""
    from kitchen_mj import tasks as tasks_mod

    vocab = L.default_vocabulary()
    held_out = {d.text for d in descriptions() if d.split != "train"}
    seen = [t for t in tasks_mod.TASKS if t.tag == "seen"]
    assert len(seen) == 15
    for t in seen:
        pool = L.renamed_task_descriptions(t.name)
        own = [d.text for d in descriptions(split="train", task=t.name)]
        same_kind = [s for s in seen if s.kind == t.kind]
        assert set(own) <= set(pool) and len(own) == 4
        assert 4 * len(same_kind) - 6 <= len(pool) <= 4 * len(same_kind), (t.name, len(pool))
        for text in pool:
            tokens = L.tokenize(text)
            assert _mentions(tokens, t.obj) and _mentions(tokens, t.target), (t.name, text)
            assert all(w in vocab for w in tokens), text
            assert text not in held_out, text
        for s in same_kind:
            if s is t:
                continue
            for d in descriptions(split="train", task=s.name):
                new = {t.obj, t.target} - {s.obj, s.target}
                if any(_mentions(L.tokenize(d.text), o) for o in new):  # a landmark already: left out
                    continue
                renamed = L.rename_task_objects(d.text, {s.obj: t.obj, s.target: t.target})
                assert renamed in pool, renamed
                for gone in {s.obj, s.target} - {t.obj, t.target}:
                    assert not _mentions(L.tokenize(renamed), gone), (d.text, renamed)
    # both roles at once: apple -> potato and potato -> apple would swap, not collapse
    assert L.rename_task_objects("Put the apple by the potato.", {"apple": "potato", "potato": "apple"}) == \
        "Put the potato by the apple."
    assert L.rename_task_objects("Cut the loaf with the butter knife.", {"bread": "tomato", "butterknife": "knife"}) == \
        "Cut the tomato with the knife."
    assert L.rename_task_objects("Drop the spoon in the frying pan.", {"spoon": "apple", "pan": "pot"}) == \
        "Drop the apple in the pot."
    # the landmark rule: "the potato between the lettuce and the tomato" never becomes "the tomato ... the tomato"
    assert not any(text.lower().count("tomato") > 1 for text in L.renamed_task_descriptions("slice tomato with knife"))


def test_task_renaming_refuses_unseen_types_unknown_objects_and_texts_without_them():
    for bad in ("place knife in pot", "slice potato with knife", "pickup apple", "make toast"):
        with pytest.raises(ValueError, match="seen place and slice task types"):
            L.renamed_task_descriptions(bad)
    with pytest.raises(ValueError, match="does not name the pan"):
        L.rename_task_objects("Drop the spoon in the pot.", {"spoon": "apple", "pan": "plate"})
    with pytest.raises(ValueError, match="unknown object 'fork'"):
        L.rename_task_objects("Drop the fork in the pot.", {"fork": "apple"})


def test_swap_landmarks_replaces_each_landmark_with_another_objects_name():
    """swap_landmarks puts "the <name>" of other objects, never the target's and never twice in one
    text, where the landmarks were; the target's mentions and the rest of the sentence stay; every
    word is a training word; a text without a landmark comes back unchanged; the draw follows the
    generator."""
    vocab = L.default_vocabulary()
    text = "Go get the spoon by the sink, not the fork."
    rng = np.random.default_rng(0)
    outs = {L.swap_landmarks(text, "spoon", rng) for _ in range(200)}
    assert len(outs) > 20
    names = {o: n for o, n in L.LANDMARK_NAMES.items()}
    for out in outs:
        m = re.fullmatch(r"Go get the spoon by the (.+), not the (.+)\.", out)
        assert m, out
        assert m.group(1) != m.group(2) and {m.group(1), m.group(2)} <= set(names.values()) - {"spoon"}, out
        assert all(w in vocab for w in L.tokenize(out)), out
    # pickup objects are named as landmarks, which the training text almost never does
    assert any(L.mentions_pickup_object(o, "tomato") for o in outs)
    # the chrome toaster goes whole; other words stay
    assert re.fullmatch(r"Get the butter knife right next to the [a-z ]+\.",
                        L.swap_landmarks("Get the butter knife right next to the chrome toaster.", "butterknife", rng))
    plain = "Pick up the potato on the table."
    assert not L.has_landmark(plain) and L.swap_landmarks(plain, "potato", rng) == plain
    a, b = (L.swap_landmarks(text, "spoon", np.random.default_rng(7)) for _ in range(2))
    assert a == b
    # a good share of the renamed pickup descriptions has a landmark to swap, and the target stays named
    for obj in L.PICKUP_OBJECT_NAMES:
        pool = L.renamed_pickup_descriptions(obj)
        with_landmark = [t for t in pool if L.has_landmark(t)]
        assert len(with_landmark) >= 15, obj
        for t in with_landmark:
            out = L.swap_landmarks(t, obj, rng)
            assert out != t and L.mentions_pickup_object(out, obj) and not L.has_landmark(out), (t, out)
    with pytest.raises(ValueError, match="unknown pickup object 'fork'"):
        L.swap_landmarks(text, "fork", rng)
