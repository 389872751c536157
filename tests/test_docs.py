"""The documentation's pointers stay true: every function the equation table names can
be imported, every file the layout lists exists and every module is listed, every test
the failure table cites is defined, every file a document links to is there, and every
`fleet` command the README shows parses, and the layout's subpackages are the tree's. A
rename that forgets the docs fails here; so does a README past 10 KB, docs past 80 KB,
or a document that narrates how the project was built."""
from __future__ import annotations

import ast
import importlib
import re
import shlex
from pathlib import Path
from types import ModuleType

import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / 'README.md').read_text()
DOCS = REPO / 'docs'
ARCHITECTURE = (DOCS / 'architecture.md').read_text()
FAILURES = (DOCS / 'failure-behaviour.md').read_text()
PACKAGES = ('fleet_common', 'fsmc_dynamics', 'fsmc_controller', 'formation_planner', 'fleet_display', 'fleet_bringup')
README_LIMIT = 10_000  # bytes: a five-minute read
DOCS_LIMIT = 80_000  # bytes, every document of docs/ together
DOCUMENTS = [REPO / 'README.md', *sorted(DOCS.glob('*.md'))]


def section(title: str, text: str = README) -> str:
    """The text under the heading `## title`, up to the next such heading."""
    start = text.index(f'\n## {title}\n')
    end = text.find('\n## ', start + 1)
    return text[start:end if end >= 0 else None]


def table_rows(text: str) -> list[list[str]]:
    """The cells of a markdown table's body rows (header and rule skipped)."""
    rows = [line for line in text.splitlines() if line.startswith('|')]
    return [[cell.strip() for cell in row.strip('|').split('|')] for row in rows[2:]]


def import_longest_module(dotted: str) -> tuple[ModuleType, list[str]] | None:
    """The deepest module of the project's packages on `dotted` (a full path, or one
    relative to a package: `law.sliding_surface`), and the names left over after it."""
    parts = dotted.split('.')
    for prefix in ('',) + tuple(package + '.' for package in PACKAGES):
        for cut in range(len(parts), 0, -1):
            module_name = prefix + '.'.join(parts[:cut])
            if module_name.split('.')[0] not in PACKAGES:
                continue
            try:
                return importlib.import_module(module_name), parts[cut:]
            except ImportError:
                continue
    return None


def resolve(name: str, context: ModuleType | None) -> tuple[object, ModuleType | None]:
    """The object a backticked name of the equation table means: a dotted path from a
    package, or a name (or Class.attribute) in the module the cell named last, or an
    attribute of a class in that module. Raises AttributeError if there is none."""
    found = import_longest_module(name) if '.' in name else None
    if found is not None:
        obj, module = found[0], found[0]
        for attribute in found[1]:
            obj = getattr(obj, attribute)
        return obj, module
    if context is None:
        raise AttributeError(f'{name!r}: no module named before it')
    obj = context
    try:
        for attribute in name.split('.'):
            obj = getattr(obj, attribute)
        return obj, context
    except AttributeError:
        pass
    for member in vars(context).values():
        if isinstance(member, type) and hasattr(member, name):
            return getattr(member, name), context
    raise AttributeError(f'{name!r} is not in {context.__name__} nor in any of its classes')


EQUATION_ROWS = table_rows(section('Equations and where they live', ARCHITECTURE))


@pytest.mark.parametrize('row', EQUATION_ROWS, ids=[row[0] for row in EQUATION_ROWS])
def test_every_function_of_the_equation_table_exists(row):
    names = re.findall(r'`([A-Za-z_][\w.]*)`', row[2])
    assert names, f'row {row[0]!r} names no function'
    context = None
    for name in names:
        obj, context = resolve(name, context)
        assert callable(obj) or isinstance(obj, ModuleType), f'{name} is not callable'


