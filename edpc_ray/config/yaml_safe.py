"""The project's only YAML reader: safe, strict and small (a config holds plain values only).

``safe_load`` reads 1e-3 as a float, refuses tags (``!!python/object``), duplicate keys (with the line of the first
one) and aliases that contain themselves or expand past ``MAX_NODES``; every error is a ConfigError naming the
source (a file or a ``--set`` item) and, for files, the line and column.
"""

from __future__ import annotations

import re
from typing import Any

import yaml

from edpc_ray.config.errors import ConfigError


class _Loader(yaml.SafeLoader):
    """SafeLoader that reads 1e-3 and 3e4 as floats (YAML 1.1 wants a dot and a signed exponent).

    It refuses explicit tags (``!!python/object``, ``!!binary``, ``!custom``): a config holds plain values only.
    """

    def compose_node(self, parent: yaml.Node | None, index: object) -> yaml.Node | None:
        event = self.peek_event()
        tag = getattr(event, "tag", None)  # None unless the text names a tag (aliases have none)
        if tag is not None:
            shown = tag.replace("tag:yaml.org,2002:", "!!", 1)
            raise yaml.composer.ComposerError(
                problem=f"YAML tag {shown} is not allowed: a config holds plain values", problem_mark=event.start_mark
            )
        return super().compose_node(parent, index)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:\d[\d_]*)?(?:\.\d*)?[eE][-+]?\d+$|^[-+]?\d[\d_]*\.\d*$|^[-+]?\.\d+$|^[-+]?\.(?:inf|Inf)$"),
    list("-+0123456789."),
)
_MERGE_TAG = "tag:yaml.org,2002:merge"


def _check_unique_keys(node: yaml.Node, path: str = "", seen: set[int] | None = None, lines: bool = True) -> None:
    """Refuse a mapping that names a key twice (YAML would let the later one win silently)."""
    seen = set() if seen is None else seen
    if id(node) in seen:  # an alias: already checked
        return
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        first: dict[tuple[str, str], int] = {}
        for key, value in node.value:
            name = key.value if isinstance(key, yaml.ScalarNode) else f"<{key.id}>"
            dotted = f"{path}.{name}" if path else name
            if isinstance(key, yaml.ScalarNode) and key.tag != _MERGE_TAG:
                if (key.tag, name) in first:
                    before = f" (first at line {first[key.tag, name] + 1})" if lines else ""
                    raise yaml.composer.ComposerError(
                        problem=f"duplicate key {dotted}{before}", problem_mark=key.start_mark
                    )
                first[key.tag, name] = key.start_mark.line
            _check_unique_keys(value, dotted, seen, lines)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_unique_keys(item, f"{path}[{i}]", seen, lines)


MAX_NODES = 100_000  # a config is small; more after expanding aliases is a mistake (or a "billion laughs")


def _check_aliases(node: yaml.Node, sizes: dict[int, int], open_: set[int]) -> int:
    """Nodes in ``node`` with aliases expanded; refuses an alias inside itself and expansions past MAX_NODES."""
    if id(node) in sizes:
        return sizes[id(node)]
    if id(node) in open_:
        raise yaml.composer.ComposerError(problem="an alias refers to a node that contains it",
                                          problem_mark=node.start_mark)  # fmt: skip
    open_.add(id(node))
    children: list[yaml.Node] = []
    if isinstance(node, yaml.MappingNode):
        children = [n for pair in node.value for n in pair]
    elif isinstance(node, yaml.SequenceNode):
        children = list(node.value)
    size = 1 + sum(_check_aliases(child, sizes, open_) for child in children)
    if size > MAX_NODES:
        raise yaml.composer.ComposerError(
            problem=f"more than {MAX_NODES:,} values once aliases are expanded", problem_mark=node.start_mark
        )
    open_.discard(id(node))
    sizes[id(node)] = size
    return size


def _yaml_message(err: yaml.YAMLError, source: str, lines: bool) -> str:
    """``source, line L, column C: what`` from a PyYAML error (its own text names an anonymous string)."""
    if not isinstance(err, yaml.MarkedYAMLError) or err.problem_mark is None:
        return f"{source}: {err}"
    mark = err.problem_mark
    what = err.problem or "invalid YAML"
    if err.context:
        started = err.context_mark
        where = f" (from line {started.line + 1}, column {started.column + 1})" if lines and started else ""
        what = f"{err.context}{where}: {what}"
    at = f", line {mark.line + 1}, column {mark.column + 1}" if lines else ""
    return f"{source}{at}: {what}"


def safe_load(text: str, source: str = "<string>", lines: bool = True) -> Any:
    """``yaml.safe_load`` with the float resolver above, no tags and no duplicate keys.

    Raises ConfigError naming ``source`` (a file, or a ``--set`` item) and, with ``lines``, the line and column.
    """
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_aliases(node, {}, set())
        _check_unique_keys(node, lines=lines)
        return loader.construct_document(node)
    except yaml.YAMLError as err:
        raise ConfigError(_yaml_message(err, source, lines)) from None
    finally:
        loader.dispose()
