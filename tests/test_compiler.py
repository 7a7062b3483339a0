import json
import math
import os
import re
import shutil
import subprocess
from dataclasses import replace
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from hopper_fw.cli import main
from hopper_fw.compiler import AxisFormat, FirmwareConfig, compile_set, verify_build
from hopper_fw.compiler.form import eval_form, mul_q31
from hopper_fw.compiler.harness import GCC_FLAGS, parse_harness, run_harness
from hopper_fw.compiler.manifest import read_build, read_manifest
from hopper_fw.compiler.quantize import (
    SINGLE_COEF_TYPES,
    Row,
    p_coefficients,
    quantize,
    round_half_away,
)
from hopper_fw.compiler.toolchain import ARM_FLAGS, cortex_m4_sizes
from hopper_fw.errors import CompileError
from hopper_fw.planner.planfile import read_plan
from hopper_fw.planner.poly import exact_zero_ends, horner

from .conftest import GOLDEN, GOLDEN_PLAN, PAPER_PROFILE, PROFILES, SINGLE_PROFILES

GXX_FLAGS = ["-std=c++11", "-Wall", "-Wextra", "-Werror", "-pedantic"]


@pytest.fixture(scope="module")
def paper_build(golden_build):
    return golden_build


def test_golden_files_are_byte_identical(compiled_build, paper_build):
    for name in ("paper_example.h", "paper_example.c", "paper_example.json"):
        got = (compiled_build / name).read_bytes()
        want = open(os.path.join(GOLDEN, name), "rb").read()
        assert got == want, f"{name} differs from the golden file (tools/regen-golden)"
    header = (paper_build / "paper_example.h").read_text()
    for line in (
        "#define PAPER_EXAMPLE_RATE_HZ                    1000u",
        "#define PAPER_EXAMPLE_FORMAT_VERSION             2u",
        "#define PAPER_EXAMPLE_PSI_VEL_LEN                5001u",
        "#define PAPER_EXAMPLE_PSI_VEL_LSB                1.0e-4f"
        " /* rad/s per LSB (exactly 1.0e-4) */",
        "extern const int16_t paper_example_psi_vel[PAPER_EXAMPLE_PSI_VEL_LEN];",
        "#define PAPER_EXAMPLE_L_VEL_LSB                  1.0e-5f"
        " /* m/s per LSB (exactly 1.0e-5) */",
        "extern const int16_t paper_example_l_vel[PAPER_EXAMPLE_L_VEL_LEN];",
        "#ifndef PAPER_EXAMPLE_TABLE_ATTRIBUTE",
        '#ifdef __cplusplus\nextern "C" {',
        "#ifndef PAPER_EXAMPLE_H",
    ):
        assert line in header, line
    assert "DO NOT EDIT" in header and "20" + "26" not in header  # no date anywhere
    for name in ("paper_example.h", "paper_example.c"):
        text = (paper_build / name).read_text()
        banner = text[: text.index("*/")].splitlines()
        assert max(len(line) for line in banner) <= 100, name
    defines = [
        ln
        for ln in header.splitlines()
        if ln.startswith("#define PAPER_EXAMPLE_") and len(ln.split()) > 2
    ]
    assert len(defines) >= 8 and all(
        ln.index(ln.split()[2]) == len("#define ") + 41 for ln in defines
    ), defines  # values aligned


@st.composite
def plans(draw):
    smooth = draw(st.booleans())
    degree = draw(st.integers(4 if smooth else 2, 11))
    raw = draw(st.lists(st.floats(-3.0, 3.0), min_size=degree + 1, max_size=degree + 1))
    coef = exact_zero_ends(np.array(raw), smooth)
    rate = draw(st.sampled_from([100, 250, 1000, 2000]))
    ticks = draw(st.integers(1000, 4000))
    return coef, smooth, ticks / rate, rate, ticks


def quantize_one(coef, smooth, duration, ticks, fmt, peak):
    """One axis of one maneuver, as a single build quantises it: (table, u(k dt) / lsb,
    coefficient form at every tick, the Quantized)."""
    a = quantize(
        "psi",
        [Row(0, tuple(coef), duration, ticks)],
        smooth,
        fmt,
        peak,
        None,
        tables=True,
        coef_types=SINGLE_COEF_TYPES,
    )
    return a.tables[0], a.exact[0], a.values[0], a


