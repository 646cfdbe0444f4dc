"""docs/contracts.md and the README's architecture name only what exists: every module and
``module.name`` they mention imports, every file path they name is there."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONTRACTS = ROOT / "docs" / "contracts.md"
README = ROOT / "README.md"

#: ``planner.x.y``, ``api.x``, ``dynamics.x.Name.attr`` inside backticks.
_DOTTED = re.compile(r"(?<![\w.])((?:planner|api|dynamics)(?:\.[A-Za-z_]\w*)+)")
#: Repository paths such as ``api/outcomes.py`` or ``tests/api/export_rules.py``.
_PATH = re.compile(r"(?<![\w./])((?:planner|api|dynamics|bench|docs|tests|docker)/[\w/.\-]*\w)")


def _code_spans(text: str) -> list[str]:
    return re.findall(r"`([^`]+)`", text)


def _dotted_names(text: str) -> list[str]:
    return sorted({m for span in _code_spans(text) for m in _DOTTED.findall(span)})


def _resolve(name: str) -> str | None:
    """None when ``name`` is an importable module, or a module's attribute (chain); else why not."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        module_name = ".".join(parts[:i])
        try:
            obj = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name is not None and not module_name.startswith(exc.name):
                return f"importing {module_name} failed: {exc}"  # a broken import, not absence
            continue
        for depth, attr in enumerate(parts[i:], start=i):
            if not hasattr(obj, attr):
                return f"{'.'.join(parts[:depth])} has no attribute {attr!r}"
            obj = getattr(obj, attr)
        return None
    return "no such module"


def test_the_scan_finds_names_and_refuses_missing_ones() -> None:
    # The checks below could pass vacuously if the patterns matched nothing.
    names = _dotted_names(CONTRACTS.read_text())
    assert "planner.batch" in " ".join(names) and len(names) > 50
    assert _resolve("planner.batch.run_items") is None
    assert _resolve("planner.batch.no_such_function") is not None
    assert _resolve("planner.no_such_module") is not None


@pytest.mark.parametrize("name", _dotted_names(CONTRACTS.read_text()))
def test_every_module_name_in_the_contracts_exists(name: str) -> None:
    assert _resolve(name) is None, f"docs/contracts.md names {name}: {_resolve(name)}"


@pytest.mark.parametrize("doc", [CONTRACTS, README], ids=["contracts", "readme"])
def test_every_repository_path_named_exists(doc: Path) -> None:
    text = doc.read_text()
    if doc == README:
        # The architecture pictures are code blocks: their first column names the modules.
        section = text[text.index("## Architecture") : text.index("## More")]
        spans = [line.split()[0] for line in section.splitlines() if re.match(r"\w+/", line)]
    else:
        spans = _code_spans(text)
    paths = sorted({p for span in spans for p in _PATH.findall(span)})
    assert paths, f"no paths found in {doc.name}"
    missing = [p for p in paths if not _path_exists(p)]
    assert not missing, f"{doc.name} names paths that do not exist: {missing}"


def _path_exists(path: str) -> bool:
    """``path`` is a file or folder, or ``script/module.name`` a name defined in ``module.py``."""
    if (ROOT / path).exists():
        return True
    module, _, name = path.rpartition(".")
    source = ROOT / f"{module}.py"
    return bool(name) and source.is_file() and f"def {name}(" in source.read_text()


def test_the_readme_architecture_covers_every_planner_stage() -> None:
    section = README.read_text().split("## Architecture", 1)[1].split("## More", 1)[0]
    packages = sorted(p.name for p in (ROOT / "planner").iterdir() if (p / "__init__.py").exists())
    stages = [p for p in packages if p not in ("data",)]
    missing = [p for p in stages if f"planner/{p}" not in section]
    assert not missing, f"the README's architecture leaves out planner/{missing}"
