"""The code keeps STYLE's shape (issue 15's "Done when", held by an AST scan of the source):

- no function in ``planner/`` or ``api/`` is longer than 80 lines, numba kernels (``@njit`` /
  ``@numba.njit``) aside;
- no module replaces its own class (``sys.modules[__name__].__class__ = ...``, which made a module
  callable);
- no name of a package (``planner``, ``api``, ``dynamics`` and their sub-packages) is both one of
  its submodules and something else its ``__init__`` binds (a function, a class, a value), and no
  package resolves names lazily (a module ``__getattr__``): ``import pkg.name`` and
  ``pkg.name`` must mean the same object.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MAX_LINES = 80
PACKAGES = ("planner", "api", "dynamics")


def _sources(*tops: str, root: Path = ROOT) -> list[Path]:
    return sorted(p for top in tops for p in (root / top).rglob("*.py"))


def _is_numba_kernel(node: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    for dec in node.decorator_list:
        target = dec.func if isinstance(dec, ast.Call) else dec
        if isinstance(target, ast.Name) and target.id == "njit":
            return True
        if (
            isinstance(target, ast.Attribute)
            and target.attr == "njit"
            and isinstance(target.value, ast.Name)
            and target.value.id == "numba"
        ):
            return True
    return False


def _long_functions(paths: list[Path], root: Path = ROOT) -> list[str]:
    out = []
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_LINES and not _is_numba_kernel(node):
                    out.append(f"{path.relative_to(root)}::{node.name} ({lines} lines)")
    return out


def _class_swaps(paths: list[Path], root: Path = ROOT) -> list[str]:
    """Assignments to ``sys.modules[...].__class__`` (or ``setattr`` of it)."""
    out = []
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets: list[ast.expr] = []
            if isinstance(node, ast.Assign):
                targets = list(node.targets)
            elif isinstance(node, ast.AugAssign | ast.AnnAssign):
                targets = [node.target]
            elif (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name)
                and node.func.id == "setattr"
                and len(node.args) >= 2
                and isinstance(node.args[1], ast.Constant)
                and node.args[1].value == "__class__"
            ):
                targets = [ast.Attribute(value=node.args[0], attr="__class__")]
            for t in targets:
                if (
                    isinstance(t, ast.Attribute)
                    and t.attr == "__class__"
                    and "sys.modules" in ast.unparse(t.value)
                ):
                    out.append(f"{path.relative_to(root)}:{node.lineno}")
    return out


def _package_collisions(packages: list[Path], root: Path = ROOT) -> list[str]:
    """Names a package's ``__init__`` binds to something other than its submodule of that name,
    and module-level ``__getattr__`` in a package."""
    out = []
    for init in packages:
        pkg = init.parent
        dotted = ".".join(pkg.relative_to(root).parts)
        subs = {p.stem for p in pkg.glob("*.py") if p.stem != "__init__"}
        subs |= {p.name for p in pkg.iterdir() if (p / "__init__.py").is_file()}
        for node in ast.parse(init.read_text(), filename=str(init)).body:
            for name, what in _bindings(node, dotted):
                if name == "__getattr__":
                    out.append(f"{dotted}: a lazy module __getattr__")
                elif name in subs and what != f"{dotted}.{name}":
                    out.append(f"{dotted}.{name}: a submodule and {what}")
    return out


def _bindings(node: ast.stmt, package: str) -> list[tuple[str, str]]:
    """``(name, what it is bound to)`` of a top-level statement of a package's ``__init__``: a
    dotted module name for imports of modules as written, else a description."""
    if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
        return [(node.name, "a function")]
    if isinstance(node, ast.ClassDef):
        return [(node.name, "a class")]
    if isinstance(node, ast.Import):
        return [(a.asname, a.name) for a in node.names if a.asname]
    if isinstance(node, ast.ImportFrom):
        base = node.module or ""
        if node.level:
            parent = package.split(".")[: len(package.split(".")) - node.level + 1]
            base = ".".join([*parent, *([node.module] if node.module else [])])
        return [(a.asname or a.name, f"{base}.{a.name}") for a in node.names]
    if isinstance(node, ast.Assign | ast.AnnAssign | ast.AugAssign):
        targets = node.targets if isinstance(node, ast.Assign) else [node.target]
        return [(t.id, "a value") for t in targets if isinstance(t, ast.Name)]
    return []


def test_no_function_in_planner_or_api_is_over_80_lines() -> None:
    files = _sources("planner", "api")
    assert len(files) > 80
    assert _long_functions(files) == []


def test_no_module_replaces_its_own_class() -> None:
    files = _sources(*PACKAGES)
    assert _class_swaps(files) == []


def test_no_package_name_is_both_a_submodule_and_another_thing() -> None:
    inits = [p for p in _sources(*PACKAGES) if p.name == "__init__.py"]
    assert len(inits) >= 9
    assert _package_collisions(inits) == []


def test_the_check_sees_a_long_function(tmp_path: Path) -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    long_one = tmp_path / "long.py"
    long_one.write_text(f"def too_long():\n{body}\n")
    kernel = tmp_path / "kernel.py"
    kernel.write_text(
        f"@njit(cache=True)\ndef k1():\n{body}\n\n@numba.njit\ndef k2():\n{body}\n\n"
        f"@other\ndef not_a_kernel():\n{body}\n"
    )
    short = tmp_path / "short.py"
    short.write_text("def fine():\n    return 1\n")
    found = [s.split("::")[1] for s in _long_functions([long_one, kernel, short], tmp_path)]
    assert found == ["too_long (81 lines)", "not_a_kernel (81 lines)"]


def test_the_check_sees_a_class_swap(tmp_path: Path) -> None:
    swap = tmp_path / "swap.py"
    swap.write_text(
        "import sys\nclass _M(type(sys)):\n    pass\n\nsys.modules[__name__].__class__ = _M\n"
        "setattr(sys.modules[__name__], '__class__', _M)\n"
    )
    fine = tmp_path / "fine.py"
    fine.write_text("class A:\n    pass\n\nA().__class__\n")
    assert _class_swaps([swap, fine], tmp_path) == ["swap.py:5", "swap.py:6"]


def test_the_check_sees_a_name_that_is_a_submodule_and_a_function(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    for name in ("plan.py", "other.py", "kept.py", "sub/__init__.py"):
        (pkg / name).write_text("")
    (pkg / "__init__.py").write_text(
        "from pkg.other import other\n"  # the function ``other`` of pkg.other shadows the module
        "from pkg import kept\n"  # the module itself: fine
        "from . import sub\n"  # the sub-package itself: fine
        "def plan():\n    pass\n\n"
        "def __getattr__(name):\n    pass\n"
    )
    assert _package_collisions([pkg / "__init__.py"], tmp_path) == [
        "pkg.other: a submodule and pkg.other.other",
        "pkg.plan: a submodule and a function",
        "pkg: a lazy module __getattr__",
    ]
