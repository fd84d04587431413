"""User input, in one place: the error every bad value raises, the declarative schema values are
checked against, and the strict readers for the YAML and JSON files strangers hand us.

Every file is from a stranger (docs/architecture.md#hostile-input): scenarios, suites,
submissions, the realism weights, dataset metadata, policy configs and RunResults. So:

- ``InputError`` is the one base class of user-input errors. Each problem is one line naming
  where (a file and line, or — added only by the CLI — a command-line option), the field path
  (``traffic.density``, ``settings.bc.hidden[0]``) and what is wrong. Library code never words a
  message for the command line: it names fields, and whoever embeds the input in a larger one
  re-locates the problems (``InputError.of``).
- ``Field`` is one value of a schema: its type, bounds, choices, pattern, nested fields.
  ``Validator`` checks data against a schema and collects every problem, with line numbers when
  the data came from ``read_yaml``.
- ``read_yaml`` builds plain data only: a size cap, one document, no tags but YAML's own (no
  ``!!python/...``), no merge keys, no duplicate keys, string keys only, a cap on the nodes that
  aliases expand to ("billion laughs") and on nesting depth. ``read_json`` refuses the same
  excesses and the non-standard ``NaN`` / ``Infinity`` tokens.
"""

from __future__ import annotations

import difflib
import errno
import json
import math
import os
import re
import stat
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

MAX_FILE_BYTES = 1_000_000  # a user's YAML file (scenario, suite, submission, realism weights)
MAX_JSON_BYTES = 50_000_000  # a JSON file we wrote (RunResult, metadata, policy config)
MAX_NODES = 20_000  # values a YAML document may expand to, aliases included
MAX_DEPTH = 40  # nesting of mappings and lists
# XML (a user's SUMO network): its tools nest 4 levels (net > edge > lane > param), and SUMO's
# recursive parser crashes the process (SIGSEGV, nothing printed) at some 10^5 levels
MAX_XML_DEPTH = 40
# a 50 MB city network has a few hundred thousand elements; ElementTree keeps each in about half
# a kilobyte, so this bounds the tree near 0.5 GB
MAX_XML_ELEMENTS = 1_000_000
NAME = re.compile(r"[a-z0-9][a-z0-9_-]{0,63}")  # suite, scenario and submission names
NAME_RULE = "a plain name: lower-case letters, digits, - and _, at most 64"
ANY = (dict, list, str, int, float, bool)  # any JSON value


# --- the error ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Problem:
    """One bad value: ``where`` (``file:line`` or an option), the ``field`` path and ``what``.

    ``what`` may name parameters of the call as ``{}`` placeholders, listed in ``mentions``
    (``"already exists; {} replaces it"``, ``("force",)``): the library shows the parameter's
    name, the CLI its option (``--force``).
    """

    what: str
    field: str = ""
    where: str = ""
    mentions: tuple[str, ...] = ()

    def render(self, name: Callable[[str], str] = str) -> str:
        what = self.what.format(*map(name, self.mentions)) if self.mentions else self.what
        if self.where.startswith("-") and self.field:  # an option: "--set hidden: ..."
            return f"{self.where} {self.field}: {what}"
        return ": ".join(p for p in (self.where, self.field, what) if p)

    def __str__(self) -> str:
        return self.render()


def join_field(prefix: str, field: str) -> str:
    """``settings.bc`` + ``hidden[0]`` -> ``settings.bc.hidden[0]`` (either may be empty)."""
    if not prefix or not field:
        return prefix or field
    return f"{prefix}{field}" if field.startswith("[") else f"{prefix}.{field}"


class InputError(ValueError):
    """Bad user input: one line per problem, each naming where and which field (module docstring).

    ``problems`` holds the lines; ``entries`` the structured ``Problem`` of each.
    """

    def __init__(self, problems: Problem | str | Iterable[Problem | str]):
        if isinstance(problems, (Problem, str)):
            problems = [problems]
        self.entries = [p if isinstance(p, Problem) else Problem(str(p)) for p in problems]
        self.problems = [str(p) for p in self.entries]
        super().__init__("\n".join(self.problems))

    @classmethod
    def of(cls, error: InputError, field: str = "", where: str | None = None) -> InputError:
        """``error``'s problems as found under ``field`` of a larger input read from ``where``
        (kept where a problem already names its own place)."""
        return cls([Problem(p.what, join_field(field, p.field), p.where or (where or ""),
                            p.mentions) for p in error.entries])