def test_resolve_refuses_a_name_that_is_not_there():
    # the check above must be able to fail
    with pytest.raises(AttributeError):
        resolve('law.no_such_equation', None)
    module = importlib.import_module('fsmc_controller.law')
    with pytest.raises(AttributeError):
        resolve('no_such_equation', module)
    assert resolve('sliding_surface', module)[0] is module.sliding_surface


def layout_files() -> list[tuple[str, str]]:
    """Every file the layout block lists, with the folder whose line lists it."""
    block = section('Packages and modules', ARCHITECTURE).split('```')[1]
    files, folder = [], ''
    for line in block.splitlines():
        first = line.split(' ', 1)[0]
        if first.endswith('/'):
            folder = first
        files += [(folder, token) for token in re.findall(r'[\w/*.-]+\.(?:py|xml|yaml|md)\b', line)]
    return files


def package_folder(folder: str) -> Path:
    """Where a layout folder's files live: src/pkg/ and src/pkg/sub/ are in the Python
    package (src/pkg/pkg/, src/pkg/pkg/sub/); other folders (docs/, tools/) are themselves."""
    parts = Path(folder).parts
    if parts[0] == 'src' and len(parts) >= 2 and (REPO / 'src' / parts[1] / parts[1]).is_dir():
        return REPO / 'src' / parts[1] / parts[1] / Path(*parts[2:])
    return REPO / folder


def listed_file_exists(folder: str, name: str) -> bool:
    """A listed name is in its folder's package, in the folder itself, or (docs/...)
    relative to the repository."""
    return any(list(base.glob(name)) for base in (package_folder(folder), REPO / folder, REPO))


def layout_folders() -> list[str]:
    block = section('Packages and modules', ARCHITECTURE).split('```')[1]
    return [line.split(' ', 1)[0] for line in block.splitlines() if line.split(' ', 1)[0].endswith('/')]


def test_the_layout_lists_every_subpackage_and_no_other():
    listed = {folder.rstrip('/') for folder in layout_folders() if len(Path(folder).parts) == 3}
    tree = {f'src/{path.parents[2].name}/{path.parent.name}' for path in REPO.glob('src/*/*/*/__init__.py')}
    assert tree, 'no subpackage found'
    assert listed == tree, f'subpackages listed in docs/architecture.md: {sorted(listed)}; in the tree: {sorted(tree)}'


def test_every_file_of_the_layout_exists():
    files = layout_files()
    assert len(files) > 30
    missing = [folder + name for folder, name in files if not listed_file_exists(folder, name)]
    assert not missing, f'listed in the layout of docs/architecture.md, not in the repository: {missing}'
    assert not listed_file_exists('src/fsmc_dynamics/', 'no_such_module.py')


def test_every_module_is_in_the_layout():
    listed = {name for _, name in layout_files()}
    modules = [path for path in sorted(REPO.glob('src/*/*/*.py')) + sorted(REPO.glob('src/*/*/*/*.py'))
               if path.name not in ('__init__.py', '__main__.py') and REPO / 'src' / path.relative_to(REPO).parts[1]
               / path.relative_to(REPO).parts[1] in path.parents]
    assert len(modules) > 30
    unlisted = [str(path.relative_to(REPO)) for path in modules if path.name not in listed]
    assert not unlisted, f'modules the layout of docs/architecture.md does not list: {unlisted}'


def defined_tests(path: Path) -> set[str]:
    return {node.name for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.FunctionDef) and node.name.startswith('test_')}


def test_every_test_the_failure_table_cites_is_defined():
    cited = []
    for row in table_rows(FAILURES):
        cited += re.findall(r'`(test_\w+\.py)(?:::(test_\w+))?', row[-1])
    assert len(cited) > 20
    missing = []
    for file, function in cited:
        path = REPO / 'tests' / file
        if not path.exists() or (function and function not in defined_tests(path)):
            missing.append(f'{file}::{function}' if function else file)
    assert not missing, f'cited in docs/failure-behaviour.md, not defined: {missing}'


