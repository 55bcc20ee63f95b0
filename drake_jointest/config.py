"""Loading dataclass configs from YAML with Drake's ``yaml_load_typed``, plus validation.

Convention: every config dataclass may define ``validate(self, prefix: str) -> None`` that
raises :class:`~drake_jointest.validation.ConfigError` naming ``prefix + ".field"``.
:func:`load_config` calls it after loading, so a bad file never reaches a simulation.

Before ``yaml_load_typed`` sees a document, :func:`load_config` reads it once with a safe
YAML loader and checks it against the schema itself: ``yaml_load_typed`` reports a syntax
error as a PyYAML traceback, keeps the last of two equal keys silently, and reports a wrong
type without naming the field ("'int' object is not iterable"). Every such case here is one
ConfigError naming the file, the line and the dotted field.
"""

from __future__ import annotations

import collections.abc
import copy
import dataclasses
import os
import re
import types
import typing
from pathlib import Path
from typing import Any, Sequence, TypeVar

import numpy as np
import yaml
from pydrake.common import yaml as _pydrake_yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from drake_jointest.validation import ConfigError

T = TypeVar("T")

#: A config file larger than this is refused before it is read (no config comes near it).
MAX_CONFIG_BYTES = 16 * 2**20

#: The YAML core tags a config may use (``!!str 3`` and the like); any other ``!!`` tag
#: (``!!python/object/apply:...``) is refused. A local tag ``!Name`` selects a variant of a
#: ``Union`` field, as ``yaml_load_typed`` reads it.
_CORE_TAGS = frozenset(f"tag:yaml.org,2002:{name}" for name in (
    "null", "bool", "int", "float", "str", "seq", "map", "merge"))
_LOCAL_TAG = re.compile(r"![A-Za-z_][A-Za-z0-9_]*\Z")


def validate_config(config: Any, prefix: str = "") -> None:
    """Calls ``validate(prefix)`` on ``config`` and, recursively, on nested dataclasses that
    the config's own ``validate`` does not cover."""
    if hasattr(config, "validate"):
        config.validate(prefix)
        return
    if dataclasses.is_dataclass(config):
        for f in dataclasses.fields(config):
            value = getattr(config, f.name)
            if dataclasses.is_dataclass(value):
                validate_config(value, f"{prefix}.{f.name}" if prefix else f.name)


def _line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def _check_nodes(node: yaml.Node, where: str, depth: int = 0) -> None:
    """Refuses tags outside :data:`_CORE_TAGS` and duplicate keys in the composed document
    (before anything is constructed), naming the line(s)."""
    # An iterative walk would do too; configs are a few levels deep, so a depth cap is the
    # simpler guard against a "[[[[..." document exhausting the stack.
    if depth > 64:
        raise ConfigError(f"{where}: line {_line(node)}: nested more than 64 levels deep")
    tag = node.tag or ""
    if tag not in _CORE_TAGS and not _LOCAL_TAG.match(tag):
        shown = tag.replace("tag:yaml.org,2002:", "!!", 1)
        raise ConfigError(f"{where}: line {_line(node)}: YAML tag {shown!r} is not allowed in a "
                          "config (only plain values, lists and mappings)")
    if isinstance(node, yaml.MappingNode):
        seen: dict[Any, int] = {}
        for key, value in node.value:
            if isinstance(key, yaml.ScalarNode) and key.tag != "tag:yaml.org,2002:merge":
                if key.value in seen:
                    raise ConfigError(
                        f"{where}: key {key.value!r} appears twice in one mapping, on line "
                        f"{seen[key.value]} and on line {_line(key)}; keep one")
                seen[key.value] = _line(key)
            _check_nodes(key, where, depth + 1)
            _check_nodes(value, where, depth + 1)
    elif isinstance(node, yaml.SequenceNode):
        for item in node.value:
            _check_nodes(item, where, depth + 1)


# libyaml's parser where PyYAML was built with it: the pure-Python one took 0.1-0.15 s of a
# fresh `simulate` composing the scenario's four documents.
_SafeLoaderBase = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Loader(_SafeLoaderBase):
    """SafeLoader that reads a local tag ``!Name`` on a mapping as ``yaml_load_typed`` does
    (the mapping plus ``_tag``); other tags never get here (:func:`_check_nodes`)."""


