"""Functions stay short: a body over 60 lines (signature and docstring not counted) must say
why in its docstring ("Long because ..."), or be on the list of those still to split, which
may only shrink."""

from __future__ import annotations

import ast

from tests.conftest import ROOT

MAX_BODY_LINES = 60

#: still to split (issue 18), with the body length each may not exceed
TO_SPLIT: dict[str, int] = {}


def _body_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    body = node.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]  # the docstring
    return 0 if not body else node.end_lineno - body[0].lineno + 1


def _long_functions() -> dict[str, tuple[int, str]]:
    found = {}
    for folder in ("cell", "plugins", "bench"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    n = _body_lines(node)
                    if n > MAX_BODY_LINES:
                        key = f"{path.relative_to(ROOT)}:{node.name}"
                        found[key] = (n, ast.get_docstring(node) or "")
    return found


def test_no_function_body_is_over_60_lines_without_a_reason():
    unexplained = {
        key: n
        for key, (n, doc) in _long_functions().items()
        if "Long because" not in doc and n > TO_SPLIT.get(key, MAX_BODY_LINES)
    }
    assert unexplained == {}, "split these, or say in the docstring why they are long"


def test_the_list_of_functions_to_split_only_shrinks():
    found = _long_functions()
    stale = [key for key in TO_SPLIT if key not in found]
    assert stale == [], "split already: remove from TO_SPLIT"
