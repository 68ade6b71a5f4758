"""YAML from elsewhere: configs, vehicle files and the configs embedded in artifacts.

``yaml.safe_load`` builds only plain Python objects, but it still lets a
document of a kilobyte describe a structure of billions of nodes through
aliases ("billion laughs": each alias is a reference, cheap to build, but
``repr``, ``np.asarray`` or ``safe_dump`` of the result walk every
expansion), nest without limit (Python's recursion limit, then a crash), and
build types a config never holds (``!!set``, ``!!binary``, ``!!timestamp``,
``!!omap``, ...).

:func:`load` is :class:`yaml.SafeLoader` with limits checked while the
document is composed, before anything is built:

- aliases may add at most :data:`MAX_ALIAS_NODES` nodes in all, counted as
  they expand (an alias of a node counts every node under it, through nested
  aliases); an alias inside the node it names (a recursive structure) is refused;
- nesting deeper than :data:`MAX_DEPTH` levels is refused (through aliases too);
- a document longer than :data:`MAX_CHARS` characters is refused;
- a config holds only mappings, lists, strings, integers, floats, booleans and
  null: any other tag is refused. Dates and ``=`` stay strings (YAML 1.1 would
  make them ``datetime.date`` and ``!!value``); merge keys ``<<`` are allowed;
- a key given twice in one mapping is refused (YAML would keep the last one silently);
- an exponent without a dot (``15e-3``) is a float, as in YAML 1.2 (YAML 1.1 makes it a string).

Every refusal is a :class:`~lmpc_cli.errors.ConfigError` of one line naming
the source and the line. :func:`brief` renders any value for an error message
in bounded time and size.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import yaml
from yaml.nodes import MappingNode, ScalarNode, SequenceNode

from .errors import ConfigError

#: nodes aliases may add to a document, in all (a config needs a few hundred at most)
MAX_ALIAS_NODES = 10_000
#: levels of nesting (a config needs 4)
MAX_DEPTH = 50
#: characters of a document (a resolved config is a few kilobytes)
MAX_CHARS = 8_000_000

_Y = "tag:yaml.org,2002:"
#: the tags a config may hold: mapping, list, string, integer, float, boolean, null (and merge keys)
ALLOWED_TAGS = {_Y + t: t for t in ("map", "seq", "str", "int", "float", "bool", "null", "merge")}
_AS_STRINGS = {_Y + "timestamp", _Y + "value"}  # implicit YAML 1.1 types read as plain strings here


class _Loader(yaml.SafeLoader):
    """SafeLoader counting nodes, depth and alias expansions as the document is composed."""

    yaml_implicit_resolvers = {
        first: [(tag, rx) for tag, rx in resolvers if tag not in _AS_STRINGS]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }


    def __init__(self, text: str, source: str, max_alias_nodes: int, max_depth: int):
        super().__init__(text)
        self._source, self._max_alias, self._max_depth = source, max_alias_nodes, max_depth
        self._depth = 0
        self._alias_nodes = 0
        self._shape: dict[yaml.Node, tuple[int, int]] = {}  # node -> (nodes under it expanded, height)

    def refuse(self, mark: Any, problem: str) -> ConfigError:
        line = f" at line {mark.line + 1}" if mark is not None else ""
        return ConfigError(f"{self._source}: YAML{line}: {problem}")

    def compose_node(self, parent: Any, index: Any) -> yaml.Node:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            node = self.anchors.get(event.anchor)
            if node is not None:
                if node not in self._shape:
                    raise self.refuse(event.start_mark, f"alias *{event.anchor} is used inside the node it "
                                                        "names (a recursive structure)")
                size, height = self._shape[node]
                self._alias_nodes += size
                if self._alias_nodes > self._max_alias:
                    raise self.refuse(event.start_mark, f"aliases expand to more than {self._max_alias} nodes "
                                                        f"(at alias *{event.anchor}); write the values out")
                if self._depth + height > self._max_depth:
                    raise self.refuse(event.start_mark, f"nesting deeper than {self._max_depth} levels "
                                                        f"(through alias *{event.anchor})")
            return super().compose_node(parent, index)  # an undefined alias: the composer's own error
        self._depth += 1
        if self._depth > self._max_depth:
            raise self.refuse(event.start_mark, f"nesting deeper than {self._max_depth} levels")
        node = super().compose_node(parent, index)
        self._depth -= 1
        if node.tag not in ALLOWED_TAGS:
            raise self.refuse(node.start_mark, f"tag {_short_tag(node.tag)} is not allowed: a config holds only "
                                               "mappings, lists, strings, integers, floats, booleans and null")
        if isinstance(node, SequenceNode):
            kids = node.value
        elif isinstance(node, MappingNode):
            kids = [k for pair in node.value for k in pair]
            self._check_keys(node)
        else:
            kids = []
        size = 1 + sum(self._shape[k][0] for k in kids)
        height = 1 + max((self._shape[k][1] for k in kids), default=0)
        self._shape[node] = (size, height)
        return node

    def _check_keys(self, node: MappingNode) -> None:
        first: dict[tuple[str, str], Any] = {}
        for key, _ in node.value:
            if not isinstance(key, ScalarNode) or key.tag == _Y + "merge":
                continue
            k = (key.tag, key.value)
            if k in first:
                raise self.refuse(key.start_mark, f"duplicate key {brief(key.value)} (first at line "
                                                  f"{first[k].line + 1})")
            first[k] = key.start_mark

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep)
        except ConfigError:
            raise
        except (ValueError, OverflowError) as exc:  # e.g. an integer of more than 4300 digits
            problem = " ".join(str(exc).split())[:100]
            raise self.refuse(node.start_mark, f"cannot read the value: {problem}") from None


# YAML 1.1 (PyYAML) reads an exponent without a dot (``15e-3``, ``1E6``) as a string; YAML 1.2
# and every engineer read it as a number: here it is a float.
_EXP_FLOAT = re.compile(r"^[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+$")
for _first in "-+0123456789":
    _Loader.yaml_implicit_resolvers.setdefault(_first, []).insert(0, (_Y + "float", _EXP_FLOAT))


def _short_tag(tag: str) -> str:
    return "!!" + tag[len(_Y):] if tag.startswith(_Y) else brief(tag, 60)


def read_text(path: str | Path, where: str | None = None) -> str:
    """The text of a YAML file; a one-line ConfigError naming it (after ``where:``, when given)
    when it is missing or unreadable."""
    prefix = f"{where}: {path}" if where else f"{path}"
    try:
        return Path(path).read_text()
    except FileNotFoundError:
        raise ConfigError(f"{prefix}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{prefix}: cannot read ({exc})") from None


def load(text: str, source: str, max_alias_nodes: int = MAX_ALIAS_NODES, max_depth: int = MAX_DEPTH,
         max_chars: int = MAX_CHARS) -> Any:
    """Parse one YAML document of plain values, within the limits of this module.

    Parameters
    ----------
    text : the document
    source : what to name in errors (a path, ``plan.h5 (embedded config)``)

    Returns
    -------
    The document: dicts, lists, str, int, float, bool and None (None for an empty document).

    Raises
    ------
    ConfigError : one line, naming ``source`` and the line: a syntax error, an alias
        expanding beyond ``max_alias_nodes`` nodes, a recursive alias, nesting deeper than
        ``max_depth``, a document of more than ``max_chars`` characters, a tag other than
        the plain ones (:data:`ALLOWED_TAGS`), a duplicate key, an unreadable value.
    """
    if not isinstance(text, str):
        raise ConfigError(f"{source}: expected YAML text, got {type(text).__name__}")
    if len(text) > max_chars:
        raise ConfigError(f"{source}: YAML document of {len(text)} characters is longer than the limit "
                          f"of {max_chars}")
    loader = None
    try:
        loader = _Loader(text, source, max_alias_nodes, max_depth)  # checks the characters
        return loader.get_single_data()
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, max(exc.position, 0)) + 1
        raise ConfigError(f"{source}: YAML syntax error at line {line}: unacceptable character "
                          f"#x{exc.character if isinstance(exc.character, int) else 0:04x}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "syntax error"
        problem = " ".join(str(problem).split())[:200]
        raise ConfigError(f"{source}: YAML syntax error{where}: {problem}") from None
    except RecursionError:  # not reachable within MAX_DEPTH; kept so that no traceback escapes
        raise ConfigError(f"{source}: YAML nesting too deep") from None
    finally:
        if loader is not None:
            loader.dispose()


# ----------------------------------------------------------------------------- error messages


def brief(value: Any, limit: int = 80) -> str:
    """``repr``-like text of ``value`` of at most ``limit`` characters, in time bounded by ``limit``.

    Containers are walked lazily and only as far as the text needs (a structure of
    a billion shared nodes costs no more than a short list); long strings, huge
    integers and arrays are cut; unknown objects show their type only.
    """
    limit = max(int(limit), 8)
    parts, n = [], 0
    for piece in _pieces(value, limit, 0):
        parts.append(piece)
        n += len(piece)
        if n > limit:
            return "".join(parts)[: limit - 3] + "..."
    return "".join(parts)


def _pieces(x: Any, limit: int, depth: int) -> Iterator[str]:
    if depth > 20:
        yield "..."
        return
    if isinstance(x, np.generic):
        x = x.item()
    if x is None or isinstance(x, (bool, float)):
        yield repr(x)
    elif isinstance(x, int):
        yield repr(x) if x.bit_length() <= 256 else f"<integer of about {int(x.bit_length() * 0.30103)} digits>"
    elif isinstance(x, (str, bytes)):
        yield repr(x[: limit + 1])
    elif isinstance(x, dict):
        yield "{"
        for i, (k, v) in enumerate(x.items()):
            if i:
                yield ", "
            yield from _pieces(k, limit, depth + 1)
            yield ": "
            yield from _pieces(v, limit, depth + 1)
        yield "}"
    elif isinstance(x, (list, tuple, set, frozenset)):
        open_, close = {list: "[]", tuple: "()"}.get(type(x), "{}")
        yield open_
        for i, v in enumerate(x):
            if i:
                yield ", "
            yield from _pieces(v, limit, depth + 1)
        yield close
    elif isinstance(x, np.ndarray):
        yield f"array(shape={x.shape}, ["
        for i, v in enumerate(x.flat):
            if i:
                yield ", "
            yield from _pieces(v, limit, depth + 1)
        yield "])"
    else:
        yield f"<{type(x).__name__}>"