def _construct_tagged(loader: _Loader, tag: str, node: yaml.Node) -> Any:
    if not isinstance(node, yaml.MappingNode):
        raise ConfigError(f"line {_line(node)}: tag !{tag} must mark a mapping")
    result = loader.construct_mapping(node)
    result["_tag"] = "!" + tag
    return result


_Loader.add_multi_constructor("!", _construct_tagged)


def _yaml_problem(e: yaml.YAMLError) -> str:
    """One line from a PyYAML error: what, where (line, column), and where the construct it
    is in began (an unclosed bracket is only noticed at the end of the file)."""
    if isinstance(e, yaml.reader.ReaderError):
        return f"character {e.character!r} at position {e.position} is not allowed in YAML"
    mark = getattr(e, "problem_mark", None)
    problem = getattr(e, "problem", None) or str(e)
    context = getattr(e, "context", None)
    context_mark = getattr(e, "context_mark", None)
    text = f"line {mark.line + 1}, column {mark.column + 1}: {problem}" if mark else problem
    if context:
        text += f" ({context}"
        if context_mark is not None and (mark is None or context_mark.line != mark.line):
            text += f" that starts on line {context_mark.line + 1}"
        text += ")"
    return text


def parse_yaml(text: str, *, where: str) -> Any:
    """The plain data of the single YAML document ``text`` (dicts, lists, scalars), refusing
    syntax errors, more than one document, disallowed tags and duplicate keys in one
    ConfigError line that starts with ``where``. An empty document is None."""
    loader = None
    try:
        loader = _Loader(text)  # reads the first characters: may raise a ReaderError
        node = loader.get_single_node()
        if node is None:
            return None
        _check_nodes(node, where)
        return loader.construct_document(node)
    except yaml.YAMLError as e:
        raise ConfigError(f"{where}: not valid YAML: {_yaml_problem(e)}") from None
    except RecursionError:
        raise ConfigError(f"{where}: nested too deeply to be a config") from None
    finally:
        if loader is not None:
            loader.dispose()


def _type_name(schema: Any) -> str:
    if schema is float:
        return "a number"
    if schema is int:
        return "an integer"
    if schema is bool:
        return "true or false"
    if schema is str:
        return "a string"
    if dataclasses.is_dataclass(schema):
        return "a mapping"
    origin = typing.get_origin(schema)
    if origin in (list, typing.List) or schema is np.ndarray:
        return "a list"
    if origin in (dict, collections.abc.Mapping):
        return "a mapping"
    return str(schema)


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _field_types(schema: type) -> dict[str, Any]:
    """The dataclass fields of ``schema`` and their types (ClassVars are no fields)."""
    names = [f.name for f in dataclasses.fields(schema)]
    try:
        hints = typing.get_type_hints(schema)
    except Exception:  # an unresolvable annotation: yaml_load_typed will say what it can
        return {f.name: f.type for f in dataclasses.fields(schema)}
    return {name: hints[name] for name in names}


class UnknownFieldError(ConfigError):
    """A key that is no field of its dataclass: ``path`` (dotted) and ``key``, its last part."""

    def __init__(self, message: str, *, path: str, key: str) -> None:
        super().__init__(message)
        self.path = path
        self.key = key


def _top_level_hint(schema: Any, document: Any, e: UnknownFieldError) -> str:
    """For a nested key that is a field of the root schema only (``rough.model``): where it
    belongs. Such a setting is named once, at the top, so that the stages cannot disagree."""
    if "." not in e.path or not dataclasses.is_dataclass(schema) \
            or e.key not in _field_types(schema):
        return ""
    value: Any = document
    for part in e.path.split("."):
        value = value.get(part) if isinstance(value, dict) else None
    example = f" ({e.key}: {value})" if isinstance(value, (str, int, float)) else ""
    return f"; the {e.key} is named once, in the top-level {e.key!r} field{example}"


