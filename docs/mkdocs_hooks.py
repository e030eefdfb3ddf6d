"""mkdocs hook (mkdocs.yml ``hooks:``): the docstrings' Sphinx roles, shown plainly.

fbtrack's docstrings cross-reference with Sphinx roles (``:func:`fbtrack.sync.sync_experiment```),
which Markdown renders as the role's name followed by the code; the page keeps only the code.
"""

from __future__ import annotations

import re

_ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|data|attr|obj|exc|const|ref):(?=<code>)")


def on_page_content(html: str, **_: object) -> str:
    return _ROLE.sub("", html)