@pytest.mark.parametrize('document', DOCUMENTS, ids=[d.name for d in DOCUMENTS])
def test_every_linked_file_exists(document):
    links = re.findall(r'\]\(([^)#]+)(?:#[^)]*)?\)', document.read_text())
    missing = [link for link in links if not link.startswith('http') and not (document.parent / link).exists()]
    assert not missing, f'linked from {document.name}, not in the repository: {missing}'


def test_the_readme_links_every_document_and_stays_a_five_minute_read():
    assert len(README.encode()) <= README_LIMIT, f'README.md is {len(README.encode())} bytes, over {README_LIMIT}'
    links = set(re.findall(r'\]\(([^)#]+)', README))
    assert {f'docs/{d.name}' for d in DOCS.glob('*.md')} <= links


def test_the_docs_hold_the_present_within_their_size():
    sizes = {d.name: len(d.read_bytes()) for d in DOCS.glob('*.md')}
    assert sum(sizes.values()) <= DOCS_LIMIT, f'docs/ is {sum(sizes.values())} bytes, over {DOCS_LIMIT}: {sizes}'
    # the present only: no table of earlier runs, no earlier benches
    past = [name for name in sizes if re.search(r'(?im)^#+ .*\b(earlier|history|changes tried|past runs)\b',
                                                (DOCS / name).read_text())]
    assert not past, f'documents with a section of the past: {past}'


# How a project narrates its own making: rounds of work, issue numbers, incidents. The
# docs and the code say what is, in the present tense; `git log` holds the history.
NARRATION = re.compile(r'\bsessions? \d|\bthis session\b|\(#\d+\)|\bissue #?\d|\bthe issue\b|\bused to\b|'
                       r'\bwas seen\b|\bwere seen\b|\bseen once\b|\bfresh-clone run\b|\bround \d', re.IGNORECASE)


def product_files() -> list[Path]:
    files = DOCUMENTS + sorted(REPO.glob('src/*/*/*.py')) + sorted(REPO.glob('src/*/*/*/*.yaml'))
    return files + [REPO / 'Makefile', REPO / 'ruff.toml', *sorted((REPO / 'tests').glob('*.py'))]


def test_no_file_of_the_product_narrates_its_development():
    found = []
    for path in product_files():
        if path.name == 'test_docs.py':
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if NARRATION.search(line):
                found.append(f'{path.relative_to(REPO)}:{number}: {line.strip()}')
    assert not found, 'narration (say what is, in the present tense):\n' + '\n'.join(found)
    # the check can fail
    assert NARRATION.search('measured in session 12') and NARRATION.search('see (#7)')
    assert not NARRATION.search('nodes run in sessions of their own')


def fleet_commands() -> list[list[str]]:
    """The `fleet` command lines of the README's command block and of docs/cli.md's,
    comments and `...` cut."""
    blocks = [section('The `fleet` command').split('```')[1], (REPO / 'docs' / 'cli.md').read_text().split('```')[1]]
    commands = []
    for line in '\n'.join(blocks).splitlines():
        for command in line.split('#', 1)[0].split(';'):
            words = [word for word in shlex.split(command) if word != '...']
            if words[:1] == ['fleet']:
                commands.append(words[1:])
    return commands


def test_every_fleet_command_of_the_docs_parses_and_names_a_shipped_scenario():
    from fleet_bringup.cli.main import build_parser
    from fleet_bringup.scenario import shipped_scenarios

    commands = fleet_commands()
    assert len(commands) > 25
    parser = build_parser()
    shipped = set(shipped_scenarios())
    for words in commands:
        try:
            args = parser.parse_args(words)
        except SystemExit as error:
            raise AssertionError(f'docs: `fleet {shlex.join(words)}` does not parse') from error
        scenario = getattr(args, 'scenario', None)
        if scenario is not None and scenario.islower():  # SCENARIO is a placeholder
            assert scenario in shipped, f'docs: `fleet {shlex.join(words)}`: no such scenario'
    with pytest.raises(SystemExit):
        parser.parse_args(['run', 'paper_formation', '--no-such-option'])
