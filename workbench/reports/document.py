"""Compatibility alias: the document model moved to :mod:`workbench.document` (below every layer that renders)."""

from __future__ import annotations

from workbench.document import (
    CSS,
    Block,
    Bullets,
    Code,
    Document,
    Image,
    Link,
    Para,
    Section,
    Table,
    html_page,
    md_table,
    to_html,
    to_markdown,
)

__all__ = ["CSS", "Block", "Bullets", "Code", "Document", "Image", "Link", "Para", "Section", "Table", "html_page",
           "md_table", "to_html", "to_markdown"]
