"""agent.machine: the CPU a benchmark ran on, read from /proc/cpuinfo (here from files in its
format, for CPUs this machine is not, and from this machine's own)."""

import os
import platform
import sys

import pytest
import torch

from agent import dqn, machine

INTEL_AMX = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Intel(R) Xeon(R) Platinum 8488C
flags\t\t: fpu vme sse2 avx avx2 fma avx512f avx512_vnni avx512_bf16 amx_bf16 amx_tile amx_int8
bugs\t\t: spectre_v1

processor\t: 1
model name\t: Intel(R) Xeon(R) Platinum 8488C
flags\t\t: fpu vme sse2 avx avx2 fma avx512f avx512_vnni avx512_bf16 amx_bf16 amx_tile amx_int8
"""

AMD_AVX2 = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 7B13
flags\t\t: fpu sse2 avx avx2 fma
"""

ARM = """processor\t: 0
BogoMIPS\t: 50.00
Features\t: fp asimd evtstrm aes sve
CPU part\t: 0xd40
"""


def _write(tmp_path, text):
    path = tmp_path / "cpuinfo"
    path.write_text(text)
    return str(path)


def test_a_cpu_with_amx_is_named_with_its_extensions(tmp_path):
    path = _write(tmp_path, INTEL_AMX)
    assert machine.cpu_model(path) == "Intel(R) Xeon(R) Platinum 8488C"
    assert machine.has_amx_bf16(path)
    r = machine.record(path)
    assert r["isa"] == ["avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_bf16", "amx_tile"]
    assert r["torch"] == torch.__version__ and type(r["torch"]) is str and r["cpus"] == machine.usable_cpus()
    line = machine.describe(path)
    assert line.startswith("machine: Intel(R) Xeon(R) Platinum 8488C, ")
    assert "avx2+fma+avx512f+avx512_bf16+avx512_vnni+amx_bf16+amx_tile" in line and "(no " not in line
    # the raw line is what the GRU kernel's cache key hashes: the first flags line, as it is
    assert machine.cpu_flags_line(path) == INTEL_AMX.splitlines()[3] + "\n"


def test_an_avx2_cpu_says_which_extensions_it_lacks(tmp_path):
    path = _write(tmp_path, AMD_AVX2)
    assert not machine.has_amx_bf16(path)
    assert machine.record(path)["isa"] == ["avx2", "fma"]
    line = machine.describe(path)
    assert "AMD EPYC 7B13" in line
    assert "avx2+fma (no avx512f, avx512_bf16, avx512_vnni, amx_bf16, amx_tile)" in line


def test_an_arm_cpu_and_an_unreadable_cpuinfo(tmp_path):
    arm = _write(tmp_path, ARM)
    assert machine.cpu_model(arm) == "0xd40" and machine.cpu_flags(arm) == {"fp", "asimd", "evtstrm", "aes", "sve"}
    assert "no listed vector extension" in machine.describe(arm)
    missing = str(tmp_path / "absent")
    assert machine.cpu_flags(missing) == frozenset() and machine.cpu_flags_line(missing) == ""
    assert machine.cpu_model(missing) == (platform.processor() or platform.machine() or "unknown")
    assert "extensions unknown" in machine.describe(missing) and not machine.has_amx_bf16(missing)


def test_amp_bf16_on_warns_only_on_a_cpu_learner_without_amx(tmp_path):
    amx, avx2 = _write(tmp_path, INTEL_AMX), str(tmp_path / "avx2")
    (tmp_path / "avx2").write_text(AMD_AVX2)
    message = dqn.amp_bf16_warning("on", "cpu", avx2)
    assert message is not None and "no AMX" in message and "--amp-bf16 auto" in message
    assert dqn.amp_bf16_warning(True, "cpu", avx2) == message  # a boolean from an older config
    assert dqn.amp_bf16_warning("on", "cpu", amx) is None  # AMX: where bfloat16 is the fast path
    for quiet in ("off", "auto", False):  # auto turns it on only with AMX
        assert dqn.amp_bf16_warning(quiet, "cpu", avx2) is None
    assert dqn.amp_bf16_warning("on", "meta", avx2) is None  # not a CPU learner
    with pytest.raises(ValueError, match="auto, on or off"):
        dqn.amp_bf16_warning("maybe", "cpu", avx2)


def test_this_machine(tmp_path):
    r = machine.record()
    assert r["cpu"] and r["cpu"] != "unknown"
    assert r["cpus"] == len(os.sched_getaffinity(0))
    flags = set(open(machine.CPUINFO).read().split())
    assert set(r["isa"]) == flags & set(machine.ISA_FLAGS)
    # the bfloat16 CNN's auto setting and the GRU kernel's cache read the same flags
    assert dqn.cpu_has_amx_bf16() is ("amx_bf16" in flags)
    assert machine.cpu_flags_line().startswith(("flags", "Features"))


def test_the_command_line_prints_the_line():
    import subprocess

    out = subprocess.run([sys.executable, "-m", "agent.machine"], capture_output=True, text=True, timeout=120,
                         check=True).stdout
    assert out.strip() == machine.describe()