def _peak(coef):
    t = np.linspace(0, 1, 4001)
    return float(np.max(np.abs(horner(coef, t))))


@given(plans(), st.floats(1.2, 40.0), st.sampled_from(["int16", "int32"]))
@example(  # u symmetric (p constant): its ticks k and N - k round up together
    plan=(np.array([0.0, -1.0, 1.0]), False, 10.0, 100, 1000), headroom=1.25, ctype="int16"
)
def test_quantisation_invariants(plan, headroom, ctype):
    coef, smooth, duration, rate, ticks = plan
    peak = _peak(coef)
    if peak < 1e-6:
        return
    top = 2**15 - 1 if ctype == "int16" else 2**24  # int32 within the evaluator's precision
    # Zero-order-hold samples miss the integral by ~ (dt / 12) (u'(T) - u'(0)), which the
    # one-LSB moves can absorb only while peak / lsb stays below ~0.75 N^2 (see
    # test_too_coarse_a_rate_cannot_match_the_sum_and_says_so): keep to that regime.
    lsb = max(peak * headroom / top, peak / (0.3 * ticks * ticks))
    try:
        table, exact, form, _ = quantize_one(
            coef, smooth, duration, ticks, AxisFormat(ctype, lsb), peak
        )
    except CompileError as exc:
        # allowed only where it is genuinely impossible: for the table, more one-LSB moves
        # are needed to match the integral than there are entries whose remainder points
        # that way; for the coefficient form, whose sum is matched by one smooth correction
        # of all ticks (at its peak ~1.2 times its mean, after rounding's half an LSB), a
        # miss of more than ~0.42 N LSB
        assert "cannot match the planned displacement" in str(exc) or "sum is matched" in str(exc)
        k = np.arange(1, ticks)
        x = horner(coef, k / ticks) / lsb
        base = round_half_away(x)
        integral = Fraction(duration) * sum(
            Fraction(float(c)) / (i + 1) for i, c in enumerate(coef)
        )
        target = round_half_away(integral / (Fraction(lsb) * Fraction(duration) / ticks))
        missing = int(target) - int(base.sum())
        possible = int(np.count_nonzero((x - base) * np.sign(missing) > 0))
        if "sum is matched" in str(exc):
            assert abs(missing) > 0.4 * ticks, (missing, ticks)
        else:
            assert abs(missing) > possible - 2  # (the last two: float noise at the margin)
        return
    assert table[0] == 0 and table[-1] == 0
    assert np.max(np.abs(table - exact)) < 1.0
    integral = Fraction(duration) * sum(Fraction(float(c)) / (i + 1) for i, c in enumerate(coef))
    played = Fraction(int(table[:-1].sum())) * Fraction(lsb) * Fraction(duration) / ticks
    assert abs(played - integral) <= Fraction(lsb) * Fraction(duration) / ticks / 2
    assert form[0] == 0 and form[-1] == 0
    assert np.max(np.abs(form - table)) <= 1
    assert np.max(np.abs(form - exact)) <= 1.0
    # the coefficient form is sum-matched too: the same played displacement as the table
    assert int(form[:-1].sum()) == int(table[:-1].sum())
    # the exact samples agree with the plan's own polynomial
    k = np.arange(ticks + 1)
    assert np.allclose(exact * lsb, horner(coef, k / ticks), atol=1e-9 * max(1, peak))


def test_too_coarse_a_rate_cannot_match_the_sum_and_says_so():
    coef = (0.0, -1.0, 1.0)  # u = -tau (1 - tau): 20 ticks lose ~1/(6 N^2) of the integral
    with pytest.raises(CompileError, match="cannot match the planned displacement"):
        quantize_one(coef, False, 0.2, 20, AxisFormat("int16", 0.25 * 2 / 32767), 0.25)


@given(st.integers(-(2**61), 2**61), st.integers(-(2**31), 2**31))
def test_mul_q31_is_exact_rounding(a, b):
    want = round_half_away(Fraction(a * b, 2**31))
    assert int(mul_q31(np.int64(a), np.int64(b))) == want


