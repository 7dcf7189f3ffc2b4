"""A griffe extension: render the docstrings' Sphinx roles (``:func:`~pkg.mod.f```) as code.

The package's docstrings are Google style but name other objects with Sphinx roles, which
Markdown would print literally (``:func:`` followed by a code span). This turns each role into
plain inline code of its target, as Sphinx displays it: ``~`` keeps only the last component,
and a leading ``.`` of a relative target is dropped. It does not make links, so a target that
moves with a module never breaks the strict build.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|data|attr|exc|obj|const|type):`(~?)\.?([^`]+)`")


def render_roles(text: str) -> str:
    """``text`` with every Sphinx cross-reference role replaced by inline code of its target."""
    return ROLE.sub(lambda m: f"`{m.group(2).rsplit('.', 1)[-1] if m.group(1) else m.group(2)}`", text)


class SphinxRoles(griffe.Extension):
    """Rewrite each object's docstring as it is loaded (before mkdocstrings parses it)."""

    def on_instance(self, *, obj: griffe.Object, **kwargs: Any) -> None:  # noqa: D102 - griffe's hook
        if obj.docstring is not None:
            obj.docstring.value = render_roles(obj.docstring.value)
