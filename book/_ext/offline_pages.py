"""Sphinx extension: no CDN reference and no script error in the built pages.

Jupyter Book 1 always loads sphinx-thebe, which writes
``const THEBE_JS_URL = "https://unpkg.com/thebe@..."`` into every page, and
writes it twice: the second ``const`` is a SyntaxError in every page's console.
The book has no Thebe button (``launch_buttons.thebe: false`` in _config.yml),
so while that stays off, this drops sphinx-thebe's two scripts from the pages.
tests/test_browser.py checks the built site for CDN references and console errors.
"""

from __future__ import annotations

from typing import Any


def _is_thebe(js: Any) -> bool:
    filename = str(getattr(js, "filename", "") or "")
    body = str(getattr(js, "attributes", {}).get("body", ""))
    return filename.endswith("sphinx-thebe.js") or "THEBE_JS_URL" in body


def _drop_thebe_scripts(app, pagename, templatename, context, doctree) -> None:
    if app.config.html_theme_options.get("launch_buttons", {}).get("thebe"):
        return
    scripts = context.get("script_files")
    if scripts:
        context["script_files"] = [js for js in scripts if not _is_thebe(js)]


def setup(app) -> dict[str, Any]:
    # After the themes (priority 500) have filled script_files for the page.
    app.connect("html-page-context", _drop_thebe_scripts, priority=900)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
