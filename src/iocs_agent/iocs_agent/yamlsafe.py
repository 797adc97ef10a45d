"""Bounded, strict YAML for configuration files (pure, no ROS).

One loader for every scenario text: files, included files, ``--set`` values and recorded copies.
It composes and constructs like ``yaml.SafeLoader`` (on libyaml's parser when PyYAML has it) and

* reads only regular files, at most :data:`MAX_BYTES` (a FIFO, device or directory is refused before
  it is opened, so nothing can block or read forever);
* refuses nesting deeper than :data:`MAX_DEPTH` while scanning and composing (before Python's
  recursion limit can be reached), more than :data:`MAX_ALIASES` aliases, more than :data:`MAX_NODES`
  values as written or once aliases are expanded (the "billion laughs"), and aliases that contain
  themselves; with :data:`MAX_BYTES`, this bounds the time any text takes (well under 2 s);
* refuses duplicate keys in a mapping (naming the key and both lines);
* reads ``1e-9``, ``2E5``, ``-3e+2`` as numbers (YAML 1.1, which PyYAML follows, needs a dot);
* turns every problem into :class:`YamlError`: one line, a position, and no value longer than
  :func:`short` allows.
"""

from __future__ import annotations

import os
import re
import reprlib
import stat
from pathlib import Path
from typing import Any

import yaml
from yaml.composer import Composer
from yaml.constructor import ConstructorError, SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode
from yaml.parser import Parser
from yaml.reader import Reader
from yaml.resolver import Resolver
from yaml.scanner import Scanner

try:
    from yaml.cyaml import CParser
except ImportError:  # pragma: no cover - PyYAML built without libyaml
    CParser = None

MAX_BYTES = 128 * 1024  # a scenario is about 2 kB
MAX_DEPTH = 32  # a scenario nests 5 levels (phases[k].desired[i][j])
MAX_ALIASES = 100
MAX_NODES = 20_000  # scalars, lists and mappings, as written and after expanding aliases

_MERGE_TAG = 'tag:yaml.org,2002:merge'
_VALUE_TAG = 'tag:yaml.org,2002:value'
# Exponent floats without a dot, which YAML 1.1 reads as strings: 1e-9, 2E5, -3e+2, 1_000e3, .5e3.
_EXPONENT_FLOAT = re.compile(r'^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9][0-9_]*)[eE][-+]?[0-9]+$')

_repr = reprlib.Repr()
_repr.maxlevel, _repr.maxdict, _repr.maxlist, _repr.maxtuple, _repr.maxset = 3, 4, 6, 6, 6
_repr.maxstring, _repr.maxother, _repr.maxlong = 50, 50, 40


class LimitError(yaml.MarkedYAMLError):
    """A document beyond the limits of :class:`BoundedLoader`."""


class YamlError(ValueError):
    """A text that cannot be read: ``where`` (``line 3, column 5``, or ``''``) and ``what``."""

    def __init__(self, where: str, what: str) -> None:
        self.where = where
        self.what = what
        super().__init__(f'{where}: {what}' if where else what)


def one_line(text: str, limit: int = 200) -> str:
    """``text`` on one line (control and other unprintable characters escaped), cut to ``limit``."""
    if not text.isprintable():
        text = ''.join(c if c.isprintable() else c.encode('unicode_escape', 'backslashreplace').decode('ascii')
                       for c in text)
    return text if len(text) <= limit else text[: limit - 1] + '…'


def short(value: Any, limit: int = 60) -> str:
    """A short one-line ``repr`` for messages: looks only at the first few items of large values."""
    return one_line(_repr.repr(value), limit)


def _position(mark: Any) -> str:
    return f'line {mark.line + 1}, column {mark.column + 1}' if mark is not None else ''


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, 'a directory'), (stat.S_ISFIFO, 'a FIFO'), (stat.S_ISCHR, 'a character device'),
                       (stat.S_ISBLK, 'a block device'), (stat.S_ISSOCK, 'a socket')):
        if test(mode):
            return name
    return 'not a regular file'


