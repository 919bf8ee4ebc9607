"""scripts/table3_seeds.py on the committed Table 3 rows (docs/table3): the pooled means and
standard errors equal those computed from the files, and rows that cannot be pooled are refused
with the files and the settings that differ."""

import json
import math
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ROWS = ROOT / "docs" / "table3"
SEEN = "seen tasks / seen desc"


def seeds(*args):
    cmd = [sys.executable, "scripts/table3_seeds.py", *map(str, args)]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)


def success(name, column=SEEN):
    return json.loads((ROWS / name).read_text())["results"][column]["success"]


def table_row(text, label, weights):
    (line,) = [l for l in text.splitlines() if l.startswith(f"| {label} | {weights} |")]
    return [c.strip() for c in line.strip("|").split("|")]


def test_pools_the_kept_rows_of_two_seeds_into_mean_and_standard_error():
    out = seeds(ROWS, "--prefixes", "t3,t3s2")
    assert out.returncode == 0, out.stderr
    cells = table_row(out.stdout, "(c) ours: additive, cross-modal attention", "averaged")
    assert cells[2] == "1,2"
    for i, column in enumerate(["seen tasks / seen desc", "seen tasks / unseen desc", "unseen tasks obj-obj",
                                "unseen tasks task-obj", "pickup / seen desc", "pickup / unseen desc"]):
        a, b = success("t3_ours_averaged.json", column), success("t3s2_ours_averaged.json", column)
        # two seeds: the sample standard deviation over sqrt(2) is half their difference
        assert cells[3 + i] == f"{(a + b) / 2:.2f} ± {abs(a - b) / 2:.2f}", (column, cells)
    assert "--pickup-steps 180000 --place-slice-steps 238000" in out.stdout
    # one seed: a mean and no standard error
    one = seeds(ROWS, "--prefixes", "t3")
    single = table_row(one.stdout, "RNN baseline", "online")
    assert single[2] == "1" and single[3] == f"{success('t3_rnn.json'):.2f}" and "±" not in " ".join(single)


def test_one_prefix_gives_the_single_seed_values(tmp_path):
    out = seeds(ROWS, "--prefixes", "t3s2", "--out", tmp_path / "t.md")
    assert out.returncode == 0, out.stderr
    cells = table_row(out.stdout, "(a) additive, no cross-modal attention", "online")
    assert cells[2] == "2" and cells[3] == f"{success('t3s2_no_cross_modal.json'):.2f}"
    rows = [l for l in out.stdout.splitlines() if l.startswith("| (") or l.startswith("| RNN") or l.startswith("| Gated")]
    assert rows and all(l.split("|")[3].strip() == "2" for l in rows), rows
    assert (tmp_path / "t.md").read_text() == out.stdout


def test_mean_and_se():
    sys.path.insert(0, str(ROOT / "scripts"))
    from table3_seeds import mean_and_se

    assert mean_and_se([0.5]) == (0.5, None)
    m, se = mean_and_se([0.2, 0.4, 0.9])
    assert math.isclose(m, 0.5) and math.isclose(se, math.sqrt(((0.3**2 + 0.1**2 + 0.4**2) / 2) / 3))


def test_refuses_rows_trained_differently_twice_the_same_seed_and_foreign_files(tmp_path):
    for name in ("t3_ours.json", "t3s2_ours.json"):
        shutil.copy(ROWS / name, tmp_path / name)
    assert seeds(tmp_path).returncode == 0

    changed = json.loads((tmp_path / "t3s2_ours.json").read_text())
    changed["train"]["pickup_steps"] = 1
    (tmp_path / "t3s2_ours.json").write_text(json.dumps(changed))
    out = seeds(tmp_path)
    assert out.returncode == 2 and out.stdout == ""
    assert "t3s2_ours.json" in out.stderr and "t3_ours.json" in out.stderr
    assert "pickup_steps (180000 against 1)" in out.stderr, out.stderr

    shutil.copy(ROWS / "t3s2_ours.json", tmp_path / "t3s2_ours.json")
    shutil.copy(ROWS / "t3_ours.json", tmp_path / "again_ours.json")  # seed 1 a second time
    out = seeds(tmp_path)
    assert out.returncode == 2 and "both ours (online weights) with seed 1" in out.stderr, out.stderr
    assert seeds(tmp_path, "--prefixes", "t3,t3s2").returncode == 0  # picking the prefixes mends it

    (tmp_path / "again_ours.json").write_text('{"rows": []}')
    out = seeds(tmp_path)
    assert out.returncode == 2 and "again_ours.json: not a row kept by table3.py --results" in out.stderr

    empty = tmp_path / "empty"
    empty.mkdir()
    out = seeds(empty)
    assert out.returncode == 2 and "no rows kept by table3.py --results" in out.stderr
    out = seeds(ROWS, "--prefixes", "t3,nope")
    assert out.returncode == 2 and "no rows with the prefix nope" in out.stderr