# --- declarative schemas -----------------------------------------------------------------------


@dataclass(frozen=True)
class Field:
    """One value of a schema. ``None`` is accepted for a field that is not ``required``."""

    kind: type | tuple[type, ...]
    doc: str = ""
    default: Any = None
    required: bool = False
    min: float | None = None
    max: float | None = None
    above: float | None = None  # strictly greater than
    below: float | None = None  # strictly less than
    choices: tuple[Any, ...] | None = None
    pattern: re.Pattern | None = None  # strings: the whole string must match
    rule: str = ""  # what ``pattern`` allows, in words
    schema: Mapping[str, Field] | None = None  # a mapping with these keys
    others: Field | None = None  # ... and any other key, each value like this (else refused)
    keys: Field | None = None  # a mapping with free keys: what each key is
    values: Field | None = None  # ... and what each value is
    items: Field | None = None  # a list of these
    length: int | None = None  # exact list length
    min_items: int = 0  # lists: items; mappings: entries
    max_items: int | None = None  # ... the same
    unique: bool = False  # list items distinct
    max_length: int = 10_000  # strings
    only: tuple[str, ...] | None = None  # the document variants that accept it (e.g. backends)


def name_field(doc: str, **kw: Any) -> Field:
    """A plain name (``NAME``): safe as a file or directory name, no path, no newline."""
    return Field(str, doc, pattern=NAME, rule=NAME_RULE, **kw)


def type_name(value: Any) -> str:
    names = {dict: "a mapping", list: "a list", str: "a string", bool: "a boolean",
             int: "an integer", float: "a number", type(None): "nothing", tuple: "a list"}
    return names.get(type(value), type(value).__name__)


def kinds_name(kinds: tuple[type, ...]) -> str:
    if set(kinds) == {int, float}:
        return "a number"
    return " or ".join(type_name(k()) for k in kinds)


def _short(value: Any) -> str:
    text = repr(value)
    return f"({text[:40]}...)" if len(text) > 40 else f"({text})"


