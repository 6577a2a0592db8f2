r"""YAML read as PyYAML's ``safe_load`` does, except that a key given twice in one mapping is an
error (PyYAML keeps the last silently, so a config's second ``feedback:`` block would replace its
first without a word).

Example:
    >>> load_yaml("a: 1\nb: 2")
    {'a': 1, 'b': 2}
    >>> try:
    ...     load_yaml("a: 1\na: 2")
    ... except yaml.MarkedYAMLError as exc:
    ...     print(exc.problem)
    key 'a' is given twice (first on line 1)
"""

from __future__ import annotations

from typing import Any

import yaml


class _StrictLoader(yaml.SafeLoader):
    pass


def _mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
    first: dict[Any, int] = {}
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":  # "<<: *base" merges; its keys may repeat
            continue
        key = loader.construct_object(key_node, deep=deep)
        try:
            if key in first:
                raise yaml.constructor.ConstructorError(
                    "while reading a mapping",
                    None,
                    f"key {key!r} is given twice (first on line {first[key] + 1})",
                    key_node.start_mark,
                )
            first[key] = key_node.start_mark.line
        except TypeError:  # an unhashable key: PyYAML's own error follows
            continue
    return loader.construct_mapping(node, deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


def load_yaml(text: str) -> Any:
    """``text`` parsed as :func:`yaml.safe_load` would, a repeated key refused (a ``MarkedYAMLError``)."""
    return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 (a SafeLoader subclass)


def yaml_error(exc: yaml.YAMLError) -> str:
    """A YAML error in one line, with its line and column where PyYAML marks them."""
    mark = getattr(exc, "problem_mark", None)
    if isinstance(exc, yaml.MarkedYAMLError) and mark is not None:
        return f"YAML syntax error at line {mark.line + 1}, column {mark.column + 1}: {exc.problem}"
    return f"not valid YAML: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
