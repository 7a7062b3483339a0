"""The stages meet only through their files: what each entry point imports."""

import json
import subprocess
import sys

import pytest

from .conftest import GOLDEN

SOLVERS = {
    "hopper_fw.planner." + m
    for m in "solve pso refine physics objective trajectory basis paper emit evidence".split()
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


def test_the_command_line_parser_loads_no_numpy():
    # a driver simulator on a small bench CPU pays only for what it runs
    code = (
        "import json, sys\n"
        "from hopper_fw.cliargs import build_parser\n"
        "build_parser().parse_args(['sim-driver', '--node', '1'])\n"
        "print(json.dumps(sorted(sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "numpy" not in json.loads(out.stdout)


def test_the_streamer_loads_neither_the_planner_nor_scipy():
    loaded = _loaded(
        "hopper_fw.profile",
        "hopper_fw.canbus.streamer",
        "hopper_fw.canbus.dbc",
        "hopper_fw.canbus.simulator",
    )
    assert not {m for m in loaded if m.startswith("hopper_fw.planner.")} - {
        "hopper_fw.planner.config",
        "hopper_fw.planner.sensitivity",  # numpy only: the record a manifest holds
    }
    assert "scipy" not in loaded
    assert not {m for m in loaded if m.startswith("hopper_fw.compiler.")} - {
        "hopper_fw.compiler.config",
        "hopper_fw.compiler.manifest",
        "hopper_fw.compiler.view",  # the layout a build and its manifest share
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
    assert not _import_graph()["hopper_fw.canbus.registry"] & named


def _import_graph() -> dict[str, set[str]]:
    """Module of hopper_fw -> the modules of hopper_fw it imports, from every import
    statement in it (module level, in functions, under TYPE_CHECKING: each still ties the
    two together); ``from package import name`` names ``package.name`` where that is a
    module; a package is its ``__init__``."""
    import ast
    import pathlib

    from tests.conftest import ROOT

    root = pathlib.Path(ROOT)
    paths = {}
    for path in sorted((root / "hopper_fw").rglob("*.py")):
        parts = path.relative_to(root).with_suffix("").parts
        paths[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {}
    for module, path in paths.items():
        package = module if path.stem == "__init__" else module.rpartition(".")[0]
        found = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the module's package, one level up per dot
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                found |= {base} | {f"{base}.{a.name}" for a in node.names}
        graph[module] = {m for m in found if m in paths and m != module}
    return graph


def test_no_import_circle_inside_hopper_fw():
    graph = _import_graph()
    assert len(graph) > 40 and "hopper_fw.canbus.cia402_link" in graph
    assert {"hopper_fw.compiler.cgen", "hopper_fw.errors"} <= graph["hopper_fw.compiler.build"]
    assert "hopper_fw.canbus.protocol" in graph["hopper_fw.canbus.links"]  # from pkg import mod
    assert _circles(graph) == []
    for common in ("hopper_fw.canbus.links", "hopper_fw.canbus.simulator"):
        assert not {m for m in graph[common] if m.startswith("hopper_fw.canbus.cia402")}


def test_the_circle_finder_finds_one():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _circles(graph) == [["a", "b", "c"]]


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


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out