def test_p_coefficients_reconstruct_the_control():
    coef = exact_zero_ends(np.array([0, 0.3, -1.2, 2.0, -0.7, 0.1]), False)
    d = p_coefficients(tuple(coef), False)
    for tau in (Fraction(1, 7), Fraction(1, 2), Fraction(5, 6)):
        s = 2 * tau - 1
        p = sum(dj * s**j for j, dj in enumerate(d))
        exact = sum(Fraction(float(c)) * tau**i for i, c in enumerate(coef))
        assert tau * (1 - tau) * p == exact


def test_c_evaluator_is_bit_identical_to_the_mirror(tmp_path, monkeypatch):
    from hopper_fw.compiler import build as build_module

    # random polynomials, not the maneuver's: its goal is not theirs, so the build's
    # theta(T) check (test_formats covers it) is left out here
    monkeypatch.setattr(build_module, "_check_theta", lambda *a: None)
    rng = np.random.default_rng(4)
    plan = read_plan(GOLDEN_PLAN)
    for trial in range(3):
        smooth = trial == 2
        degree = 9 if smooth else 7
        coef = tuple(exact_zero_ends(rng.uniform(-2, 2, degree + 1), smooth))
        ticks = int(rng.integers(1000, 2000))
        _, _, form, a = quantize_one(
            coef, smooth, ticks / 1000, ticks, AxisFormat("int32", 1e-5), _peak(np.array(coef))
        )
        again = eval_form(a.coefficients, a.frac_bits, ticks, *_muls(ticks), smooth)[0]
        assert np.array_equal(again, form) and [form[0], form[ticks]] == [0, 0]
        m = replace(plan.base, duration=ticks / 1000)
        entry = replace(plan.entry, maneuver=m, psi_poly=coef, l_poly=coef)
        fake = replace(plan, name="rnd", base=m, smooth_ends=smooth, entries=(entry,))
        build = compile_set(
            fake, FirmwareConfig(1000, AxisFormat("int32", 1e-5), AxisFormat("int32", 1e-5))
        )
        d = tmp_path / f"t{trial}"
        d.mkdir()
        for name, text in build.files.items():
            (d / name).write_text(text)
        man = read_build(d)
        words, msg = run_harness(man)
        assert words is not None, msg
        got = parse_harness(man, words).values[0, :, 0, : ticks + 1]  # (table, form) of psi
        assert np.array_equal(got[1], build.build.axes["psi"].values[0])
        assert np.array_equal(got[0], build.build.axes["psi"].tables[0])


def _muls(ticks):
    from hopper_fw.compiler.quantize import s_mul, w_mul

    return s_mul(ticks), w_mul(ticks)


def _compile(cmd, cwd):
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    assert res.returncode == 0, res.stderr
    assert res.stderr == "", res.stderr  # warning-free


@pytest.mark.parametrize("header_only", [False, True])
def test_compiles_warning_free_with_gcc_gxx_and_arm(tmp_path, header_only):
    out = tmp_path / "b"
    args = ["compile", GOLDEN_PLAN, "--profile", PAPER_PROFILE, "-o", str(out)]
    assert main(args + (["--header-only"] if header_only else [])) == 0
    user = tmp_path / "user.c"
    user.write_text('#include "paper_example.h"\nint main(void) { return 0; }\n')
    srcs = [str(user)] + ([] if header_only else [str(out / "paper_example.c")])
    _compile(["gcc", *GCC_FLAGS, "-I", str(out), *srcs, "-o", str(tmp_path / "a")], tmp_path)
    _compile(
        ["g++", *GXX_FLAGS, "-x", "c++", "-I", str(out), *srcs, "-o", str(tmp_path / "b.out")],
        tmp_path,
    )
    for src in srcs:
        _compile(
            [
                "arm-none-eabi-gcc",
                *ARM_FLAGS,
                "-I",
                str(out),
                "-c",
                src,
                "-o",
                str(tmp_path / "x.o"),
            ],
            tmp_path,
        )
    if not header_only:
        sizes = cortex_m4_sizes(out / "paper_example.c", out)
        assert sizes[".rodata.paper_example_psi_vel"] == 2 * 5001
        assert sizes[".rodata.paper_example_l_vel"] == 2 * 5001
        assert not any(k.startswith(".data") and v for k, v in sizes.items())  # all in flash