def test_against_prints_each_rows_gap_to_the_reference_in_standard_errors():
    out = seeds(ROWS, "--prefixes", "t3,t3s2,t3s3", "--against", "ours")
    assert out.returncode == 0, out.stderr
    gaps = out.stdout.split("Against (c) ours")[1]
    assert "| (c) ours" not in gaps  # the reference has no row of its own
    cells = table_row(gaps, "(b) full Q_int, cross-modal attention", "averaged")
    assert cells[2] == "1,2,3 (1,2,3)"
    for i, column in enumerate(["seen tasks / seen desc", "seen tasks / unseen desc", "unseen tasks obj-obj",
                                "unseen tasks task-obj", "pickup / seen desc", "pickup / unseen desc"]):
        b = [success(f"{p}_full_averaged.json", column) for p in ("t3", "t3s2", "t3s3")]
        c = [success(f"{p}_ours_averaged.json", column) for p in ("t3", "t3s2", "t3s3")]
        diff = sum(b) / 3 - sum(c) / 3
        se = math.sqrt(statistics.variance(b) / 3 + statistics.variance(c) / 3)
        d, r = cells[3 + i].split(" ")
        assert math.isclose(float(d), diff, abs_tol=0.005), (column, cells)
        assert math.isclose(float(r.strip("()")), diff / se, abs_tol=0.05), (column, cells)
    # one seed each: the differences alone, with no ratio
    one = seeds(ROWS, "--prefixes", "t3", "--against", "rnn")
    row = table_row(one.stdout.split("Against RNN baseline")[1], "(c) ours: additive, cross-modal attention", "online")
    assert row[2] == "1 (1)" and "(" not in " ".join(row[3:])
    assert float(row[3]) == round(success("t3_ours.json") - success("t3_rnn.json"), 2)


def test_against_refuses_an_unknown_model_and_one_without_rows(tmp_path):
    out = seeds(ROWS, "--against", "best")
    assert out.returncode == 2 and "--against takes one model, one of ours, no_cross_modal" in out.stderr
    shutil.copy(ROWS / "t3_ours.json", tmp_path / "t3_ours.json")
    out = seeds(tmp_path, "--against", "rnn")
    assert out.returncode == 2 and out.stdout == ""
    assert "--against rnn: no rows of that model among ours" in out.stderr, out.stderr


def test_a_setting_added_since_a_row_was_kept_counts_with_the_value_its_run_trained_with(tmp_path):
    """A row kept before train.py had a setting lacks it in its train_defaults: it pools with rows
    that have it at the value the older runs trained with (ABSENT_FROM_OLDER_CHECKPOINTS), and not
    with rows that have another value."""
    for name in ("t3_ours.json", "t3s2_ours.json"):
        shutil.copy(ROWS / name, tmp_path / name)
    newer = json.loads((tmp_path / "t3s2_ours.json").read_text())
    assert "background_update" not in newer["train"]["train_defaults"]
    newer["train"]["train_defaults"]["background_update"] = False
    (tmp_path / "t3s2_ours.json").write_text(json.dumps(newer))
    assert seeds(tmp_path).returncode == 0
    newer["train"]["train_defaults"]["background_update"] = True
    (tmp_path / "t3s2_ours.json").write_text(json.dumps(newer))
    out = seeds(tmp_path)
    assert out.returncode == 2 and "background_update (False against True)" in out.stderr, out.stderr


def test_failures_splits_each_columns_failed_episodes_by_kind_and_refuses_rows_without_traces(tmp_path):
    frozen = ROOT / "docs" / "table3_frozen"
    shutil.copy(frozen / "t3f_ours_averaged.json", tmp_path / "t3f_ours_averaged.json")
    row = json.loads((tmp_path / "t3f_ours_averaged.json").read_text())
    seen = row["results"][SEEN]  # 15 task types x 10 episodes: 150
    seen["failed"] = {"place apple in plate": [{"subgoals": 0, "done": "pickup(spoon) > place(plate)"},
                                               {"subgoals": 1, "done": "pickup(apple) > [turn_on(toaster) > turn_off(toaster)] x20"},
                                               {"subgoals": 1, "done": "pickup(apple) > place(pot)"}],
                      "slice apple with knife": [{"subgoals": 0, "done": "nothing"},
                                                 {"subgoals": 1, "done": "pickup(knife) > slice(tomato) > slice(apple)"},
                                                 {"subgoals": 1, "done": "pickup(knife) > [place(counter) > pickup(knife)] x3"}]}
    (tmp_path / "t3f_ours_averaged.json").write_text(json.dumps(row))
    out = seeds(tmp_path, "--failures")
    assert out.returncode == 0, out.stderr
    part = out.stdout.split("How the episodes failed")[1]
    assert "no pickup / another object / no second step / other verb / another target / other" in part
    cells = table_row(part, "(c) ours: additive, cross-modal attention", "averaged")
    # no pickup 1; another object first 1; no place/slice after the right pickup 1 (the toaster); the other
    # verb 1 (the knife put down, not a slice); the right verb on another object 2 (the pot, the tomato)
    assert cells[3] == " / ".join(f"{n / 150:.2f}" for n in (1, 1, 1, 1, 2, 0)), cells

    # the committed frozen rows: per column, the failed shares and the success make up all the episodes
    out = seeds(frozen, "--failures")
    assert out.returncode == 0, out.stderr
    top, part = out.stdout.split("How the episodes failed")
    for label in ("(c) ours: additive, cross-modal attention", "(a) additive, no cross-modal attention"):
        for weights in ("online", "averaged"):
            means, kinds = table_row(top, label, weights)[3:], table_row(part, label, weights)[3:]
            for mean, cell in zip(means, kinds):
                failed = sum(float(x) for x in cell.split(" / "))
                assert abs(float(mean.split(" ")[0]) + failed - 1.0) < 0.03, (label, weights, mean, cell)

    seen["failed"] = {"place apple in plate": [{"subgoals": 0, "done": "pickup(spoon) > jump"}]}
    (tmp_path / "t3f_ours_averaged.json").write_text(json.dumps(row))
    out = seeds(tmp_path, "--failures")
    assert out.returncode == 2 and out.stdout == "" and "Traceback" not in out.stderr
    assert "t3f_ours_averaged.json: its failed episodes of 'seen tasks / seen desc' are not traces" in out.stderr

    out = seeds(ROWS, "--prefixes", "t3", "--failures")  # kept before evaluate.py kept traces
    assert out.returncode == 2 and out.stdout == ""
    assert "keep no traces of their failed episodes" in out.stderr and "t3_full.json" in out.stderr, out.stderr