def check_against_schema(data: Any, schema: Any, field: str) -> None:
    """Raises ConfigError naming the dotted ``field`` and the value where ``data`` (plain
    YAML data) does not fit ``schema`` as ``yaml_load_typed`` would read it: unknown keys,
    a scalar where a list or mapping belongs (and the reverse), a string that is no number."""
    name = field or "the document"
    origin = typing.get_origin(schema)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(schema)
        if data is None and type(None) in options:
            return
        non_none = [o for o in options if o is not type(None)]
        if len(non_none) == 1:
            check_against_schema(data, non_none[0], field)
        return  # a real variant: yaml_load_typed picks the type from the tag
    if schema in (float, int):
        if isinstance(data, bool) or not isinstance(data, (int, float, str)):
            raise ConfigError(f"{name} must be {_type_name(schema)}, got {_shown(data)}")
        if isinstance(data, float) and schema is int and not data.is_integer():
            raise ConfigError(f"{name} must be an integer, got {_shown(data)}")
        if isinstance(data, str):
            try:
                schema(data)
            except ValueError:
                raise ConfigError(f"{name} must be {_type_name(schema)}, got "
                                  f"{_shown(data)}") from None
        return
    if schema is bool:
        if not isinstance(data, bool) and data not in ("true", "false"):
            raise ConfigError(f"{name} must be true or false, got {_shown(data)}")
        return
    if schema is str:
        if not isinstance(data, str):
            raise ConfigError(f"{name} must be a string, got {_shown(data)}"
                              + (" (quote it)" if isinstance(data, (int, float)) else ""))
        return
    if schema is Path:
        if not isinstance(data, str):
            raise ConfigError(f"{name} must be a path (a string), got {_shown(data)}")
        return
    if schema is np.ndarray:
        schema = list[float]
        origin = list
    if origin in (list, typing.List):
        if not isinstance(data, list):
            raise ConfigError(f"{name} must be a list, got {_shown(data)}")
        (item,) = typing.get_args(schema) or (Any,)
        for i, value in enumerate(data):
            check_against_schema(value, item, f"{name}[{i}]")
        return
    if origin in (dict, collections.abc.Mapping):
        if not isinstance(data, dict):
            raise ConfigError(f"{name} must be a mapping, got {_shown(data)}")
        _, item = typing.get_args(schema) or (str, Any)
        for key, value in data.items():
            if not isinstance(key, str):
                raise ConfigError(f"{name}: key {_shown(key)} must be a string")
            check_against_schema(value, item, f"{field}.{key}" if field else key)
        return
    if dataclasses.is_dataclass(schema):
        if not isinstance(data, dict):
            raise ConfigError(f"{name} must be a mapping of field: value, got {_shown(data)}")
        types_ = _field_types(schema)
        for key, value in data.items():
            if key == "_tag":
                continue
            if key not in types_:
                known = ", ".join(types_)
                path = f"{field}.{key}" if field else str(key)
                raise UnknownFieldError(f"{path}: unknown field of {schema.__name__} (its "
                                        f"fields: {known})", path=path, key=str(key))
            check_against_schema(value, types_[key], f"{field}.{key}" if field else str(key))
        return
    # Any other type: yaml_load_typed decides.


def shipped_or_file(name_or_file: str | os.PathLike, *, folder: Path,
                    names: Sequence[str], kind: str) -> Path:
    """The shipped ``folder/NAME.yaml`` for a name of ``names``, else ``name_or_file`` as a
    path; ConfigError for a text that is neither a shipped name nor a YAML file (``kind``:
    what it names, "scenario", "sweep spec")."""
    text = str(name_or_file)
    if text in names:
        return folder / f"{text}.yaml"
    if not text.endswith((".yaml", ".yml")) and not Path(text).exists():
        raise ConfigError(f"{kind} {text!r} is neither a shipped {kind} ({', '.join(names)}) "
                          f"nor a YAML file")
    return Path(name_or_file)


def config_kind(schema: Any) -> str:
    """What a file of ``schema`` is called in messages: its ``CONFIG_KIND`` class
    attribute (``"scenario"``, ``"column map"``, ...), else "config"."""
    return getattr(schema, "CONFIG_KIND", "config")


