"""Bad input to export_video.py and plot_learning.py: a clear message on stderr, a non-zero exit, no
traceback, and nothing written or lost. The scripts run as a user runs them, in a subprocess."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ENV = {**{k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"},
       "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def run(*args, timeout=120):
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=timeout)


def refused(proc, *messages):
    assert proc.returncode != 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    for message in messages:
        assert message in proc.stderr, proc.stderr[-3000:]


# --------------------------------------------------------------------------- export_video.py
@pytest.mark.parametrize("args, messages", [
    (["--episodes", "0"], ["--episodes", "integer >= 1"]),
    (["--episodes", "-2"], ["--episodes", "integer >= 1"]),
    (["--task", "bogus"], ["unknown task 'bogus'", "pickup apple", "slice bread with knife"]),
    (["--max-steps", "0"], ["--max-steps", "integer >= 1"]),
    (["--seed", "-1"], ["--seed", "integer >= 0"]),
    (["--camera", "top"], ["--camera", "invalid choice: 'top'", "over_shoulder", "overview"]),
    (["--fps", "0"], ["--fps", "integer >= 1"]),
    (["--fps", "-3"], ["--fps", "integer >= 1"]),
    (["--out", "/proc/kitchen_mj_nope/x.mp4"], ["cannot make the folder /proc/kitchen_mj_nope"]),
    (["--out", "/proc/kitchen_mj_nope.mp4"], ["cannot write into the folder /proc"]),
    (["--out", "{tmp}/v.avi"], ["must be an .mp4 file"]),
    (["--out", "{tmp}/file.txt/sub/v.mp4"], ["file.txt is not a folder"]),
])
def test_export_video_refuses_bad_arguments_before_writing_anything(tmp_path, args, messages):
    (tmp_path / "file.txt").write_text("kept")
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "sub" / "v.mp4")]
    proc = run("scripts/export_video.py", "--policy", "random", "--max-steps", "2", *args)
    refused(proc, *messages)
    assert "wrote" not in proc.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]  # no video, no folder, no temporary file
    assert (tmp_path / "file.txt").read_text() == "kept"


def test_export_video_interrupted_midway_keeps_the_previous_video(tmp_path):
    out = tmp_path / "v.mp4"
    out.write_bytes(b"the previous video")
    proc = subprocess.Popen([sys.executable, "scripts/export_video.py", "--policy", "random", "--episodes", "500",
                             "--task", "pickup apple", "--fps", "30", "--out", str(out)],
                            cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # started as a `&` job of a non-interactive shell is: with SIGINT ignored
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        # wait until the encoder has written video data somewhere in the folder (or clobbered --out)
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and proc.poll() is None:
            if out.read_bytes() != b"the previous video" or any(
                    p != out and p.stat().st_size > 0 for p in tmp_path.iterdir()):
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()
        time.sleep(1.0)  # midway through writing
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert out.read_bytes() == b"the previous video"
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]  # the partial video was removed
    assert proc.returncode != 0 and "wrote" not in stdout
    assert "Traceback" not in stderr and "interrupted" in stderr, stderr[-3000:]


# --------------------------------------------------------------------------- plot_learning.py
HEADER = "step,tag,value,wall_time\r\n"  # train.py's Logger writes csv.writer's \r\n lines


def metrics(folder: Path, *rows: str, tail: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "metrics.csv"
    path.write_bytes((HEADER + "".join(r + "\r\n" for r in rows) + tail).encode())
    return path


GOOD = [f"{1000 * i},charts/success_rate,{0.1 * i:.6g},{100 + 60 * i:.3f}" for i in range(1, 5)]


def test_plot_learning_skips_the_partial_last_line_of_a_killed_run(tmp_path):
    csv = metrics(tmp_path / "A", *GOOD, tail="5000,charts/succ")  # killed while writing the row
    png = tmp_path / "curve.png"
    proc = run("scripts/plot_learning.py", str(png), str(csv))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"wrote {png}: A: training episodes"
    assert "partial last line 6" in proc.stderr and "Traceback" not in proc.stderr
    assert png.stat().st_size > 10_000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["A", "curve.png"]


def test_plot_learning_takes_integral_float_steps(tmp_path):
    csv = metrics(tmp_path / "A", "3e5,charts/success_rate,0.2,100.0", "4e5,charts/success_rate,nan,160.0",
                  "500000,charts/success_rate,0.4,220.0")
    png = tmp_path / "curve.png"
    proc = run("scripts/plot_learning.py", str(png), str(csv))
    assert proc.returncode == 0, proc.stderr
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize("rows, message", [
    ([GOOD[0], "2000,charts/success_rate,0.2", *GOOD[2:]], "line 3: 3 fields where the header has 4"),
    ([GOOD[0], "abc,charts/success_rate,0.2,160.0", GOOD[2]], "line 3: step 'abc' is not a whole number"),
    ([GOOD[0], "2000.5,charts/success_rate,0.2,160.0", GOOD[2]], "line 3: step '2000.5' is not a whole number"),
    ([GOOD[0], "2000,charts/success_rate,high,160.0", GOOD[2]], "line 3: value 'high' is not a number"),
    (["1000,charts/success_rate,0.1,noon", *GOOD[1:]], "line 2: wall_time 'noon' is not a number"),
])
def test_plot_learning_names_the_file_and_line_of_a_malformed_row(tmp_path, rows, message):
    csv = metrics(tmp_path / "A", *rows)
    png = tmp_path / "curve.png"
    png.write_bytes(b"the previous picture")
    refused(run("scripts/plot_learning.py", str(png), str(csv)), f"{csv}: {message}")
    assert png.read_bytes() == b"the previous picture"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["A", "curve.png"]  # no temporary file left


def test_plot_learning_refuses_unreadable_inputs_naming_them(tmp_path):
    good = metrics(tmp_path / "A", *GOOD)
    binary = tmp_path / "B" / "metrics.csv"
    binary.parent.mkdir()
    binary.write_bytes(bytes(range(256)) * 8)
    png = tmp_path / "curve.png"
    for bad, message in ((tmp_path / "none.csv", f"{tmp_path / 'none.csv'}: cannot read it: No such file"),
                         (tmp_path / "A", f"{tmp_path / 'A'}: is a folder"),
                         (binary, f"{binary}: not a text file")):
        refused(run("scripts/plot_learning.py", str(png), str(good), str(bad)), message)
        assert not png.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["A", "B"]


def test_plot_learning_checks_the_output_before_reading_inputs(tmp_path):
    a, b = metrics(tmp_path / "A", *GOOD), metrics(tmp_path / "B", *GOOD)
    before = a.read_bytes()
    missing = str(tmp_path / "none" / "metrics.csv")  # never read: the output is refused first
    for out, message in (("/proc/kitchen_mj_nope.png", "cannot write into the folder /proc"),
                         (str(tmp_path / "o.xyz"), "must end with one of"),
                         (str(tmp_path / "nodir" / "o.png"), "does not exist"),
                         (str(tmp_path / "A"), "is a folder")):
        proc = run("scripts/plot_learning.py", out, missing)
        refused(proc, message)
        assert "none" not in proc.stderr
    proc = run("scripts/plot_learning.py", str(a), str(b))  # forgot the picture
    refused(proc, f"the output {a} is a .csv", "picture to write")
    assert a.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["A", "B"]
    assert sorted(p.name for p in (tmp_path / "A").iterdir()) == ["metrics.csv"]


def test_plot_learning_minutes_leave_out_the_time_a_run_was_stopped(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    from plot_learning import PAUSE_S, read_series, running_clock

    # rows every 60 s, then the run stopped for two hours and resumed: 3 minutes of running, not 123
    rows = [f"{1000 * i},charts/success_rate,0.5,{100 + 60 * i:.3f}" for i in range(1, 4)]
    rows.append(f"4000,charts/success_rate,0.6,{100 + 180 + 7200:.3f}")
    rows.append(f"5000,charts/success_rate,0.7,{100 + 240 + 7200:.3f}")
    series, first = read_series(metrics(tmp_path / "A", *rows))
    clock = running_clock(series)
    assert [clock(t) - clock(first) for _, _, t in series["charts/success_rate"]] == [0.0, 60.0, 120.0, 120.0, 180.0]
    assert PAUSE_S < 7200
    png = tmp_path / "curve.png"
    proc = run("scripts/plot_learning.py", str(png), str(tmp_path / "A" / "metrics.csv"), "--x", "minutes")
    assert proc.returncode == 0, proc.stderr


# --------------------------------------------------------------------------- keep_curve.py
def two_stage_run(folder: Path) -> Path:
    """A metrics.csv of a two-stage run, stopped for two hours in its second stage, with rows that
    no curve is drawn from (losses, perf) between the ones that are."""
    rows, t = [], 100.0
    for step in range(1000, 21000, 1000):
        t += 7200.0 if step == 15000 else 5.0
        stage = 0 if step <= 8000 else 1
        rows += [f"{step},charts/stage,{stage},{t:.3f}", f"{step},charts/sps,{200 + step / 1000:g},{t:.3f}",
                 f"{step},losses/td_loss,0.0{step // 1000},{t:.3f}",
                 f"{step},charts/success,{step % 3000 == 0:d},{t:.3f}",
                 f"{step},charts/success_rate,{step / 21000:.6g},{t:.3f}"]
        if step == 8000:
            rows.append(f"8000,charts/stage_start,1,{t:.3f}")
        if step % 4000 == 0:
            rows += [f"{step},eval/train/success_rate,{step / 30000:.6g},{t:.3f}",
                     f"{step},eval_averaged/unseen_desc/success_rate,{step / 40000:.6g},{t:.3f}",
                     f"{step},eval/train/episode_return,1.5,{t:.3f}"]
    return metrics(folder, *rows)


def test_keep_curve_keeps_what_the_curves_are_drawn_from_and_plots_the_same(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    from plot_learning import read_series, running_clock

    csv = two_stage_run(tmp_path / "run_a")
    (tmp_path / "curves").mkdir()
    kept = tmp_path / "curves" / "run_a.csv.gz"
    proc = run("scripts/keep_curve.py", str(csv), str(kept))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"wrote {kept}: ") and "7 tags" in proc.stdout, proc.stdout
    full, first = read_series(csv)
    small, small_first = read_series(kept)
    assert set(full) - set(small) == {"losses/td_loss", "eval/train/episode_return"}
    assert all(small[tag] == full[tag] for tag in small) and small_first == first
    # the stop of two hours is found in the kept rows as in the whole file
    clock, small_clock = running_clock(full), running_clock(small)
    assert [clock(t) for _, _, t in full["charts/stage"]] == [small_clock(t) for _, _, t in small["charts/stage"]]
    assert small_clock(small["charts/stage"][-1][2]) - small_clock(first) == 90.0  # 18 steps of 5 s
    for options in ([], ["--last-stage", "--x", "minutes"]):
        outs = []
        for name, path in (("full", csv), ("kept", kept)):
            png = tmp_path / f"{name}.png"
            proc = run("scripts/plot_learning.py", str(png), str(path), *options)
            assert proc.returncode == 0, proc.stderr
            outs.append(proc.stdout.split(": ", 1)[1])
        # the same curves; the run's folder names one, the kept file's name less .csv.gz the other
        assert outs[0] == outs[1], outs
        assert outs[1].startswith("run_a: training episodes; run_a: greedy, train"), outs[1]
    assert sorted(p.name for p in (tmp_path / "curves").iterdir()) == ["run_a.csv.gz"]  # no temporary file


def test_keep_curve_refuses_bad_input_and_keeps_the_earlier_copy(tmp_path):
    csv = two_stage_run(tmp_path / "run_a")
    kept = tmp_path / "run_a.csv.gz"
    kept.write_bytes(b"the earlier copy")
    foreign = tmp_path / "foreign.csv"
    foreign.write_text("x,y\n1,2\n")
    no_curve = metrics(tmp_path / "run_b", "1000,losses/td_loss,0.1,100.0")
    for args, message in (([str(csv), str(tmp_path / "run_a.csv")], "must end in .csv.gz"),
                          ([str(csv), str(tmp_path / "nodir" / "a.csv.gz")], "does not exist"),
                          ([str(foreign), str(kept)], f"{foreign}: not a train.py metrics.csv"),
                          ([str(tmp_path / "none.csv"), str(kept)], "cannot read it: No such file"),
                          ([str(no_curve), str(kept)], "has no rows a curve is drawn from")):
        refused(run("scripts/keep_curve.py", *args), message)
        assert kept.read_bytes() == b"the earlier copy"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["foreign.csv", "run_a", "run_a.csv.gz", "run_b"]
    # plot_learning.py names a broken kept file instead of failing inside gzip
    refused(run("scripts/plot_learning.py", str(tmp_path / "c.png"), str(kept)), f"{kept}: not a whole gzip file")
    assert not (tmp_path / "c.png").exists()
