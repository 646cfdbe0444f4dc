"""The service's code keeps STYLE's shape: no function in ``api/`` (nor the batch loop it runs
on, ``planner/batch.py``) is longer than 80 lines."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MAX_LINES = 80


def _long_functions(paths: list[Path], root: Path = ROOT) -> list[str]:
    out = []
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_LINES:
                    out.append(f"{path.relative_to(root)}::{node.name} ({lines} lines)")
    return out


def test_no_function_in_api_is_over_80_lines() -> None:
    files = sorted((ROOT / "api").rglob("*.py")) + [ROOT / "planner" / "batch.py"]
    assert len(files) > 40
    assert _long_functions(files) == []


def test_the_check_sees_a_long_function(tmp_path: Path) -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    long_one = tmp_path / "long.py"
    long_one.write_text(f"def too_long():\n{body}\n")
    short = tmp_path / "short.py"
    short.write_text("def fine():\n    return 1\n")
    found = [s.split("::")[1] for s in _long_functions([long_one, short], tmp_path)]
    assert found == ["too_long (81 lines)"]
