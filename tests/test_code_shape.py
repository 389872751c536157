"""The code stays readable in pieces: no module over 400 lines, no function over 60, and
each subpackage of fleet_bringup says in its docstring what it owns."""
import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MODULE_LINES = 400
FUNCTION_LINES = 60
SOURCES = sorted(REPO.glob('src/**/*.py')) + sorted(REPO.glob('tests/*.py')) + sorted(REPO.glob('tools/*.py'))


def long_functions(tree: ast.AST, limit: int) -> list[tuple[str, int]]:
    return [(node.name, node.end_lineno - node.lineno + 1) for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno + 1 > limit]


def test_no_module_is_over_its_length_and_no_function_over_its():
    assert len(SOURCES) > 100
    long_modules = {str(path.relative_to(REPO)): n for path in SOURCES
                    if (n := len(path.read_text().splitlines())) > MODULE_LINES}
    assert not long_modules, f'modules over {MODULE_LINES} lines: {long_modules}'
    functions = {str(path.relative_to(REPO)): found for path in SOURCES
                 if (found := long_functions(ast.parse(path.read_text()), FUNCTION_LINES))}
    assert not functions, f'functions over {FUNCTION_LINES} lines: {functions}'


def test_the_length_check_can_fail():
    body = '\n'.join(f'    x = {i}' for i in range(FUNCTION_LINES))
    assert long_functions(ast.parse(f'def f():\n{body}\n'), FUNCTION_LINES) == [('f', FUNCTION_LINES + 1)]
    assert not long_functions(ast.parse('def f():\n    pass\n'), FUNCTION_LINES)


@pytest.mark.parametrize('package', sorted(p.parent.name for p in REPO.glob('src/fleet_bringup/fleet_bringup/*/__init__.py')))
def test_every_subpackage_says_what_it_owns(package):
    docstring = ast.get_docstring(ast.parse((REPO / 'src/fleet_bringup/fleet_bringup' / package / '__init__.py').read_text()))
    assert docstring and len(docstring.split()) >= 8, f'fleet_bringup.{package}: no docstring saying what it owns'