def test_a_source_refuses_a_header_of_another_build(paper_build, tmp_path):
    other = tmp_path / "other"
    prof = _profile_with(tmp_path, "rate_hz: 1000", "rate_hz: 500")
    assert main(["compile", GOLDEN_PLAN, "--profile", prof, "-o", str(other)]) == 0

    def compile_paper_c_against(header: str) -> str:
        """gcc's complaint compiling the 1 kHz paper_example.c against ``header``."""
        (other / "paper_example.h").write_text(header)
        shutil.copy(paper_build / "paper_example.c", other / "paper_example.c")
        cmd = ["gcc", *GCC_FLAGS, "-c", "-I", str(other), str(other / "paper_example.c")]
        res = subprocess.run([*cmd, "-o", str(tmp_path / "x.o")], capture_output=True, text=True)
        assert res.returncode != 0
        return res.stderr

    header_500 = (other / "paper_example.h").read_text()
    assert "from another build than this paper_example.c" in compile_paper_c_against(header_500)
    version = "PAPER_EXAMPLE_FORMAT_VERSION             "
    stale = (paper_build / "paper_example.h").read_text().replace(version + "2u", version + "1u")
    assert "is not the header this paper_example.c" in compile_paper_c_against(stale)


def test_tables_go_where_the_attribute_macro_puts_them(paper_build, tmp_path):
    obj = tmp_path / "t.o"
    attr = '-DPAPER_EXAMPLE_TABLE_ATTRIBUTE=__attribute__((section(".flash_tables")))'
    subprocess.run(
        [
            "arm-none-eabi-gcc",
            *ARM_FLAGS,
            attr,
            "-I",
            str(paper_build),
            "-c",
            str(paper_build / "paper_example.c"),
            "-o",
            str(obj),
        ],
        check=True,
    )
    sections = subprocess.run(
        ["arm-none-eabi-objdump", "-h", str(obj)], capture_output=True, text=True, check=True
    ).stdout
    line = next(ln for ln in sections.splitlines() if ".flash_tables" in ln)
    plain = cortex_m4_sizes(paper_build / "paper_example.c", paper_build)  # no attribute
    rodata = sum(v for k, v in plain.items() if k.startswith(".rodata.paper_example_"))
    assert rodata > 2 * 2 * 5001  # the two tables and the two coefficient arrays
    assert int(line.split()[2], 16) == rodata  # all of them, and nothing else


def test_lsb_macros_are_single_precision(paper_build, tmp_path):
    # float arithmetic with the LSB stays float: no double promotion on a Cortex-M4F
    user = tmp_path / "use.c"
    user.write_text(
        '#include "paper_example.h"\n'
        "float psi_rad_s(unsigned k) {\n"
        "    return (float)paper_example_psi_vel[k] * PAPER_EXAMPLE_PSI_VEL_LSB;\n}\n"
    )
    subprocess.run(
        [
            "arm-none-eabi-gcc",
            *ARM_FLAGS,
            "-Wdouble-promotion",
            "-Werror",
            "-I",
            str(paper_build),
            "-c",
            str(user),
            "-o",
            str(tmp_path / "u.o"),
        ],
        check=True,
    )


def test_verify_passes_and_reports_the_figures(paper_build, capsys):
    assert main(["verify", str(paper_build), "--plan", GOLDEN_PLAN]) == 0
    out = capsys.readouterr().out
    assert "FAIL" not in out and "theta(T)" in out
    report = verify_build(paper_build, read_plan(GOLDEN_PLAN))
    assert report.ok
    assert abs(report.figures["theta_error"]) <= 1e-5


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_a_flipped_entry_fails_verify_with_exit_4(paper_build, tmp_path, capsys):
    d = _copy(paper_build, tmp_path / "b")
    c = (d / "paper_example.c").read_text()
    start = c.index("PAPER_EXAMPLE_TABLE_ATTRIBUTE = {", c.index("paper_example_psi_vel[PAPER"))
    row = c.index("\n", start) + 1
    first = c[row : c.index("\n", row)]
    values = first.strip().rstrip(",").split(", ")
    values[5] = str(int(values[5]) + 1)
    c = c[:row] + "    " + ", ".join(values) + "," + c[c.index("\n", row) :]
    (d / "paper_example.c").write_text(c)
    assert main(["verify", str(d)]) == 4
    captured = capsys.readouterr()
    assert "FAIL  CRC32" in captured.out and "table matches manifest" in captured.err
    assert captured.err.count("\n") == 1