class Validator:
    """Checks values against ``Field``s, collecting every problem (``problems``).

    ``where`` names the input (a file); ``lines`` maps field paths to their line (``read_yaml``);
    ``variant`` is the document variant ``Field.only`` refers to (a scenario's backend).
    """

    def __init__(self, where: str = "", lines: Mapping[str, int] | None = None,
                 variant: str | None = None):
        self.where, self.lines, self.variant = str(where), lines or {}, variant
        self.problems: list[Problem] = []

    def problem(self, path: str, what: str) -> None:
        line = self.line(path)
        where = f"{self.where}:{line}" if line and self.where else self.where
        self.problems.append(Problem(what, path or "<root>", where))

    def line(self, path: str) -> int | None:
        """The line of ``path``, or of its closest parent present in the file."""
        while path:
            if path in self.lines:
                return self.lines[path]
            parent = re.sub(r"(\.[^.\[]*|\[\d+\])$", "", path)
            path = "" if parent == path else parent
        return self.lines.get("")

    def raise_problems(self, error: type[InputError] = InputError) -> None:
        if self.problems:
            raise error(list(dict.fromkeys(self.problems)))

    def mapping(self, data: Any, schema: Mapping[str, Field], path: str = "",
                partial: bool = False, others: Field | None = None) -> None:
        if not isinstance(data, dict):
            self.problem(path, f"expected a mapping, got {type_name(data)}")
            return
        for key, value in data.items():
            sub = join_field(path, str(key))
            spec = schema.get(key, others)
            if spec is None:
                close = difflib.get_close_matches(str(key), list(schema), n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                self.problem(sub, f"unknown field {key!r}{hint}")
                continue
            if self.variant and spec.only and self.variant not in spec.only:
                self.problem(sub, f"not used by the {self.variant} backend "
                                  f"(only {', '.join(spec.only)})")
                continue
            self.value(value, spec, sub, partial)
        if not partial:
            for key, spec in schema.items():
                if spec.required and key not in data:
                    self.problem(join_field(path, key), f"missing required field ({spec.doc})"
                                 if spec.doc else "missing required field")

    def value(self, value: Any, spec: Field, path: str, partial: bool = False) -> bool:
        """Check one value; ``True`` when it had no problem."""
        before = len(self.problems)
        kinds = spec.kind if isinstance(spec.kind, tuple) else (spec.kind,)
        if list in kinds:  # Python callers pass tuples where a file has lists
            kinds = (*kinds, tuple)
        if value is None and not spec.required:
            return True
        # bool is an int in Python; a YAML `yes` must not pass as a number.
        if isinstance(value, bool) and bool not in kinds or not isinstance(value, kinds):
            self.problem(path, f"expected {kinds_name(kinds)}, got {type_name(value)} "
                               f"{_short(value)}")
            return False
        if isinstance(value, float) and not math.isfinite(value):
            self.problem(path, f"must be a finite number, got {value}")
            return False
        if spec.choices is not None and value not in spec.choices:
            close = difflib.get_close_matches(str(value), [str(c) for c in spec.choices], n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            self.problem(path, f"{value!r} is not one of {', '.join(map(str, spec.choices))}{hint}")
        if isinstance(value, str):
            if len(value) > spec.max_length:
                self.problem(path, f"longer than {spec.max_length} characters")
            elif spec.pattern is not None and not spec.pattern.fullmatch(value):
                self.problem(path, f"expected {spec.rule or spec.pattern.pattern}, got {value!r}")
        if isinstance(value, int | float) and not isinstance(value, bool):
            if spec.min is not None and value < spec.min:
                self.problem(path, f"must be >= {spec.min}, got {value}")
            if spec.max is not None and value > spec.max:
                self.problem(path, f"must be <= {spec.max}, got {value}")
            if spec.above is not None and value <= spec.above:
                self.problem(path, f"must be > {spec.above}, got {value}")
            if spec.below is not None and value >= spec.below:
                self.problem(path, f"must be < {spec.below}, got {value}")
        if isinstance(value, dict):
            self.size(len(value), spec, path, ("entry", "entries"))
            if spec.schema is not None:
                self.mapping(value, spec.schema, path, partial, spec.others)
            for key, item in value.items():
                sub = join_field(path, str(key))
                if spec.keys is not None:
                    self.value(key, spec.keys, sub)
                if spec.values is not None:
                    self.value(item, spec.values, sub, partial)
        if isinstance(value, list | tuple):
            self.sequence(list(value), spec, path, partial)
        return len(self.problems) == before

    def size(self, n: int, spec: Field, path: str, nouns: tuple[str, str] = ("item", "items")
             ) -> None:
        """``min_items`` / ``max_items`` of a list (items) or a mapping (entries)."""
        if n < spec.min_items:
            self.problem(path, f"needs at least {spec.min_items} "
                               f"{nouns[spec.min_items > 1]}")
        if spec.max_items is not None and n > spec.max_items:
            self.problem(path, f"at most {spec.max_items} {nouns[1]}, got {n}")

    def sequence(self, value: list, spec: Field, path: str, partial: bool) -> None:
        if spec.length is not None and len(value) != spec.length:
            self.problem(path, f"expected {spec.length} items, got {len(value)}")
        self.size(len(value), spec, path)
        if spec.unique:
            seen: list[Any] = []
            for item in value:
                if item in seen:
                    self.problem(path, f"{item!r} appears twice")
                    break
                seen.append(item)
        if spec.items is not None:
            for i, item in enumerate(value):
                self.value(item, spec.items, f"{path}[{i}]", partial)


# --- reading files -----------------------------------------------------------------------------


def open_regular(path: str | Path, *, follow: bool = True,
                 error: type[InputError] = InputError) -> int:
    """A file descriptor of regular file ``path``, open for reading; a directory, device, FIFO
    or socket (and, unless ``follow``, a symlink) is refused with one line. The open is
    non-blocking, so a FIFO with no writer cannot hang it, and the type is taken from the open
    file itself (``fstat``), so the file cannot be swapped between a check and the read."""
    flags = os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | (0 if follow else os.O_NOFOLLOW)
    try:
        # a device is not even opened (opening some has effects); fstat below closes the race
        look = os.stat if follow else os.lstat  # a link itself is refused by O_NOFOLLOW
        if os.path.lexists(path):
            mode = look(path).st_mode
            if not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):
                _refuse_kind(mode, path, error)
        fd = os.open(path, flags)
    except OSError as exc:
        if exc.errno == errno.ELOOP and not follow:
            raise error(Problem("is a symbolic link, not a file", where=str(path))) from None
        if exc.errno == errno.EISDIR:
            raise error(Problem("is a directory, not a file", where=str(path))) from None
        raise error(Problem(f"cannot read: {exc.strerror}", where=str(path))) from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        _refuse_kind(info.st_mode, path, error)
    os.set_blocking(fd, True)
    return fd


def _refuse_kind(mode: int, path: str | Path, error: type[InputError]) -> None:
    raise error(Problem("is a directory, not a file" if stat.S_ISDIR(mode)
                        else "is not a regular file", where=str(path)))


def read_bytes(path: str | Path, *, max_bytes: int, follow: bool = True,
               error: type[InputError] = InputError) -> bytes:
    """The bytes of regular file ``path`` (``open_regular``), at most ``max_bytes``."""
    fd = open_regular(path, follow=follow, error=error)
    try:
        with os.fdopen(fd, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > max_bytes:
                raise error(Problem(f"file is {size} bytes, more than {max_bytes}",
                                    where=str(path)))
            raw = fh.read(max_bytes + 1)  # the file may have grown since
    except OSError as exc:
        raise error(Problem(f"cannot read: {exc.strerror}", where=str(path))) from None
    if len(raw) > max_bytes:
        raise error(Problem(f"file is more than {max_bytes} bytes", where=str(path)))
    return raw


def read_text(path: str | Path, *, max_bytes: int = MAX_FILE_BYTES,
              error: type[InputError] = InputError) -> str:
    """A regular file's UTF-8 text, at most ``max_bytes`` (no directories, devices or FIFOs)."""
    raw = read_bytes(path, max_bytes=max_bytes, error=error)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(Problem(f"cannot read as UTF-8 text: {exc.reason} at byte {exc.start}",
                            where=str(path))) from None


class _XMLLimit(Exception):
    pass


def xml_problem(data: bytes, *, max_depth: int = MAX_XML_DEPTH,
                max_elements: int = MAX_XML_ELEMENTS) -> str | None:
    """What makes XML ``data`` unsafe to hand to a parser we do not control (libsumo's), or
    ``None``: nesting deeper than ``max_depth``, more than ``max_elements`` elements, a DTD
    (entities), or XML that does not parse. Streams through expat, building nothing."""
    from xml.parsers import expat

    parser = expat.ParserCreate()
    depth, count = 0, 0

    def start(name: str, attrs: dict[str, str]) -> None:
        nonlocal depth, count
        depth, count = depth + 1, count + 1
        if depth > max_depth:
            raise _XMLLimit(f"nested more than {max_depth} levels deep (line "
                            f"{parser.CurrentLineNumber})")
        if count > max_elements:
            raise _XMLLimit(f"more than {max_elements} elements")

    def end(name: str) -> None:
        nonlocal depth
        depth -= 1

    def doctype(*args: Any) -> None:
        raise _XMLLimit(f"has a DTD (<!DOCTYPE>, line {parser.CurrentLineNumber}); "
                        "entities are not allowed")

    parser.StartElementHandler, parser.EndElementHandler = start, end
    parser.StartDoctypeDeclHandler = doctype
    try:
        parser.Parse(data, True)
    except _XMLLimit as exc:
        return str(exc)
    except expat.ExpatError as exc:
        return (f"not readable XML ({expat.errors.messages[exc.code]}: line {exc.lineno}, "
                f"column {exc.offset})")
    return None


class _Builder:
    """A YAML node tree turned into plain values, recording the line of every field path."""

    def __init__(self, where: str):
        self.where = where
        self.lines: dict[str, int] = {}
        self.problems: list[Problem] = []
        self.nodes = 0
        self._scalars = yaml.SafeLoader("")  # builds plain scalars (tags were checked already)

    def value(self, node: yaml.Node, path: str, depth: int = 0) -> Any:
        self.nodes += 1
        line = node.start_mark.line + 1
        if self.nodes > MAX_NODES:
            raise InputError(Problem(f"document expands to more than {MAX_NODES} values "
                                     "(alias bomb?)", path or "<root>", f"{self.where}:{line}"))
        if depth > MAX_DEPTH:
            raise InputError(Problem(f"nested more than {MAX_DEPTH} levels deep",
                                     path or "<root>", f"{self.where}:{line}"))
        self.lines.setdefault(path, line)
        if isinstance(node, yaml.MappingNode):
            out: dict[str, Any] = {}
            for key_node, value_node in node.value:
                key = key_node.value if isinstance(key_node, yaml.ScalarNode) else None
                if key_node.tag == "tag:yaml.org,2002:merge":
                    self._problem(path, key_node, "YAML merge keys (<<) are not supported")
                    continue
                if not isinstance(key, str) or key_node.tag != "tag:yaml.org,2002:str":
                    self._problem(path, key_node, f"keys must be strings, got {key!r}")
                    continue
                sub = join_field(path, key)
                if key in out:
                    self._problem(sub, key_node, "duplicate key")
                out[key] = self.value(value_node, sub, depth + 1)
            return out
        if isinstance(node, yaml.SequenceNode):
            return [self.value(item, f"{path}[{i}]", depth + 1)
                    for i, item in enumerate(node.value)]
        return self._scalars.construct_object(node, deep=True)

    def _problem(self, path: str, node: yaml.Node, what: str) -> None:
        self.problems.append(Problem(what, path or "<root>",
                                     f"{self.where}:{node.start_mark.line + 1}"))


def _check_tags(root: yaml.Node, where: str) -> None:
    """Refuse any non-standard tag (``!!python/object``, ``!foo``) before anything is built."""
    seen: set[int] = set()
    stack = [root]
    while stack:
        node = stack.pop()
        if id(node) in seen:
            continue
        seen.add(id(node))
        if not node.tag.startswith("tag:yaml.org,2002:") or "python/" in node.tag:
            raise InputError(Problem(f"tag {node.tag!r} is not allowed (plain YAML only)",
                                     "<root>", f"{where}:{node.start_mark.line + 1}"))
        if isinstance(node, yaml.MappingNode):
            stack += [n for pair in node.value for n in pair]
        elif isinstance(node, yaml.SequenceNode):
            stack += node.value


def _yaml_error(exc: yaml.YAMLError, where: str, what: str) -> InputError:
    mark = getattr(exc, "problem_mark", None)
    at = f"{where}:{mark.line + 1}" if mark else where
    detail = getattr(exc, "problem", None) or str(exc).splitlines()[0]
    return InputError(Problem(f"{what}: {detail}", "<root>", at))


_OPEN = (yaml.BlockMappingStartToken, yaml.BlockSequenceStartToken,
         yaml.FlowMappingStartToken, yaml.FlowSequenceStartToken)
_CLOSE = (yaml.BlockEndToken, yaml.FlowMappingEndToken, yaml.FlowSequenceEndToken)


def _check_depth(text: str, where: str) -> None:
    """Refuse nesting deeper than ``MAX_DEPTH`` from the tokens, before the (recursive) composer
    meets it."""
    depth = 0
    for token in yaml.scan(text, Loader=yaml.SafeLoader):
        if isinstance(token, _OPEN):
            depth += 1
            if depth > MAX_DEPTH:
                raise InputError(Problem(f"nested more than {MAX_DEPTH} levels deep", "<root>",
                                         f"{where}:{token.start_mark.line + 1}"))
        elif isinstance(token, _CLOSE):
            depth -= 1


def parse_yaml(text: str, where: str, *, mapping: bool = True) -> tuple[Any, dict[str, int]]:
    """One YAML document as plain data and the line of every field path (module docstring)."""
    try:
        _check_depth(text, where)
        nodes = list(yaml.compose_all(text, Loader=yaml.SafeLoader))
    except yaml.YAMLError as exc:
        raise _yaml_error(exc, where, "YAML syntax error") from None
    except RecursionError:
        raise InputError(Problem(f"nested more than {MAX_DEPTH} levels deep", "<root>",
                                 where)) from None
    if len(nodes) != 1 or nodes[0] is None:
        raise InputError(Problem(f"expected exactly one YAML document, found {len(nodes)}",
                                 "<root>", where))
    root = nodes[0]
    _check_tags(root, where)
    if mapping and not isinstance(root, yaml.MappingNode):
        kind = "list" if isinstance(root, yaml.SequenceNode) else "scalar value"
        raise InputError(Problem(f"the document must be a mapping of fields, not a {kind}",
                                 "<root>", f"{where}:{root.start_mark.line + 1}"))
    builder = _Builder(where)
    try:
        data = builder.value(root, "")
    except yaml.YAMLError as exc:
        raise _yaml_error(exc, where, "cannot read value") from None
    except (ValueError, OverflowError) as exc:  # a scalar PyYAML cannot build (2001-02-30)
        raise InputError(Problem(f"cannot read value: {exc}", "<root>", where)) from None
    if builder.problems:
        raise InputError(builder.problems)
    return data, builder.lines


def read_yaml(path: str | Path, *, error: type[InputError] = InputError,
              max_bytes: int = MAX_FILE_BYTES) -> tuple[dict[str, Any], dict[str, int]]:
    """A user's YAML file as a plain mapping and the line of every field path (module
    docstring); every problem raises ``error``."""
    try:
        return parse_yaml(read_text(path, max_bytes=max_bytes), str(path))
    except InputError as err:
        raise error.of(err) from None


def parse_scalar(text: str, where: str) -> Any:
    """A value given on the command line (``--set hidden=[64,64]``), read as one YAML value."""
    if not text:
        return ""
    return parse_yaml(text, where, mapping=False)[0]


def _refuse_constant(token: str) -> float:
    raise ValueError(f"{token} is not a JSON number")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate key {key!r}")
        out[key] = value
    return out


def parse_json(text: str, where: str) -> Any:
    """Strict JSON: no ``NaN``/``Infinity`` tokens, no duplicate keys, at most ``MAX_DEPTH``
    levels deep."""
    try:
        data = json.loads(text, parse_constant=_refuse_constant,
                          object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as exc:
        raise InputError(Problem(f"not valid JSON ({exc.msg} at line {exc.lineno})",
                                 where=where)) from None
    except ValueError as exc:
        raise InputError(Problem(f"not valid JSON ({exc})", where=where)) from None
    except RecursionError:
        raise InputError(Problem(f"JSON nested more than {MAX_DEPTH} levels deep",
                                 where=where)) from None
    stack = [(data, 0)]
    while stack:
        value, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise InputError(Problem(f"JSON nested more than {MAX_DEPTH} levels deep",
                                     where=where))
        if isinstance(value, dict):
            stack += [(v, depth + 1) for v in value.values()]
        elif isinstance(value, list):
            stack += [(v, depth + 1) for v in value]
    return data


def read_json(path: str | Path, *, error: type[InputError] = InputError,
              max_bytes: int = MAX_JSON_BYTES) -> Any:
    """A JSON file (``parse_json``) of at most ``max_bytes``; every problem raises ``error``."""
    try:
        return parse_json(read_text(path, max_bytes=max_bytes), str(path))
    except InputError as err:
        raise error.of(err) from None


def to_json(data: Any, sort_keys: bool = False) -> str:
    """JSON text of ``data`` in the files' own style (indented, ending in a newline). Values that
    are not finite numbers (an undefined metric) are written as ``null``: ``NaN`` is not JSON."""
    return json.dumps(_finite_or_null(data), indent=2, allow_nan=False, sort_keys=sort_keys) + "\n"


def _finite_or_null(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_null(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_null(v) for v in value]
    if hasattr(value, "tolist") and callable(value.tolist):  # numpy arrays and scalars
        return _finite_or_null(value.tolist())
    return value