def _read_config_text(filename: str | os.PathLike, *, kind: str = "config") -> str:
    path = Path(filename)
    if path.is_dir():
        raise ConfigError(f"{kind} file {path} is a folder, expected a YAML file")
    if not path.exists():
        raise FileNotFoundError(f"{kind} file {path} does not exist")
    if not path.is_file():
        raise ConfigError(f"{kind} file {path} is not a regular file")
    size = path.stat().st_size
    if size > MAX_CONFIG_BYTES:
        raise ConfigError(f"{kind} file {path} is {size} bytes, more than the "
                          f"{MAX_CONFIG_BYTES} a config may have")
    raw = path.read_bytes()
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{kind} file {path}: byte {e.start} (0x{raw[e.start]:02x}) is not "
                          "UTF-8 text; is it a YAML file?") from None


def load_config(schema: type[T], *, filename: str | os.PathLike | None = None,
                data: str | None = None, defaults: T | None = None) -> T:
    """Loads ``schema`` from a YAML file or string, rejecting unknown keys, then validates.

    Raises ConfigError (starting with the file name) for a syntax error, a disallowed tag, a
    duplicate key (both lines), an empty document, unknown keys, wrong types or invalid
    values (each naming the dotted field and the value); FileNotFoundError for a missing
    file. An empty document is refused rather than read as all defaults: a config file that
    lost its content by accident should not silently run the defaults (``{}`` means "all
    defaults").
    """
    if (filename is None) == (data is None):
        raise TypeError("give exactly one of filename= or data=")
    where = str(filename) if filename is not None else "<yaml string>"
    text = (_read_config_text(filename, kind=config_kind(schema)) if filename is not None
            else data)
    document = parse_yaml(text, where=where)
    if document is None:
        raise ConfigError(f"{where} is empty (no YAML document): write the settings to change, "
                          "or {} for all defaults")
    if isinstance(document, dict):
        # yaml_load_typed drops top-level keys starting with "_" (YAML anchors' templates).
        document = {k: v for k, v in document.items()
                    if not (isinstance(k, str) and k.startswith("_"))}
    try:
        check_against_schema(document, schema, "")
    except UnknownFieldError as e:
        raise ConfigError(f"{where}: {e}{_top_level_hint(schema, document, e)}") from None
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
    try:
        config = _load_typed(schema, document=document, text=text, defaults=defaults)
    except (RuntimeError, ValueError, TypeError, AssertionError, NotImplementedError,
            yaml.YAMLError) as e:
        raise ConfigError(f"{where}: {e}") from None
    try:
        validate_config(config)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
    except (TypeError, ValueError, IndexError, KeyError) as e:
        # A validate() that trips over a value it did not expect (a ragged matrix, say).
        raise ConfigError(f"{where}: invalid value ({type(e).__name__}: {e})") from None
    return config


def _load_typed(schema: type[T], *, document: Any, text: str, defaults: T | None) -> T:
    """``yaml_load_typed(data=text, schema=schema, defaults=defaults)``, merging the document
    already parsed (by libyaml) with the merge step yaml_load_typed itself ends with, where
    this pydrake has it: its own parse is pure-Python PyYAML, 15-20 ms per document of a
    fresh command's scenario. tests/test_config_loading.py checks both give equal configs for
    every shipped YAML file."""
    merge = getattr(_pydrake_yaml, "_merge_yaml_dict_into_target", None)
    options = getattr(_pydrake_yaml, "_LoadYamlOptions", None)
    if merge is None or options is None or not isinstance(document, collections.abc.Mapping):
        kwargs: dict[str, Any] = {} if defaults is None else {"defaults": defaults}
        return yaml_load_typed(data=text, schema=schema, **kwargs)
    result = copy.deepcopy(defaults) if defaults is not None else schema()
    # yaml_load_typed's defaults (pydrake 1.51).
    merge(options=options(allow_yaml_with_no_schema=False, allow_schema_with_no_yaml=True,
                          retain_map_defaults=True),
          yaml_dict=document, target=result, target_schema=schema)
    return result


def dump_config(config: Any) -> str:
    """Serializes a config dataclass to YAML (for log metadata and reproducibility)."""
    return yaml_dump_typed(config)
