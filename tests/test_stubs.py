"""The type stubs of the native module (python/flockz/_core.pyi) name exactly what it exports."""

from __future__ import annotations

import ast
from pathlib import Path

from flockz import _core

STUB = Path(_core.__file__).with_name("_core.pyi")


def stub_names() -> tuple[set[str], dict[str, set[str]]]:
    tree = ast.parse(STUB.read_text())
    functions: set[str] = set()
    classes: dict[str, set[str]] = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            functions.add(node.name)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) \
                and not node.target.id.startswith("_"):
            functions.add(node.target.id)  # a constant: counted with the functions
        elif isinstance(node, ast.ClassDef):
            classes[node.name] = {n.name for n in node.body if isinstance(n, ast.FunctionDef)}
    return functions, classes


def test_every_native_function_constant_and_class_is_in_the_stub_and_nothing_else() -> None:
    functions, classes = stub_names()
    exported = {name for name in dir(_core) if not name.startswith("_")}
    assert functions | set(classes) == exported


def test_every_method_of_the_native_classes_is_in_the_stub() -> None:
    _, classes = stub_names()
    for name, methods in classes.items():
        native = {m for m in vars(getattr(_core, name)) if not m.startswith("_")}
        assert methods - {"__init__", "__new__"} == native, name