def read_regular_file(path: str | Path, limit: int = MAX_BYTES) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes.

    The file is checked with ``stat`` before it is opened (a FIFO or device is never opened), opened
    non-blocking and checked again, and at most ``limit + 1`` bytes are read.

    Raises:
        YamlError: the file cannot be read, is not a regular file or is larger than ``limit``.
    """
    try:
        before = os.stat(path)
    except OSError as exc:
        raise YamlError('', f'cannot read: {exc.strerror or exc}') from None
    except ValueError:  # a NUL byte or a lone surrogate in the name
        raise YamlError('', 'cannot read: not a valid file name') from None
    if not stat.S_ISREG(before.st_mode):
        raise YamlError('', f'is {_file_kind(before.st_mode)}, not a regular file')
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except OSError as exc:
        raise YamlError('', f'cannot read: {exc.strerror or exc}') from None
    try:
        after = os.fstat(fd)
        if not stat.S_ISREG(after.st_mode):  # replaced between stat and open
            raise YamlError('', f'is {_file_kind(after.st_mode)}, not a regular file')
        if after.st_size > limit:
            raise YamlError('', f'is larger than the limit of {limit} bytes ({after.st_size} bytes)')
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, min(1 << 16, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise YamlError('', f'cannot read: {exc.strerror or exc}') from None
    finally:
        os.close(fd)
    if size > limit:
        raise YamlError('', f'is larger than the limit of {limit} bytes')
    return b''.join(chunks)


def decode(data: bytes) -> str:
    """UTF-8 text of ``data`` (a UTF-8 byte-order mark is allowed); raises :class:`YamlError`."""
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as exc:
        line = data.count(b'\n', 0, exc.start) + 1
        column = exc.start - (data.rfind(b'\n', 0, exc.start) + 1) + 1
        raise YamlError(f'line {line}, column {column}',
                        f'not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})') from None


class _Limits(Composer, SafeConstructor, Resolver):
    """The limits and checks of this module on top of an event source (one instance per document)."""

    max_depth = MAX_DEPTH
    max_aliases = MAX_ALIASES
    max_nodes = MAX_NODES

    def __init__(self) -> None:
        Composer.__init__(self)
        SafeConstructor.__init__(self)
        Resolver.__init__(self)
        self._depth = 0
        self._aliases = 0
        self._nodes = 0
        self._checked: set[int] = set()

    def compose_node(self, parent: Node | None, index: Any) -> Node:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            self._aliases += 1
            if self._aliases > self.max_aliases:
                raise LimitError(None, None, f'more than {self.max_aliases} aliases', event.start_mark)
            return super().compose_node(parent, index)
        self._depth += 1
        self._nodes += 1
        try:
            if self._nodes > self.max_nodes:
                raise LimitError(None, None, f'more than {self.max_nodes} values', event.start_mark)
            if self._depth > self.max_depth:
                raise LimitError(None, None, f'nested deeper than {self.max_depth} levels', event.start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def compose_document(self) -> Node:
        node = super().compose_document()
        _measure(node, self.max_depth, self.max_nodes)
        return node

    def flatten_mapping(self, node: MappingNode) -> None:
        # Before the first flattening of a node: merges rewrite node.value, and a merged key that an
        # explicit key overrides is not a duplicate.
        if id(node) not in self._checked:
            self._checked.add(id(node))
            self._refuse_duplicate_keys(node)
        super().flatten_mapping(node)

    def _refuse_duplicate_keys(self, node: MappingNode) -> None:
        seen: dict[Any, Node] = {}
        for key_node, _value in node.value:
            if not isinstance(key_node, ScalarNode) or key_node.tag in (_MERGE_TAG, _VALUE_TAG):
                continue
            key = self.construct_object(key_node)
            first = seen.setdefault(key, key_node)
            if first is not key_node:
                raise ConstructorError(None, None, f'duplicate key {short(key)} '
                                       f'(first at line {first.start_mark.line + 1})', key_node.start_mark)

    def construct_object(self, node: Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep)
        except (ValueError, OverflowError, TypeError) as exc:  # e.g. a 5000-digit integer, month 13
            kind = node.tag.rsplit(':', 1)[-1]
            raise ConstructorError(None, None, f'cannot read this {one_line(kind, 20)} value '
                                   f'({one_line(str(exc), 80)})', node.start_mark) from None


class PythonBoundedLoader(_Limits, Reader, Scanner, Parser):
    """The limits on PyYAML's pure-Python reader, scanner and parser."""

    def __init__(self, stream: str) -> None:
        Reader.__init__(self, stream)
        Scanner.__init__(self)
        Parser.__init__(self)
        _Limits.__init__(self)

    def fetch_flow_collection_start(self, token_class: type) -> None:
        # In the scanner: with thousands of '[' on one line, PyYAML's simple-key bookkeeping is
        # quadratic long before the composer sees the depth.
        if self.flow_level >= self.max_depth:
            raise LimitError(None, None, f'nested deeper than {self.max_depth} levels', self.get_mark())
        super().fetch_flow_collection_start(token_class)


