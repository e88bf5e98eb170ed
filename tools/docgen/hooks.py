"""MkDocs hook: the reference and results pages, generated from the code and from the
stored benchmark JSON at every build (`make docs`, `mkdocs serve`), never committed.

Generated at build time rather than committed because the code they describe changes on
every branch: a committed copy would be stale after each merge, and a build-time page
cannot be.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import reference  # noqa: E402
import results  # noqa: E402


def generated_pages() -> dict[str, str]:
    return {**reference.pages(), **results.pages()}


def on_files(files: Any, config: Any) -> Any:
    from mkdocs.structure.files import File

    for uri, text in generated_pages().items():
        if files.get_file_from_path(uri) is not None:
            files.remove(files.get_file_from_path(uri))
        files.append(File.generated(config, uri, content=text))
    return files
