"""Reading the YAML files a user writes (session, camera_info, parameter and retargeting files).

:func:`read_yaml` is the one reader of every YAML file facecap reads. It refuses, with one line
naming the file (and the line where it applies), what a hostile or broken file could do to a plain
``yaml.safe_load``:

- a file larger than :data:`MAX_YAML_BYTES` (``max_bytes``): parsing is ~1 s per MB in Python;
- an alias bomb ("billion laughs"): PyYAML resolves aliases by reference, so the bomb loads fast
  but whoever walks or prints the value expands it. The loader counts the nodes of the document
  *as if aliases were expanded* and stops past :data:`MAX_EXPANDED_NODES`;
- a recursive alias (``name: &r [*r]``), which would load as an infinite structure;
- nesting deeper than :data:`MAX_NESTING` (a 100,000-deep ``[[[...]]]`` would otherwise end in a
  ``RecursionError``);
- a duplicate mapping key (``fx`` twice: PyYAML keeps the last one silently), naming the key.

The limits are far above any real file: a session of 1,000 markers is ~150 kB, ~10,000 nodes and
5 levels deep.
"""
from __future__ import annotations

from pathlib import Path

import yaml
from yaml.composer import Composer
from yaml.constructor import ConstructorError, SafeConstructor
from yaml.events import AliasEvent
from yaml.nodes import MappingNode
from yaml.resolver import Resolver

try:
    from yaml.cyaml import CParser
except ImportError:  # PyYAML built without libyaml
    CParser = None

from .errors import SessionError

#: Largest YAML file read (bytes). A 1,000-marker session is ~150 kB.
MAX_YAML_BYTES = 4 * 1024 * 1024
#: Most nodes a document may have with every alias expanded (a 1,000-marker session: ~10,000).
MAX_EXPANDED_NODES = 1_000_000
#: Deepest nesting of collections (a session is 5 deep; Python's recursion limit is ~1000 frames
#: and composing costs ~3 frames per level).
MAX_NESTING = 100
#: Longest excerpt of a value quoted in an error message.
MAX_QUOTE_CHARS = 80


class YamlLimitError(yaml.YAMLError):
    """A document exceeds one of the loader's limits (or repeats a key)."""

    def __init__(self, problem: str, mark=None):
        super().__init__(problem)
        self.problem = problem
        self.problem_mark = mark


class _Limits:
    """The limits, mixed into a loader made of PyYAML's Composer and SafeConstructor.

    Composition (events -> node graph) is where aliases are resolved: :meth:`compose_node` keeps
    the expanded size of every composed node (its own node plus its children's expanded sizes;
    an alias counts the full size of its anchor), which is the size the document has once a
    consumer walks it, and the anchors still being composed (an alias to one of them is
    recursive). :meth:`construct_mapping` refuses a key seen before in the same mapping.
    """

    max_expanded_nodes = MAX_EXPANDED_NODES
    max_nesting = MAX_NESTING

    def _init_limits(self):
        self._expanded = 0          # nodes composed so far, aliases counted expanded
        self._depth = 0
        self._open_anchors: set[str] = set()
        self._sizes: dict[int, int] = {}   # id(node) -> expanded size, for anchored nodes

    def compose_node(self, parent, index):
        if self.check_event(AliasEvent):
            event = self.peek_event()
            if event.anchor in self._open_anchors:
                raise YamlLimitError(f"recursive alias *{event.anchor} (refers to itself)",
                                     event.start_mark)
            node = Composer.compose_node(self, parent, index)
            self._count(self._sizes.get(id(node), 1), event.start_mark)
            return node
        event = self.peek_event()
        self._depth += 1
        if self._depth > self.max_nesting:
            raise YamlLimitError(f"nested deeper than {self.max_nesting} levels",
                                 event.start_mark)
        anchor = event.anchor
        if anchor is not None:
            self._open_anchors.add(anchor)
        before = self._expanded
        self._count(1, event.start_mark)
        node = Composer.compose_node(self, parent, index)
        if anchor is not None:
            self._open_anchors.discard(anchor)
            self._sizes[id(node)] = self._expanded - before
        self._depth -= 1
        return node

    def _count(self, n: int, mark) -> None:
        self._expanded += n
        if self._expanded > self.max_expanded_nodes:
            raise YamlLimitError(f"more than {self.max_expanded_nodes:,} values once aliases "
                                 f"are expanded (an alias bomb?)", mark)

    def construct_mapping(self, node, deep=False):
        if isinstance(node, MappingNode):
            seen: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.setdefault(key, key_node)
                except TypeError:
                    continue  # unhashable key: SafeConstructor reports it
                if first is not key_node:
                    raise YamlLimitError(f"duplicate key {shorten(repr(key))} (first on line "
                                         f"{first.start_mark.line + 1})", key_node.start_mark)
        return SafeConstructor.construct_mapping(self, node, deep=deep)


