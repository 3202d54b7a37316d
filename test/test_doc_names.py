"""Every dotted name of this package in a docstring or a documentation page resolves.

A name in backquotes such as `runtime.streaming.StreamingCascade.from_model`, `temporal.TemporalFilter` or
`Cascade.run` is taken as one of this package's when its first part is the package, one of its folders or
modules (by file name: `gate.TemporalGate` is `reliability/gate.py`'s) or one of its classes or functions;
it must then name an attribute (a module, class, function, method, constant or instance attribute), or a
key path of the JSON the package writes (`training.trained_at` of `model.json`: a key of the golden outputs
in `test/golden/`, or every part a string key of the package's code). Any other first part must be such a
key path or one of `NOT_OURS` (other libraries, an example's variables): a module renamed or gone
(`integration.Cascade`) is reported either way.
"""
from __future__ import annotations

import ast
import importlib
import inspect
import json
import re
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'place_recognition'
PAGES = [ROOT / 'README.md', ROOT / 'CONTRIBUTING.md'] + sorted((ROOT / 'docs').glob('*.md'))
NAME = re.compile(r'`([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)+)(?:\([^`]*\))?`')
FILES = re.compile(r'\.(py|json|png|md|lst|csv|txt|yaml|yml|cfg|toml|xml|npz|sh)$')

# first parts that are not this package's: other libraries, and names the pages use for an object or a
# document of another kind (an example's variable, a field of the streaming cascade's update)
NOT_OURS = {
    'np', 'cv2', 'json', 'os', 'sys', 'scipy', 'sklearn', 'rclpy', 'self',
    'SVC',              # scikit-learn's (`SVC.fit`)
    'classification',   # a Classification (`classification.filtered`)
    'engine',           # the place node's stream (`engine.stats`)
    'spec',             # a ParameterSpec (`spec.check`)
    'kmeans',           # the bag-of-words peer's k-means (`kmeans.predict`)
    'options',          # an options object (`options.tau`)
    'quality',          # Classification.quality's keys (`quality.reasons`)
}


def module_names() -> dict[str, list[str]]:
    """Every module and folder of the package by its last name (`gate` -> ['place_recognition.reliability.gate'])."""
    out: dict[str, list[str]] = {}
    for path in PACKAGE.rglob('*.py'):
        parts = path.relative_to(ROOT).with_suffix('').parts
        if parts[-1] == '__init__':
            parts = parts[:-1]
        out.setdefault(parts[-1], []).append('.'.join(parts))
    return out


@lru_cache(maxsize=None)
def top_level_names() -> dict[str, list[str]]:
    """Classes and functions defined at the top of a module -> the modules that define them."""
    out: dict[str, list[str]] = {}
    for path in PACKAGE.rglob('*.py'):
        module = '.'.join(path.relative_to(ROOT).with_suffix('').parts)
        for node in ast.parse(path.read_text(encoding='utf-8')).body:
            if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
                out.setdefault(node.name, []).append(module)
    return out


@lru_cache(maxsize=None)
def golden_keys() -> set[str]:
    """Every key path of the golden outputs (model.json, classify and experiment --json)."""
    keys: set[str] = set()

    def walk(doc, prefix: str) -> None:
        if isinstance(doc, dict):
            for k, v in doc.items():
                path = f'{prefix}.{k}' if prefix else str(k)
                keys.add(path)
                walk(v, path)
        elif isinstance(doc, list):
            for v in doc:
                walk(v, prefix)
    for path in (ROOT / 'test' / 'golden').glob('*.json'):
        text = path.read_text(encoding='utf-8')
        try:
            docs = [json.loads(text)]
        except json.JSONDecodeError:          # one document per line
            docs = [json.loads(line) for line in text.splitlines() if line.strip()]
        for doc in docs:
            walk(doc, '')
    for doc_path in list(keys):              # a block's keys are named from the block too ('meta.test_skipped')
        parts = doc_path.split('.')
        for i in range(1, len(parts)):
            keys.add('.'.join(parts[i:]))
    return keys


