"""``hopper-fw plot`` of a library: the grid's energy, its gaps by kind with the limits
binding there, the terminal errors and (from a build) the blend's theta error per cell."""

import copy
import json
import os
import shutil

import numpy as np
import pytest

from hopper_fw.cli import main
from hopper_fw.fileio import content_checksum

from .conftest import ROOT

pytest.importorskip("matplotlib")

GOLDEN_PLAN = os.path.join(ROOT, "tests", "golden_lib", "small_lib.plan.json")
SMALL = os.path.join(ROOT, "tests", "data", "small_library.yaml")


def _gapped(doc: dict) -> dict:
    """The 3 x 2 golden library with point 0 unreachable (psi_rate and l_max binding) and
    point 1 the planner's failure, as a planner would record them: the first cell has gaps,
    the second blends."""
    doc = copy.deepcopy(doc)
    points = {m["index"]: m for m in doc["maneuvers"]}
    doc["maneuvers"] = [None if m["index"] in (0, 1) else m for m in doc["maneuvers"]]
    doc["unreachable"] = [
        {"index": 0, "point": {"goal.psi": points[0]["goal"]["psi"],
                               "goal.theta": points[0]["goal"]["theta"]},
         "kind": "unreachable", "reason": "goal unreachable: closest 0.116",
         "binding": ["l_max", "psi_rate"], "closest": 0.116},
        {"index": 1, "point": {"goal.psi": points[1]["goal"]["psi"],
                               "goal.theta": points[1]["goal"]["theta"]},
         "kind": "planner failed", "reason": "no start converged", "binding": [],
         "closest": None},
    ]  # fmt: skip
    doc["gaps_allowed"] = True
    return doc


def _write(doc: dict, path) -> str:
    doc["checksum"] = content_checksum(doc)
    path.write_text(json.dumps(doc, indent=2))
    return str(path)


@pytest.fixture(scope="module")
def golden_doc():
    with open(GOLDEN_PLAN) as f:
        return json.load(f)


def _texts(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes for t in ax.texts]


def _panel(fig, word: str) -> np.ma.MaskedArray:
    """The values drawn in the panel whose title has ``word``."""
    (ax,) = [ax for ax in fig.axes if word in ax.get_title()]
    return ax.collections[0].get_array()


def _titles(fig) -> list[str]:
    return [ax.get_title() for ax in fig.axes if ax.get_title()]


