"""The stages meet only through their files: what each entry point imports."""

import json
import subprocess
import sys

import pytest

from .conftest import GOLDEN

SOLVERS = {
    "hopper_fw.planner." + m
    for m in ("solve", "pso", "refine", "physics", "objective", "trajectory", "basis", "paper")
}


def _loaded(*modules: str) -> set[str]:
    """The modules a fresh interpreter has loaded after importing ``modules``."""
    code = (
        "import importlib, json, sys\n"
        f"for m in {list(modules)!r}: importlib.import_module(m)\n"
        "print(json.dumps(sorted(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(json.loads(out.stdout))


@pytest.mark.parametrize(
    "modules",
    [
        ("hopper_fw.compiler.build", "hopper_fw.compiler.verify", "hopper_fw.compiler.manifest"),
        ("hopper_fw.profile",),
    ],
)
def test_the_compiler_and_the_profile_reader_load_no_planner_solver(modules):
    loaded = _loaded(*modules)
    assert not loaded & SOLVERS, sorted(loaded & SOLVERS)
    assert "scipy" not in loaded


def test_the_streamer_loads_neither_the_planner_nor_scipy():
    loaded = _loaded(
        "hopper_fw.profile",
        "hopper_fw.canbus.streamer",
        "hopper_fw.canbus.dbc",
        "hopper_fw.canbus.simulator",
    )
    assert not {m for m in loaded if m.startswith("hopper_fw.planner.")} - {
        "hopper_fw.planner.config"
    }
    assert "scipy" not in loaded
    assert not {m for m in loaded if m.startswith("hopper_fw.compiler.")} - {
        "hopper_fw.compiler.config",
        "hopper_fw.compiler.manifest",
    }
    assert "canopen" not in loaded  # only the cia402 protocol imports it
    assert not {m for m in loaded if m.startswith("hopper_fw.canbus.cia402")}


def test_the_registry_loads_none_of_the_modules_it_names():
    from hopper_fw.canbus.registry import PROTOCOLS

    loaded = _loaded("hopper_fw.canbus.registry")
    assert {m for m in loaded if m.startswith("hopper_fw.canbus")} == {
        "hopper_fw.canbus",
        "hopper_fw.canbus.registry",
    }
    named = {
        getattr(e, part).partition(":")[0]
        for e in PROTOCOLS.values()
        for part in ("link", "driver", "bus_load", "dbc_writer", "driver_filters", "settings")
        if getattr(e, part)
    }
    assert "hopper_fw.canbus.cia402_link" in named
    assert not _imports(_canbus_sources()["hopper_fw.canbus.registry"]) & named


def _canbus_sources() -> dict[str, str]:
    """Module name -> source of every module of hopper_fw.canbus."""
    import pathlib

    from tests.conftest import ROOT

    package = pathlib.Path(ROOT) / "hopper_fw" / "canbus"
    out = {}
    for path in sorted(package.glob("*.py")):
        name = "hopper_fw.canbus" + ("" if path.stem == "__init__" else "." + path.stem)
        out[name] = path.read_text(encoding="utf-8")
    return out


def _imports(source: str) -> set[str]:
    """Every module an ``import`` statement anywhere in ``source`` names (module level,
    in functions, under TYPE_CHECKING); ``from package import name`` names
    ``package.name`` too, since ``name`` may be a submodule."""
    import ast

    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names}
    return out


def test_no_import_circle_in_the_canbus_package():
    sources = _canbus_sources()
    graph = {m: _imports(src) & set(sources) - {m} for m, src in sources.items()}
    for cia402 in ("hopper_fw.canbus.cia402_link", "hopper_fw.canbus.cia402_drive"):
        assert cia402 in graph
    for common in ("hopper_fw.canbus.links", "hopper_fw.canbus.simulator"):
        assert not {m for m in graph[common] if m.startswith("hopper_fw.canbus.cia402")}
    done: set[str] = set()

    def visit(module: str, path: tuple[str, ...]) -> None:
        assert module not in path, " -> ".join((*path[path.index(module) :], module))
        if module not in done:
            for dep in sorted(graph[module]):
                visit(dep, (*path, module))
            done.add(module)

    for module in graph:
        visit(module, ())


def test_only_the_cia402_protocol_loads_canopen():
    loaded = _loaded(
        "hopper_fw.canbus.cia402", "hopper_fw.canbus.cia402_link", "hopper_fw.canbus.cia402_drive"
    )
    assert "canopen" not in loaded  # importing the modules is not enough...
    code = (
        "import sys, json\n"
        "from hopper_fw.canbus import BusConfig\n"
        "from hopper_fw.canbus.links import make_link\n"
        "from hopper_fw.compiler.manifest import read_manifest\n"
        f"make_link(BusConfig(protocol='cia402'), read_manifest({GOLDEN!r}))\n"
        "print(json.dumps('canopen' in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout)  # ...a cia402 link is


def test_the_readme_error_tree_lists_every_error_class_with_its_exit_status():
    import inspect
    import os

    from hopper_fw import errors
    from tests.conftest import ROOT

    readme = open(os.path.join(ROOT, "README.md"), encoding="utf-8").read()
    tree = readme[readme.index("HopperError\n├") :]
    tree = tree[: tree.index("```")]
    classes = [
        c
        for _, c in inspect.getmembers(errors, inspect.isclass)
        if issubclass(c, errors.HopperError)
    ]
    assert len(classes) >= 10
    for cls in classes:
        line = next(
            (
                ln
                for ln in tree.splitlines()
                if f" {cls.__name__}" in ln or ln.startswith(cls.__name__)
            ),
            None,
        )
        assert line is not None, cls.__name__
        if cls is not errors.HopperError:
            assert f" {cls.exit_code} " in line, (cls.__name__, line)
    assert not issubclass(errors.VerifyError, AssertionError)  # tools read that as a bug
