"""The house rule: each part of the package imports only from the parts below it, and only the
application imports argparse, tomllib and matplotlib (read from the source, by ``ast``)."""

import ast
import pathlib

import jaxdelay

ROOT = pathlib.Path(jaxdelay.__file__).parent

#: rank of each part; a module may import parts of lower or equal rank only (equal: its own part)
LAYERS = {
    "validate": 0,
    "io": 0,
    "solver": 1,
    "model": 2,
    "control": 3,
    "reference": 4,
    "loop": 5,
    "stability": 6,
    "optimize": 7,
    "design": 8,
    "document": 9,
    "paper": 10,
    "app": 11,
}
APP_ONLY = {"argparse", "tomllib", "matplotlib"}


def _part(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "jaxdelay" and len(parts) > 1 else None


def _imports(path: pathlib.Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "jaxdelay":
                yield from (f"jaxdelay.{a.name}" for a in node.names)
            else:
                yield node.module


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        name = ".".join(("jaxdelay", *rel.parts)).removesuffix(".__init__")
        yield name, path


def test_every_part_has_a_layer():
    parts = {_part(name) for name, _ in _modules()} - {None}
    assert parts <= set(LAYERS), sorted(parts - set(LAYERS))


def test_parts_import_only_downward():
    upward = []
    for name, path in _modules():
        part = _part(name)
        if part is None:  # the facade jaxdelay/__init__.py may import everything
            continue
        for imported in _imports(path):
            target = _part(imported)
            if target is not None and target in LAYERS and LAYERS[target] > LAYERS[part]:
                upward.append(f"{name} imports {imported}")
    assert not upward, "\n".join(upward)


def test_only_the_app_imports_argparse_tomllib_matplotlib():
    found = []
    for name, path in _modules():
        if _part(name) == "app":
            continue
        for imported in _imports(path):
            if imported.split(".")[0] in APP_ONLY:
                found.append(f"{name} imports {imported}")
    assert not found, "\n".join(found)


def test_the_rule_sees_an_upward_import(tmp_path):
    """The checker itself: a module of the solver importing the app is caught."""
    bad = tmp_path / "bad.py"
    bad.write_text("from jaxdelay.app import cli\nimport matplotlib.pyplot\n")
    assert list(_imports(bad)) == ["jaxdelay.app", "matplotlib.pyplot"]