@lru_cache(maxsize=None)
def string_keys() -> set[str]:
    """Every identifier-like string constant of the package's code: the keys of the JSON it writes."""
    out: set[str] = set()
    for path in PACKAGE.rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value.isidentifier():
                out.add(node.value)
    return out


def key_path(name: str) -> bool:
    """`name` is a key path of what the package writes: a golden output's, or every part a key in its code."""
    return name in golden_keys() or all(part in string_keys() for part in name.split('.'))


def resolves_in(module: str, attrs: list[str]) -> bool:
    """`module` imports and holds attrs[0].attrs[1]... (a submodule counts as an attribute)."""
    try:
        obj = importlib.import_module(module)
    except ImportError:
        return False
    for i, attr in enumerate(attrs):
        if hasattr(obj, attr):
            obj = getattr(obj, attr)
            continue
        try:
            obj = importlib.import_module(f'{module}.{".".join(attrs[:i + 1])}')
        except ImportError:
            return dataclass_field(obj, attr)
    return True


def dataclass_field(obj, attr: str) -> bool:
    """An attribute of a class's instances only: a dataclass field without a default, an annotated one, or
    one its methods set (`self.layout = ...`)."""
    if attr in getattr(obj, '__dataclass_fields__', {}) or attr in getattr(obj, '__annotations__', {}):
        return True
    try:
        source = inspect.getsource(obj) if inspect.isclass(obj) else ''
    except (OSError, TypeError):
        return False
    return re.search(rf'\bself\.{attr}\s*[:=]', source) is not None


def problem(name: str) -> str | None:
    """Why `name` does not resolve (None when it does, or is not this package's)."""
    if FILES.search(name):
        return None
    first, *rest = name.split('.')
    modules = module_names()
    if first == 'place_recognition':
        candidates = [(first, rest)]
    elif first in modules:
        candidates = [(m, rest) for m in modules[first]]
    elif first in top_level_names():
        candidates = [(m, [first, *rest]) for m in top_level_names()[first]]
    elif first in NOT_OURS:
        return None
    elif key_path(name):
        return None
    else:
        return f'{first!r} is no module, folder, class or function of the package'
    if any(resolves_in(m, attrs) for m, attrs in candidates) or key_path(name):
        return None
    return f'no such attribute in {", ".join(m for m, _ in candidates)} (nor a key the package writes)'


def docstrings():
    """(where, docstring) of every module, class and function of the package."""
    for path in sorted(PACKAGE.rglob('*.py')):
        tree = ast.parse(path.read_text(encoding='utf-8'))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                text = ast.get_docstring(node, clean=False)
                if text:
                    yield f'{path.relative_to(ROOT)}:{getattr(node, "lineno", 1)}', text


def names_in(text: str) -> list[str]:
    return [m.group(1) for m in NAME.finditer(text)]


def test_the_check_finds_stale_names_and_accepts_good_ones():
    assert problem('integration.Classification') and problem('runtime.gated.GatedCascade')
    assert problem('runtime.cascade.Cascade.no_such_step') and problem('gate.NoSuchGate')
    for good in ('runtime.streaming.StreamingCascade.from_model', 'gate.TemporalGate.flag', 'Cascade.run',
                 'place_recognition.runtime', 'training.trained_at', 'model.json', 'np.float32',
                 'CueOutput.similarity'):
        assert problem(good) is None, good


def test_every_dotted_name_of_a_docstring_resolves():
    bad = {f'{where}: {n}': p for where, text in docstrings() for n in names_in(text) if (p := problem(n))}
    assert not bad, '\n'.join(f'{k}: {v}' for k, v in bad.items())


@pytest.mark.parametrize('page', PAGES, ids=lambda p: p.name)
def test_every_dotted_name_of_a_page_resolves(page):
    bad = {n: p for n in names_in(page.read_text(encoding='utf-8')) if (p := problem(n))}
    assert not bad, f'{page.relative_to(ROOT)}: ' + '; '.join(f'{k}: {v}' for k, v in bad.items())