def test_a_zeroed_end_change_fails(paper_build, tmp_path, capsys):
    d = _copy(paper_build, tmp_path / "b")
    c = (d / "paper_example.c").read_text()
    start = c.index("PAPER_EXAMPLE_TABLE_ATTRIBUTE = {", c.index("paper_example_l_vel[PAPER"))
    row = c.index("\n", start) + 1
    c = c[:row] + "    1" + c[row + 5 :]  # first entry "    0" -> "    1"
    (d / "paper_example.c").write_text(c)
    assert main(["verify", str(d)]) == 4
    assert "FAIL  l: ends exactly zero" in capsys.readouterr().out


def test_a_coefficient_edited_below_every_value_is_still_caught(paper_build, tmp_path, capsys):
    """One unit of c0 at Q40 moves no setpoint: verify reads the coefficient arrays out of
    the C (its harness includes the .c) and compares them with the manifest."""
    import hashlib

    from hopper_fw.fileio import content_checksum

    d = _copy(paper_build, tmp_path / "b")
    c = (d / "paper_example.c").read_text()
    start = c.index("paper_example_psi_p_[4]")
    first = c.index("INT64_C(", start) + len("INT64_C(")
    end = c.index(")", first)
    c = c[:first] + str(int(c[first:end]) + 1) + c[end:]
    (d / "paper_example.c").write_text(c)
    doc = json.loads((d / "paper_example.json").read_text())  # the hash re-signed: hostile
    doc["files"]["paper_example.c"] = "sha256:" + hashlib.sha256(c.encode()).hexdigest()
    doc.pop("checksum")
    doc["checksum"] = content_checksum(doc)
    (d / "paper_example.json").write_text(json.dumps(doc))
    assert main(["verify", str(d), "--no-record"]) == 4
    out = capsys.readouterr().out
    assert "FAIL  psi: coefficients match manifest" in out
    assert "PASS  psi: table matches manifest" in out  # table and form: no setpoint moved


def test_independent_harness_on_the_build(tmp_path):
    """The issue's acceptance: our own C program, not verify's, reads build/paper_example.*."""
    out = tmp_path / "build"
    plan_path = tmp_path / "plan.json"
    assert main(["plan", PAPER_PROFILE, "-o", str(plan_path)]) == 0
    assert main(["compile", str(plan_path), "--profile", PAPER_PROFILE, "-o", str(out)]) == 0
    assert main(["verify", str(out), "--plan", str(plan_path)]) == 0
    src = tmp_path / "check.c"
    src.write_text("""
#include <stdio.h>
#include "paper_example.h"
int main(void) {
    long long s1 = 0, s2 = 0; unsigned k;
    for (k = 0; k + 1u < PAPER_EXAMPLE_PSI_VEL_LEN; k++) s1 += paper_example_psi_vel[k];
    for (k = 0; k + 1u < PAPER_EXAMPLE_L_VEL_LEN; k++) s2 += paper_example_l_vel[k];
    printf("%d %d %d %d %lld %lld %.17g %.17g %u\\n", paper_example_psi_vel[0],
           paper_example_psi_vel[PAPER_EXAMPLE_PSI_VEL_LEN - 1u], paper_example_l_vel[0],
           paper_example_l_vel[PAPER_EXAMPLE_L_VEL_LEN - 1u], s1, s2,
           PAPER_EXAMPLE_PSI_VEL_LSB, PAPER_EXAMPLE_L_VEL_LSB, PAPER_EXAMPLE_RATE_HZ);
    return 0;
}
""")
    exe = tmp_path / "check"
    subprocess.run(
        [
            "gcc",
            "-std=c99",
            "-O2",
            "-I",
            str(out),
            str(src),
            str(out / "paper_example.c"),
            "-o",
            str(exe),
        ],
        check=True,
    )
    v = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
    assert v[:4] == ["0", "0", "0", "0"]
    s1, s2, lsb1_c, lsb2_c, rate = int(v[4]), int(v[5]), float(v[6]), float(v[7]), int(v[8])
    dt = 1.0 / rate
    plan = read_plan(plan_path).base
    # the _LSB macros are floats (no double promotion on a Cortex-M4F); the exact LSB is
    # the manifest's, and the macro is its nearest float
    man = read_manifest(out)
    lsb1, lsb2 = man.axes["psi"].lsb, man.axes["l"].lsb
    assert (lsb1_c, lsb2_c) == (float(np.float32(lsb1)), float(np.float32(lsb2)))
    assert abs(s1 * lsb1 * dt - (plan.goal.psi - plan.start.psi)) <= 0.5 * lsb1 * dt
    assert abs(s2 * lsb2 * dt - (plan.goal.l - plan.start.l)) <= 0.5 * lsb2 * dt