def test_a_library_plan_with_gaps_is_drawn_with_its_gaps_named(tmp_path, golden_doc, capsys):
    from hopper_fw.plot import library_figure, load_input

    path = _write(_gapped(golden_doc), tmp_path / "gapped.plan.json")
    png = tmp_path / "lib.png"
    assert main(["plot", path, "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "plot of the plan file written to" in capsys.readouterr().out
    assert main(["plot", path, "-o", str(tmp_path / "lib.svg")]) == 0
    assert b"<svg" in (tmp_path / "lib.svg").read_bytes()[:400]
    fig = library_figure(load_input(path))
    titles = _titles(fig)
    assert len(titles) == 3 and "energy" in titles[0] and "terminal error" in titles[1]
    assert "blend theta error per cell" in titles[2]
    assert any("from a build only" in t for t in _texts(fig))  # and says so
    (legend,) = [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    texts = sorted(t.get_text() for t in legend.get_texts())
    assert texts == ["planner failed", "unreachable: psi_rate+l_max"]  # kind, binding set
    assert "4 of 6 grid points planned, 1 planner failed, 1 unreachable" in fig._suptitle.get_text()
    energy = _panel(fig, "energy")
    assert energy.mask.sum() == 2 and energy.count() == 4  # the gaps are blank


def test_a_library_build_adds_the_blend_error_of_every_cell(tmp_path, golden_doc):
    from hopper_fw.compiler.manifest import read_build
    from hopper_fw.plot import library_figure, load_input

    plan = _write(_gapped(golden_doc), tmp_path / "small_lib.plan.json")
    profile = tmp_path / "allow.yaml"
    with open(SMALL) as f:
        text = f.read()
    old = "goal.theta: {from: 1 deg, to: 3 deg, steps: 2}\n"
    profile.write_text(text.replace(old, old + "  gaps: allow\n"))
    out = tmp_path / "build"
    assert main(["compile", plan, "--profile", str(profile), "-o", str(out)]) == 0
    shutil.copy(plan, out / "small_lib.plan.json")
    blend = read_build(out).blend
    for where in (out, out / "small_lib.json"):  # the directory or its manifest
        fig = library_figure(load_input(str(where)))
        assert f"blend theta bound {blend['theta_bound']:.2e} rad" in fig._suptitle.get_text()
        cells = _panel(fig, "per cell")  # per cell of the 3 x 2 grid
        assert cells.shape == (2, 1) and list(cells.mask.ravel()) == [True, False]
        assert blend["cell_errors"][0] is None and cells[1, 0] == blend["cell_errors"][1] > 0
    assert main(["plot", str(out), "-o", str(tmp_path / "b.png")]) == 0


def test_a_gapless_build_draws_each_cells_error(tmp_path):
    from hopper_fw.compiler.manifest import read_build
    from hopper_fw.plot import library_figure, load_input

    out = tmp_path / "build"
    assert main(["compile", GOLDEN_PLAN, "--profile", SMALL, "-o", str(out)]) == 0
    shutil.copy(GOLDEN_PLAN, out)
    blend = read_build(out).blend
    fig = library_figure(load_input(str(out)))
    cells = _panel(fig, "per cell")
    assert np.allclose(cells.ravel(), blend["cell_errors"])


def test_more_than_two_axes_give_one_row_of_slices_per_value(tmp_path, golden_doc):
    """A third axis (start.theta, 2 values): two rows of three panels, each row's
    titled with its value."""
    from hopper_fw.plot import library_figure, load_input

    doc = copy.deepcopy(golden_doc)
    doc["grid"]["axes"].append({"key": "start.theta", "start": 0.0, "stop": 0.01, "steps": 2})
    doc["grid"]["count"] = 12
    entries = []
    for m in golden_doc["maneuvers"]:
        for j, theta in enumerate((0.0, 0.01)):
            e = copy.deepcopy(m)
            e["index"] = 2 * m["index"] + j
            e["start"]["theta"] = theta
            entries.append(e)
    doc["maneuvers"] = entries
    path = _write(doc, tmp_path / "three.plan.json")
    fig = library_figure(load_input(path))
    titles = _titles(fig)
    assert len(titles) == 6
    assert sum(t.endswith("start.theta (deg) = 0") for t in titles) == 2  # energy, terminal
    assert sum(t.endswith("start.theta (deg) = 0.573") for t in titles) == 2


@pytest.mark.parametrize(
    "content, words",
    [
        ("{not json", "not valid JSON"),
        ('{"format": "hopper-library-build/1"}', "manifest"),
        ('{"format": "something else"}', "format"),
    ],
)
def test_bad_input_gives_one_line_and_exit_2(tmp_path, capsys, content, words):
    bad = tmp_path / "bad.json"
    bad.write_text(content)
    assert main(["plot", str(bad), "-o", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("hopper-fw plot: error:") and words in err
    assert not (tmp_path / "x.png").exists()


def test_a_build_without_its_plan_or_with_another_is_refused(tmp_path, golden_doc, capsys):
    out = tmp_path / "build"
    assert main(["compile", GOLDEN_PLAN, "--profile", SMALL, "-o", str(out)]) == 0
    capsys.readouterr()
    assert main(["plot", str(out), "-o", str(tmp_path / "x.png")]) == 2
    assert "no small_lib.plan.json beside the manifest" in capsys.readouterr().err
    _write(_gapped(golden_doc), out / "small_lib.plan.json")
    assert main(["plot", str(out), "-o", str(tmp_path / "x.png")]) == 2
    assert "not the plan small_lib was compiled from" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "nowhere"), "-o", str(tmp_path / "x.png")]) == 2
    assert not (tmp_path / "x.png").exists()


def test_a_duration_axis_draws_one_cell_per_duration_value(tmp_path):
    """goal.psi x duration (3 x 2): the blend's cells are the psi cells at each duration
    value (2 x 2), drawn centred on the durations, as the manifest lists them."""
    from hopper_fw.compiler.manifest import read_build
    from hopper_fw.plot import library_figure, load_input

    profile = tmp_path / "duration.yaml"
    with open(SMALL) as f:
        text = f.read()
    old = "goal.theta: {from: 1 deg, to: 3 deg, steps: 2}"
    profile.write_text(text.replace(old, "duration:   {from: 0.8, to: 1.2, steps: 2}"))
    out = tmp_path / "build"
    assert main(["library", str(profile), "-o", str(out)]) == 0
    blend = read_build(out).blend
    assert blend["available"] and len(blend["cell_errors"]) == 4
    fig = library_figure(load_input(str(out)))
    (ax,) = [ax for ax in fig.axes if "per cell" in ax.get_title()]
    cells = ax.collections[0].get_array()
    assert cells.shape == (2, 2) and np.allclose(cells.ravel(), blend["cell_errors"])
    assert np.allclose(ax.get_xlim(), (0.6, 1.4))  # one column around each duration
    assert not any("no blend" in t for t in _texts(fig))
