"""Reading the YAML files users hand us (suites, submissions, the realism weights): always
``yaml.safe_load`` — data only, no tags that build objects — and one-line errors naming the file
and the field, so the CLI can exit 2 without a traceback."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml


def read_mapping(path: Path, *, known: Iterable[str], required: Iterable[str] = (),
                 error: type[ValueError] = ValueError) -> dict[str, Any]:
    """The file's top-level mapping, with every ``required`` key and no key outside ``known``."""
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise error(f"{path}: not valid YAML (not UTF-8 text)") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark else ""
        raise error(f"{path}{line}: not valid YAML") from None
    if not isinstance(data, dict):
        raise error(f"{path}: <root>: expected a mapping, got {type(data).__name__}")
    for key in required:
        if key not in data:
            raise error(f"{path}: {key}: missing")
    known = sorted(known)
    unknown = sorted(str(k) for k in data if k not in known)
    if unknown:
        raise error(f"{path}: {unknown[0]}: unknown field (known: {', '.join(known)})")
    return data
