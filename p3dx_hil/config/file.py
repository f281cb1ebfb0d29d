"""YAML config files read strictly: every error is one line naming file, key path, value and what is allowed.

A config is checked whole before anything moves. Use `load_yaml` to read a file, then a `Section`
per mapping to pull typed values out of it; `Section.done()` refuses keys nobody asked for.
"""

from __future__ import annotations

import math
import reprlib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import yaml


class MissingExtra(ImportError):
    """An optional part of the package whose dependencies are not installed; `str()` says how to install them."""


class ConfigError(ValueError):
    """A config that must not be used; `str()` is the one line shown to the user."""

    def __init__(self, source: str, key: str, found: Any, allowed: str) -> None:
        self.source, self.key, self.found, self.allowed = source, key, found, allowed
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: found {echo(found)}, allowed {allowed}")


ECHO_CHARS = 80  # an error line shows at most this much of the offending value
_echo = reprlib.Repr()
_echo.maxlevel, _echo.maxstring, _echo.maxother = 3, ECHO_CHARS, ECHO_CHARS
_echo.maxlist = _echo.maxtuple = _echo.maxdict = _echo.maxset = 8


def echo(value: Any) -> str:
    """repr() bounded in length and in the work it does (a value may be a YAML alias bomb)."""
    text = _echo.repr(value)
    return text if len(text) <= ECHO_CHARS else text[: ECHO_CHARS - 3] + "..."


MAX_ALIASES = 20  # configs need few if any; a "billion laughs" needs many


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with a budget of aliases, so a small file cannot expand into gigabytes."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self.aliases = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            self.aliases += 1
            if self.aliases > MAX_ALIASES:
                raise yaml.composer.ComposerError(
                    None, None, f"more than {MAX_ALIASES} aliases (*name)", self.peek_event().start_mark)
        return super().compose_node(parent, index)


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read one YAML mapping, or raise ConfigError naming the file (and line for syntax errors)."""
    source = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise ConfigError(source, "", "no such file", "a readable YAML file") from None
    except OSError as exc:
        raise ConfigError(source, "", exc.strerror or str(exc), "a readable YAML file") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        where = f"line {line}, byte offset {exc.start}"
        raise ConfigError(source, where, raw[exc.start : exc.end], "UTF-8 text") from None
    try:
        data = yaml.load(text, Loader=_Loader)  # a SafeLoader
    except yaml.reader.ReaderError as exc:  # a character YAML does not allow (NUL, most controls)
        raise ConfigError(source, f"character {exc.position}", chr(exc.character), "printable text") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ConfigError(source, where, problem, "valid YAML") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(source, "", type(data).__name__, "a mapping of keys at the top level")
    return data


_MISSING = object()


class Section:
    """A mapping inside a config file, read key by key with a check on each."""

    def __init__(self, data: Any, source: str, path: str = "") -> None:
        self.source, self.path = source, path
        if not isinstance(data, dict):
            raise ConfigError(source, path or "(top level)", data, "a mapping")
        self.data: dict[str, Any] = data
        self._seen: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, found: Any, allowed: str) -> ConfigError:
        return ConfigError(self.source, self.key(name), found, allowed)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self._seen.add(name)
        if name not in self.data:
            if default is _MISSING:
                raise self.error(name, "nothing (key missing)", "a value; this key is required")
            return default
        return self.data[name]

    def section(self, name: str, default: Any = _MISSING) -> Section:
        return Section(self.raw(name, default), self.source, self.key(name))

    def sections(self, name: str) -> list[Section]:
        items = self.raw(name)
        if not isinstance(items, list) or not items:
            raise self.error(name, items, "a non-empty list of mappings")
        return [Section(item, self.source, f"{self.key(name)}[{i}]") for i, item in enumerate(items)]

    def number(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        integer: bool = False,
    ) -> float:
        value = self.raw(name, default)
        kind = "an integer" if integer else "a number"
        ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok_type or not math.isfinite(value):
            raise self.error(name, value, kind + _range_text(lo, hi, lo_open))
        if (lo is not None and (value < lo or (lo_open and value == lo))) or (hi is not None and value > hi):
            raise self.error(name, value, kind + _range_text(lo, hi, lo_open))
        return int(value) if integer else float(value)

    def integer(self, name: str, default: Any = _MISSING, *, lo: int | None = None, hi: int | None = None) -> int:
        return int(self.number(name, default, lo=lo, hi=hi, integer=True))

    def boolean(self, name: str, default: Any = _MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.error(name, value, "true or false")
        return value

    def string(self, name: str, default: Any = _MISSING, *, choices: Iterable[str] | None = None) -> str:
        value = self.raw(name, default)
        options = list(choices) if choices is not None else None
        if not isinstance(value, str) or (options is not None and value not in options):
            allowed = "one of " + ", ".join(options) if options is not None else "a string"
            raise self.error(name, value, allowed)
        return value

    def vector(self, name: str, length: int, default: Any = _MISSING) -> tuple[float, ...]:
        value = self.raw(name, default)
        if (
            not isinstance(value, (list, tuple))
            or len(value) != length
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
        ):
            raise self.error(name, value, f"a list of {length} numbers")
        return tuple(float(v) for v in value)

    def done(self) -> None:
        """Refuse keys that no reader asked for (a typo must not be silently ignored)."""
        unknown = sorted(set(self.data) - self._seen)
        if unknown:
            known = ", ".join(sorted(self._seen)) or "none"
            raise self.error(unknown[0], self.data[unknown[0]], f"known keys only ({known})")


def _range_text(lo: float | None, hi: float | None, lo_open: bool) -> str:
    if lo is not None and hi is not None:
        return f" in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
    if lo is not None:
        return f" {'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f" <= {hi:g}"
    return ""


def choices_text(options: Sequence[str]) -> str:
    return "one of " + ", ".join(options)
