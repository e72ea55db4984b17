"""MkDocs hooks for the documentation site (mkdocs.yml `hooks:`).

* The page docs/reference/cli.md holds the marker ``<!-- glpipe-cli-reference -->``; the build
  replaces it with ``glpipe.tools.cli_doc.cli_markdown()``, every command's ``--help`` from the
  argparse parser itself, so the command-line reference is never written by hand.
* A page in docs/ that mkdocs.yml's ``nav`` does not name is added to a last "More" section,
  so a page added without a nav entry is still reachable and never breaks ``--strict``.
"""
from __future__ import annotations

import sys
from pathlib import Path

from mkdocs.structure.nav import Section

CLI_MARKER = "<!-- glpipe-cli-reference -->"
ROOT = Path(__file__).resolve().parents[1]


def on_page_markdown(markdown, page, config, files):
    if CLI_MARKER not in markdown:
        return markdown
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from glpipe.tools.cli_doc import cli_markdown
    return markdown.replace(CLI_MARKER, cli_markdown())


def on_nav(nav, config, files):
    listed = {id(p) for p in nav.pages}
    extra = [f.page for f in files.documentation_pages()
             if f.page is not None and id(f.page) not in listed]
    if not extra:
        return nav
    extra.sort(key=lambda p: p.file.src_uri)
    more = Section("More", extra)
    for p in extra:
        p.parent = more
    nav.items.append(more)
    pages = nav.pages + extra
    for prev, page in zip(pages, pages[1:]):       # the footer's previous/next links
        prev.next_page, page.previous_page = page, prev
    nav.pages[:] = pages
    return nav
