"""The layering of shared/STYLE.md, held by the imports of every module (module-level and lazy ones).

The graph is copied here as data: a change to it is a design decision, made in both places.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("commandline", "robot", "envs", "collect", "model", "train", "viz", "live", "report", "bench")
# package -> the project packages it may import (itself always). bench -> any package, but nothing
# imports report or bench: the more specific rule wins, so bench may not import report either.
ALLOWED = {
    "bench": {"robot", "envs", "collect", "model", "train", "viz", "live"},
    "report": {"envs", "robot", "model", "collect", "train", "viz", "live"},
    "live": {"envs", "robot", "model", "collect", "train", "viz"},
    "train": {"model", "collect", "viz"},
    "collect": {"envs", "robot", "viz"},
    "envs": {"robot"},
    "robot": set(),
    "model": set(),
    "viz": set(),
    "commandline": set(),
}
ANYONE_MAY_IMPORT = {"commandline"}  # the command convention: parsing, one-line errors, exit codes
COMMANDLINE_MAY_IMPORT = {"tyro"}  # and the standard library
TORCH_OK = {"model", "train", "live", "report", "bench"}
GYM_FREE = {"robot", "model", "viz", "commandline"}  # robot -> pybullet, numpy; model -> torch; viz -> rerun, numpy
IMPORT_CALLS = {"import_module", "__import__"}  # importlib.import_module("x") and __import__("x") with a literal


def imported_roots(source: str, filename: str = "<source>") -> list[tuple[int, str]]:
    """(line, top-level name) of every absolute import anywhere in `source`: module level, inside
    functions and classes, under `if TYPE_CHECKING`, and import_module/__import__ calls on a literal."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name.split(".")[0]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split(".")[0]))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
            if name in IMPORT_CALLS:
                found.append((node.lineno, node.args[0].value.split(".")[0]))
    return found


def project_modules_run(source: str, filename: str = "<source>") -> list[tuple[int, str]]:
    """(line, module) of every project module a command list in `source` runs as `python -m MODULE`: a list
    or tuple literal holding "-m" and then a project module's name. Such a subprocess is an import the
    walk above cannot see (shared/STYLE.md: call the code instead)."""
    found = []
    for node in ast.walk(ast.parse(source, filename)):
        if isinstance(node, (ast.List, ast.Tuple)):
            items = node.elts
            for flag, module in zip(items, items[1:]):
                if (isinstance(flag, ast.Constant) and flag.value == "-m" and isinstance(module, ast.Constant)
                        and isinstance(module.value, str) and module.value.split(".")[0] in ALLOWED):
                    found.append((module.lineno, module.value))
    return found


def violations(package: str, source: str, where: str) -> list[str]:
    """One line per import of `source` (a module of `package`) that crosses the layering, and per project
    module it runs in a subprocess."""
    allowed = ALLOWED[package]
    problems = [f"{where}:{line}: {package}/ runs {module} in a subprocess (call the code: an import the "
                "layering can see)" for line, module in project_modules_run(source, where)]
    for line, name in imported_roots(source, where):
        at = f"{where}:{line}"
        if (package == "commandline" and name != package and name not in sys.stdlib_module_names
                and name not in COMMANDLINE_MAY_IMPORT):
            problems.append(f"{at}: commandline/ imports {name} (only tyro and the standard library)")
        if name in ALLOWED and name != package and name not in allowed | ANYONE_MAY_IMPORT:
            problems.append(f"{at}: {package}/ imports {name}/ (allowed: {', '.join(sorted(allowed)) or 'none'})")
        if name == "torch" and package not in TORCH_OK:
            problems.append(f"{at}: {package}/ imports torch (only {', '.join(sorted(TORCH_OK))} may)")
        if name == "gymnasium" and package in GYM_FREE:
            problems.append(f"{at}: {package}/ imports gymnasium")
    return problems


def test_the_graph_is_the_style_guides():
    assert set(ALLOWED) == set(PACKAGES)
    assert all(package not in allowed for package, allowed in ALLOWED.items())
    assert sorted(p for p, allowed in ALLOWED.items() if "live" in allowed) == ["bench", "report"]
    assert not any({"report", "bench"} & allowed for allowed in ALLOWED.values())


def test_the_walk_finds_lazy_imports_and_names_file_and_line():
    source = (
        "import numpy as np\n"
        "from robot import Track\n"
        "from . import sibling\n"
        "def f():\n"
        "    import torch.nn\n"
        "    from envs.line_tracer import LineTracerEnv\n"
        "    return importlib.import_module('live.loop'), __import__('gymnasium')\n"
    )
    assert imported_roots(source) == [(1, "numpy"), (2, "robot"), (5, "torch"), (6, "envs"), (7, "live"),
                                      (7, "gymnasium")]
    assert violations("robot", source, "robot/x.py") == [
        "robot/x.py:5: robot/ imports torch (only bench, live, model, report, train may)",
        "robot/x.py:6: robot/ imports envs/ (allowed: none)",
        "robot/x.py:7: robot/ imports live/ (allowed: none)",
        "robot/x.py:7: robot/ imports gymnasium",
    ]
    assert violations("bench", source, "bench/x.py") == []
    assert violations("commandline", "import tyro, argparse\nimport numpy\nfrom robot import Track\n", "c.py") == [
        "c.py:2: commandline/ imports numpy (only tyro and the standard library)",
        "c.py:3: commandline/ imports robot (only tyro and the standard library)",
        "c.py:3: commandline/ imports robot/ (allowed: none)",
    ]
    assert violations("robot", "from commandline import run_command\n", "robot/x.py") == []  # anyone may


def test_a_subprocess_that_runs_a_project_module_is_an_import_the_layering_sees():
    source = (
        "import subprocess, sys\n"
        "subprocess.run([sys.executable, '-m', 'live.cli', '--steps', '5'])\n"
        "subprocess.run((sys.executable, '-m',\n    'collect.cli'))\n"
        "subprocess.run([sys.executable, '-m', 'pytest'])\n"  # not the project's: allowed
        "subprocess.run([sys.executable, '-c', 'import live'])\n"
    )
    assert project_modules_run(source) == [(2, "live.cli"), (4, "collect.cli")]
    assert violations("bench", source, "bench/x.py") == [
        "bench/x.py:2: bench/ runs live.cli in a subprocess (call the code: an import the layering can see)",
        "bench/x.py:4: bench/ runs collect.cli in a subprocess (call the code: an import the layering can see)",
    ]


def test_every_module_keeps_to_the_layering():
    problems, modules = [], 0
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            modules += 1
            where = str(path.relative_to(ROOT))
            problems += violations(package, path.read_text(encoding="utf-8"), where)
    assert modules > 50  # the walk found the tree
    assert not problems, "imports that cross the layering of shared/STYLE.md:\n" + "\n".join(problems)