class LimitedSafeLoader(_Limits, yaml.SafeLoader):
    """``yaml.SafeLoader`` that bounds alias expansion and nesting and refuses duplicate keys."""

    def __init__(self, stream):
        yaml.SafeLoader.__init__(self, stream)
        self._init_limits()


if CParser is not None:
    class FastLimitedSafeLoader(_Limits, Composer, CParser, SafeConstructor, Resolver):
        """:class:`LimitedSafeLoader` on libyaml's parser (4x faster; same limits): libyaml
        scans and parses, PyYAML's Composer (with the limits) builds the nodes."""

        get_single_node = Composer.get_single_node   # not CParser's: it composes in C
        check_node = Composer.check_node
        get_node = Composer.get_node

        def __init__(self, stream):
            CParser.__init__(self, stream)
            Composer.__init__(self)
            SafeConstructor.__init__(self)
            Resolver.__init__(self)
            self._init_limits()

    #: The loader :func:`read_yaml` uses.
    Loader = FastLimitedSafeLoader
else:  # PyYAML without libyaml
    Loader = LimitedSafeLoader


def shorten(text: str, limit: int = MAX_QUOTE_CHARS) -> str:
    """``text`` cut to about ``limit`` characters (``...`` and the full length appended)."""
    text = str(text)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text):,} characters)"


def short_repr(value, limit: int = MAX_QUOTE_CHARS) -> str:
    """``repr(value)`` of at most about ``limit`` characters, without expanding big structures
    (``reprlib`` keeps only the first items of each level)."""
    import reprlib

    r = reprlib.Repr()
    r.maxstring = r.maxother = limit
    r.maxlist = r.maxtuple = r.maxdict = r.maxset = 6
    r.maxlevel = 3
    text = r.repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def load_yaml_text(text: str, where: str = "<string>"):
    """Parse ``text`` with the limits of :class:`LimitedSafeLoader`; :class:`SessionError`
    ``"<where>: not valid YAML (line N: problem)"`` on any problem."""
    try:
        return yaml.load(text, Loader=Loader)  # noqa: S506 - SafeConstructor with limits
    except RecursionError:
        raise SessionError(f"{where}: not valid YAML (nested too deeply)") from None
    except (yaml.YAMLError, ConstructorError) as e:
        mark = getattr(e, "problem_mark", None)
        problem = getattr(e, "problem", None) or (str(e).splitlines() or ["unknown problem"])[0]
        problem = shorten(" ".join(str(problem).split()))
        where_in = f"line {mark.line + 1}: {problem}" if mark is not None else problem
        raise SessionError(f"{where}: not valid YAML ({where_in})") from None


def read_yaml(path, what: str, *, max_bytes: int = MAX_YAML_BYTES):
    """The parsed content of ``path``; :class:`SessionError` naming the file, ``what`` it is
    (e.g. ``"session file"``) and the problem, with the line of a syntax error. Files larger than
    ``max_bytes`` are refused before they are parsed."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = f.read(max_bytes + 1)   # also bounds what a FIFO or /dev/zero can feed
    except FileNotFoundError:
        raise SessionError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise SessionError(f"{path}: {what} is a directory, not a file") from None
    except OSError as e:
        raise SessionError(f"{path}: cannot read {what} ({e.strerror})") from None
    if len(data) > max_bytes:
        raise SessionError(f"{path}: {what} is larger than {max_bytes // 1024:,} kB "
                           f"(not a facecap file?)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise SessionError(f"{path}: {what} is not a text (UTF-8) file") from None
    return load_yaml_text(text, str(path))


def read_facecap_file(path, what: str, tag: str, version: int, *, error=SessionError,
                      setting: str = "", writer: str = "facecap") -> dict:
    """The top mapping of a file facecap writes and reads back (``tag: version`` in it, e.g.
    mirrors.yaml's ``facecap_mirrors: 1``), by :func:`read_yaml`; ``error`` (a FacecapError
    class) with one line naming the file when it is missing (``setting``: the option that names
    such a file), unreadable, or not a ``tag`` file of this ``version`` (``writer``: what writes
    one)."""
    path = Path(path)
    if not path.exists():
        raise error(f"{path}: {what} not found" + (f" ({setting})" if setting else ""))
    try:
        data = read_yaml(path, what)
    except SessionError as e:
        raise error(str(e)) from None
    if not isinstance(data, dict) or data.get(tag) != version:
        raise error(f"{path}: {tag}: expected {version} (a file written by {writer})")
    return data