if CParser is not None:

    class BoundedLoader(_Limits, CParser):
        """The limits on libyaml's scanner and parser (about 8 times faster than PyYAML's own)."""

        def __init__(self, stream: str) -> None:
            CParser.__init__(self, stream)
            _Limits.__init__(self)

else:  # pragma: no cover - PyYAML without libyaml
    BoundedLoader = PythonBoundedLoader


class BoundedDumper(yaml.SafeDumper):
    """``yaml.SafeDumper`` that quotes strings :class:`BoundedLoader` would read as numbers (``'1e5'``)."""


for _cls in (_Limits, BoundedDumper):
    _cls.add_implicit_resolver('tag:yaml.org,2002:float', _EXPONENT_FLOAT, list('-+0123456789.'))


def _measure(root: Node, max_depth: int, max_nodes: int) -> None:
    """Refuse a node graph that is recursive, or too deep or too large once aliases are expanded."""
    memo: dict[int, tuple[int, int]] = {}  # id(node) -> (expanded size, height)
    active = (-1, -1)

    def visit(node: Node, depth: int) -> tuple[int, int]:
        if depth > max_depth:
            raise LimitError(None, None, f'nested deeper than {max_depth} levels (aliases expanded)',
                                node.start_mark)
        got = memo.get(id(node))
        if got is active:
            raise LimitError(None, None, 'an alias refers to a collection that contains it', node.start_mark)
        if got is None:
            if isinstance(node, SequenceNode):
                children = node.value
            elif isinstance(node, MappingNode):
                children = [child for pair in node.value for child in pair]
            else:
                children = []
            memo[id(node)] = active
            size, height = 1, 1
            for child in children:
                child_size, child_height = visit(child, depth + 1)
                size += child_size
                height = max(height, child_height + 1)
                if size > max_nodes:
                    raise LimitError(None, None, f'more than {max_nodes} values (aliases expanded)',
                                        node.start_mark)
            got = memo[id(node)] = (size, height)
        if depth + got[1] - 1 > max_depth:
            raise LimitError(None, None, f'nested deeper than {max_depth} levels (aliases expanded)',
                                node.start_mark)
        return got

    visit(root, 1)


def load(text: str | bytes, limit: int = MAX_BYTES, loader: type = BoundedLoader) -> Any:
    """The one YAML document of ``text`` (``None`` when empty), read with ``loader``.

    Raises:
        YamlError: too long, not UTF-8, not valid YAML, or beyond the limits of this module.
    """
    if len(text) > limit:
        raise YamlError('', f'is longer than the limit of {limit} bytes')
    if isinstance(text, bytes):
        text = decode(text)
    try:
        text.encode('utf-8')
    except UnicodeEncodeError as exc:  # a lone surrogate: an undecodable byte of a command-line argument
        line = text.count('\n', 0, exc.start) + 1
        raise YamlError(f'line {line}, column {exc.start - (text.rfind(chr(10), 0, exc.start) + 1) + 1}',
                        'not UTF-8 text') from None
    try:
        return yaml.load(text, Loader=loader)  # noqa: S506 - a SafeConstructor, no Python objects
    except yaml.reader.ReaderError as exc:
        # PyYAML counts characters, libyaml bytes of the UTF-8 text.
        before = text[: exc.position] if loader is PythonBoundedLoader else \
            text.encode('utf-8')[: exc.position].decode('utf-8', 'replace')
        line = before.count('\n') + 1
        column = len(before) - (before.rfind('\n') + 1) + 1
        raise YamlError(f'line {line}, column {column}',
                        f'character U+{exc.character:04X} is not allowed in YAML') from None
    except yaml.MarkedYAMLError as exc:
        where = _position(exc.problem_mark or exc.context_mark)
        what = one_line(exc.problem or 'not valid YAML', 120)
        if isinstance(exc, (yaml.scanner.ScannerError, yaml.parser.ParserError)):
            what = f'not valid YAML: {what}'
        if exc.context and exc.context_mark is not None and exc.problem_mark is not None:
            what += f' ({one_line(exc.context, 60)} from {_position(exc.context_mark)})'
        raise YamlError(where, what) from None
    except yaml.YAMLError as exc:
        raise YamlError('', f'not valid YAML: {one_line(str(exc), 120)}') from None


def dump(data: Any) -> str:
    """YAML text of ``data`` that :func:`load` reads back as the same values."""
    return yaml.dump(data, Dumper=BoundedDumper, sort_keys=False, allow_unicode=True)
