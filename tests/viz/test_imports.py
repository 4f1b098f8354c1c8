import ast
import sys
from pathlib import Path

import viz

ALLOWED = {"rerun", "numpy", "viz", "commandline"}  # commandline: the --rerun flag's grammar (shared/STYLE.md)


def test_viz_imports_only_rerun_numpy_commandline_and_the_standard_library():
    for path in Path(viz.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                roots = [alias.name.split(".")[0] for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                roots = [node.module.split(".")[0]]
            else:
                continue
            for root in roots:
                assert root in ALLOWED or root in sys.stdlib_module_names, f"{path.name} imports {root}"
