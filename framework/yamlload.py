"""YAML of configs and sweep specs, read with limits: a file size, a size of the document with its
aliases expanded (an "alias bomb" of nested anchors is small on disk and in memory while shared,
and hangs whatever walks it), no recursive aliases, no duplicate keys, UTF-8 text only.

Every violation is one :class:`ConfigError` naming the file and, where there is one, the line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from pfslam.errors import ConfigError
from pfslam.guards import check_regular, human

#: the largest config or sweep spec read (the shipped configs are ~2 KB)
MAX_BYTES = 1 << 20
#: the most nodes a document may have with every alias expanded
MAX_EXPANDED_NODES = 100_000


class _Loader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys (``source`` names the file in the message)."""

    source = "<yaml>"

    def construct_mapping(self, node, deep=False):
        if isinstance(node, MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue  # `<<: *base` merges; its keys may be overridden
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:
                    continue  # an unhashable key: SafeConstructor reports it
                line = key_node.start_mark.line + 1
                if first is not None:
                    raise ConfigError(f"{self.source}:{line}: duplicate key {key!r} (first at "
                                      f"line {first})")
                seen[key] = line
        return super().construct_mapping(node, deep=deep)


def _expanded_size(root: Node, source: str) -> None:
    """Refuse a node graph that is recursive or too large with its aliases expanded."""
    memo: dict[int, int] = {}
    active: set[int] = set()
    stack: list[tuple[Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            active.discard(key)
            children = ([n for kv in node.value for n in kv] if isinstance(node, MappingNode)
                        else node.value)
            total = 1 + sum(memo[id(c)] for c in children)
            memo[key] = total
            if total > MAX_EXPANDED_NODES:
                raise ConfigError(f"{source}:{node.start_mark.line + 1}: the document expands to more "
                                  f"than {MAX_EXPANDED_NODES:,} values through its aliases (*name); "
                                  "refused")
            continue
        if key in memo:
            continue
        if isinstance(node, ScalarNode):
            memo[key] = 1
            continue
        if key in active:
            raise ConfigError(f"{source}:{node.start_mark.line + 1}: a recursive alias (a node that "
                              "contains itself); refused")
        active.add(key)
        stack.append((node, True))
        children = ([n for kv in node.value for n in kv] if isinstance(node, MappingNode)
                    else node.value if isinstance(node, SequenceNode) else [])
        for c in children:
            if id(c) in active:
                raise ConfigError(f"{source}:{c.start_mark.line + 1}: a recursive alias (a node "
                                  "that contains itself); refused")
            if id(c) not in memo:
                stack.append((c, False))


def load_text(text: str, source: str) -> Any:
    """One YAML document of ``text`` with the limits; ``source`` names it in errors."""
    loader = _Loader(text)
    loader.source = source
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _expanded_size(node, source)
        return loader.construct_document(node)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"{source}:{mark.line + 1}:{mark.column + 1}" if mark else source
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(f"{where}: invalid YAML: {problem}") from None
    except RecursionError:
        raise ConfigError(f"{source}: invalid YAML: nested too deeply") from None
    finally:
        loader.dispose()


def read_file(path: Path) -> Any:
    """A YAML file: a regular file of at most ``MAX_BYTES``, UTF-8, with the limits above."""
    path = Path(path)
    check_regular(path, "a YAML file", error=ConfigError)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_BYTES + 1)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror or e}") from None
    if len(raw) > MAX_BYTES:
        raise ConfigError(f"{path}: larger than {human(MAX_BYTES)}; not a config")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise ConfigError(f"{path}:{line}: not UTF-8 text (byte 0x{raw[e.start]:02x} at offset "
                          f"{e.start})") from None
    return load_text(text.removeprefix("\ufeff"), str(path))