def _profile_with(tmp_path, old, new, base=PAPER_PROFILE):
    text = open(base).read()
    assert old in text
    p = tmp_path / "prof.yaml"
    p.write_text(text.replace(old, new))
    return str(p)


def _bad_plan(tmp_path, how):
    text = open(GOLDEN_PLAN).read()
    p = tmp_path / "plan.json"
    if how == "truncated":
        text = text[:500]
    elif how == "format":
        text = text.replace('"hopper-plan/1"', '"hopper-plan/9"')
    elif how == "nan":
        text = text.replace('"duration": 5.0', '"duration": NaN')
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize(
    "case",
    ["truncated", "format", "nan", "rate", "overflow", "fine", "name", "mismatch", "lsb_type"],
)
def test_bad_compile_input_is_exit_2_and_writes_nothing(tmp_path, capsys, case):
    plan, prof = GOLDEN_PLAN, PAPER_PROFILE
    words = {
        "truncated": "not valid JSON",
        "format": "hopper-plan/1",
        "nan": "duration",
        "rate": "whole number",
        "overflow": "tick",
        "fine": "too fine: the mean rate 0.05 m/s would pass int16; use lsb: auto, int32",
        "name": "C identifier",
        "mismatch": "not",
        "lsb_type": "int16, int32",
    }[case]
    if case in ("truncated", "format", "nan"):
        plan = _bad_plan(tmp_path, case)
    elif case == "rate":
        # T = 5 s: any whole rate gives whole ticks, so use a 0.45 s plan at 1001 Hz
        td = tmp_path / "td.json"
        assert main(["plan", os.path.join(PROFILES, "touchdown_prep.yaml"), "-o", str(td)]) == 0
        plan = str(td)
        prof = _profile_with(
            tmp_path,
            "rate_hz: 2000",
            "rate_hz: 1001",
            os.path.join(PROFILES, "touchdown_prep.yaml"),
        )
    elif case == "overflow":  # passes the load's check (the mean rate fits), not the peak
        prof = _profile_with(tmp_path, "lsb: 1.0e-5}", "lsb: 1.6e-6}")
    elif case == "fine":  # the mean rate alone is past int16: refused at load
        prof = _profile_with(tmp_path, "lsb: 1.0e-5}", "lsb: 1.0e-7}")
    elif case == "name":
        prof = _profile_with(tmp_path, "name: paper_example", "name: 2fast")
    elif case == "mismatch":
        prof = _profile_with(tmp_path, "name: paper_example", "name: other_robot")
    elif case == "lsb_type":
        prof = _profile_with(tmp_path, "type: int16, lsb: 1.0e-4", "type: int8, lsb: 1.0e-4")
    capsys.readouterr()
    out = tmp_path / "out"
    assert main(["compile", plan, "--profile", prof, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert words in err, err
    assert not out.exists()
    if case == "overflow":
        assert "l" in err and "int16 range [-32768, 32767]" in err


def test_failed_compile_leaves_an_existing_build_alone(paper_build, tmp_path, capsys):
    d = _copy(paper_build, tmp_path / "b")
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    prof = _profile_with(tmp_path, "lsb: 1.0e-5}", "lsb: 1.0e-7}")
    assert main(["compile", GOLDEN_PLAN, "--profile", prof, "-o", str(d)]) == 2
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before


def test_verify_bad_input_is_exit_2(tmp_path, capsys):
    assert main(["verify", str(tmp_path / "nothing")]) == 2
    d = tmp_path / "d"
    d.mkdir()
    (d / "x.json").write_text(json.dumps({"format": "hopper-build/1", "checksum": "bad"}))
    assert main(["verify", str(d)]) == 2
    assert capsys.readouterr().err.count("\n") == 2


def test_build_command_plans_compiles_and_verifies(tmp_path, capsys):
    out = tmp_path / "build"
    assert main(["build", PAPER_PROFILE, "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "all" not in text or "FAIL" not in text
    assert sorted(p.name for p in out.iterdir()) == [
        "paper_example.c",
        "paper_example.h",
        "paper_example.json",
        "paper_example.plan.json",
    ]
    assert "firmware sources:" in text and str(out / "paper_example.h") in text
    record = read_manifest(out).manifest.document["verification"]  # ready to stream
    assert record["checks"][0] == "sources match the manifest's hashes"
    # verify without --plan takes the build's own plan file, and checks against it
    assert main(["verify", str(out), "--no-record"]) == 0
    text = capsys.readouterr().out
    assert "PASS  plan matches build" in text and "no plan given" not in text
    for axis in ("psi", "l"):  # every tick of table and form against the plan's u(k dt)
        assert f"PASS  {axis}: within 1 LSB of the plan" in text
        assert f"PASS  {axis}: playback displacement" in text


@pytest.mark.parametrize("profile", SINGLE_PROFILES)
def test_every_shipped_profile_builds(tmp_path, capsys, profile):
    out = tmp_path / "b"
    assert main(["build", os.path.join(PROFILES, profile), "-o", str(out)]) == 0
    man = read_manifest(out)
    for axis in man.axes.values():
        assert axis.table[0] == 0 and axis.table[-1] == 0
    assert math.isfinite(man.manifest.document["axes"]["psi"]["displacement_error"])


@pytest.mark.parametrize(
    "kw,words",
    [
        ({"name": "stdio"}, "shadow the standard header <stdio.h>"),
        ({"name": "bad */ name"}, "C identifier"),
        ({"description": "ok */\n#define X 1\n/* ok"}, "printable ASCII"),
        ({"description": "ok */ #define X 1 /* ok"}, "cannot stand in a C comment"),
    ],
)
def test_text_that_would_break_the_c_is_refused(kw, words):
    plan = read_plan(GOLDEN_PLAN)
    fw = FirmwareConfig(1000, AxisFormat("int16", 1e-4), AxisFormat("int16", 1e-5))
    if "name" in kw:
        plan = replace(plan, name=kw.pop("name"))
    with pytest.raises(CompileError, match=re.escape(words)):
        compile_set(plan, fw, **kw)


def test_a_broken_compiler_is_the_environment_exit_2(paper_build, tmp_path, capsys, monkeypatch):
    # gcc without cc1 (a half-installed compiler): bad environment, not a failed check
    fake = tmp_path / "bin"
    fake.mkdir()
    gcc = fake / "gcc"
    gcc.write_text(
        "#!/bin/sh\necho \"gcc: fatal error: cannot execute 'cc1': No such file\" >&2\nexit 1\n"
    )
    gcc.chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake}:{os.environ['PATH']}")
    assert main(["verify", str(paper_build)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot execute 'cc1'" in err, err


@pytest.mark.parametrize("smooth", [False, True])
def test_goal_equal_to_start_builds_all_zero_tables(tmp_path, capsys, smooth):
    # issue 10: with lsb: auto the planner's residue must not be scaled up to full range
    prof = tmp_path / "stay.yaml"
    prof.write_text(
        "name: stay_put\n"
        "robot: {body_inertia: 16.66, leg_mass: 10.0, upper_leg_length: 0.5}\n"
        "maneuver:\n  duration: 1.0\n"
        "  start: {psi: 10 deg, l: 0.1, theta: 5 deg}\n"
        "  goal:  {psi: 10 deg, l: 0.1, theta: 5 deg}\n"
        f"planner: {{parametrization: {{smooth_ends: {str(smooth).lower()}}}}}\n"
        "firmware:\n  rate_hz: 1000\n"
        "  axes: {psi: {type: int16, lsb: auto}, l: {type: int16, lsb: auto}}\n"
    )
    out = tmp_path / "b"
    assert main(["build", str(prof), "-o", str(out)]) == 0
    man = read_manifest(out)
    for axis in man.axes.values():
        assert not axis.table.any() and axis.table.shape == (1001,)
    plan = read_plan(out / "stay_put.plan.json").entry
    assert not any(plan.psi_poly) and not any(plan.l_poly) and plan.energy == 0.0
