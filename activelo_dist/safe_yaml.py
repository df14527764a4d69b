"""YAML for config files and ``--set`` values, loaded so that a hostile file cannot hurt.

- aliases (``*name``) are refused: a "billion laughs" file of nested aliases would otherwise take
  gigabytes (or abort the process) before any key is checked; configs never need them;
- a key given twice in one mapping is refused (YAML's last-one-wins would silently drop the first);
- an integer of more than ``MAX_INT_DIGITS`` digits is refused with its line (Python's own
  int-string limit would raise from deep inside the parser).

``load(text, source)`` returns the data or raises ConfigError naming ``source`` and the line.
"""

from __future__ import annotations

import yaml

from activelo_dist.errors import ConfigError

MAX_INT_DIGITS = 30


class _Refused(Exception):
    def __init__(self, text: str, mark=None):
        super().__init__(text)
        self.line = mark.line + 1 if mark is not None else None


class _Loader(yaml.SafeLoader):
    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            ev = self.peek_event()
            raise _Refused(f"alias *{ev.anchor} refused (aliases are not allowed in config files)", ev.start_mark)
        return super().compose_node(parent, index)

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.get(key)
            except TypeError:  # unhashable key: SafeLoader reports it
                break
            if first is not None:
                raise _Refused(f"key {key!r} given twice (first on line {first}); keep one", key_node.start_mark)
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node):
        digits = sum(c.isdigit() for c in str(node.value))
        if digits > MAX_INT_DIGITS:
            raise _Refused(f"integer of {digits} digits refused (at most {MAX_INT_DIGITS})", node.start_mark)
        return super().construct_yaml_int(node)


_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)


def load(text: str, source: str):
    """The YAML ``text`` (of ``source``, for messages) as Python data; ConfigError on anything refused."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506  (_Loader is a SafeLoader)
    except _Refused as exc:
        where = f" line {exc.line}" if exc.line else ""
        raise ConfigError(f"{source}:{where} {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{source}: not valid YAML: {' '.join(str(exc).split())}") from None
    except (ValueError, RecursionError) as exc:  # a number the parser cannot build, nesting too deep
        raise ConfigError(f"{source}: value refused ({' '.join(str(exc).split())[:200]})") from None
