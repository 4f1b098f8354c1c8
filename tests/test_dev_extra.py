"""`pip install -e ".[dev]"` (the README's test command) installs every module the tests import: each
third-party import of tests/ comes from a distribution that pyproject.toml names, among the dependencies or
in the dev extra."""

from __future__ import annotations

import ast
import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
PROJECT_PACKAGES = {"commandline", "robot", "envs", "collect", "model", "train", "viz", "live", "report", "bench",
                    "assets", "tests"}


def _declared() -> set[str]:
    """Normalised distribution names of the dependencies and the dev extra."""
    requirements = [*PROJECT["dependencies"], *PROJECT["optional-dependencies"]["dev"]]
    return {re.split(r"[\s<>=!~\[;]", r, maxsplit=1)[0].lower().replace("_", "-") for r in requirements}


def _imported(folder: Path) -> dict[str, str]:
    """Top-level module -> a file importing it, for every absolute import in `folder` (below the project)."""
    return {m: str(Path(w).relative_to(ROOT)) for m, w in _imported_anywhere(folder).items()}


def _imported_anywhere(folder: Path) -> dict[str, str]:
    found = {}
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module else [])
            for name in names:
                found.setdefault(name.split(".")[0], str(path))
    return found


def test_every_third_party_module_the_tests_import_is_declared():
    providers = metadata.packages_distributions()
    missing = []
    for module, where in _imported(ROOT / "tests").items():
        if module in sys.stdlib_module_names or module in PROJECT_PACKAGES:
            continue
        distributions = {d.lower().replace("_", "-") for d in providers.get(module, [])}
        assert distributions, f"{where} imports {module}, which no installed distribution provides"
        if not distributions & _declared():
            missing.append(f"{module} ({where}; from {', '.join(sorted(distributions))})")
    assert not missing, "imported by the tests but in neither the dependencies nor the dev extra: " + ", ".join(missing)


def test_the_check_sees_an_undeclared_import(tmp_path):
    (tmp_path / "t.py").write_text("import psutil\nfrom PIL import Image\nimport json\n")
    found = {m: Path(w).name for m, w in _imported_anywhere(tmp_path).items()}
    assert found == {"psutil": "t.py", "PIL": "t.py", "json": "t.py"}
    assert {"psutil", "pillow", "playwright", "pytest"} <= _declared()
