"""Sphinx extension: no launch button that leads nowhere.

The Binder and Colab buttons on each notebook page are built from the one
setting ``repository.url`` in _config.yml. Until the repository is published
that URL is a placeholder (its owner is ``OWNER``), and both buttons would open
a page that does not exist, so while it is, this leaves them out. The download
button is not a launch button and stays. tests/test_browser.py checks that no
page links to the placeholder.
"""

from __future__ import annotations

from typing import Any
from urllib.parse import urlparse

PLACEHOLDER_OWNER = "OWNER"
LAUNCHERS = ("binderhub_url", "colab_url", "jupyterhub_url", "jupyterlite_url")


def is_placeholder(url: str | None) -> bool:
    """Whether ``url`` names no real repository: empty, or owned by ``OWNER``."""
    parts = [p for p in urlparse(url or "").path.split("/") if p]
    return len(parts) < 2 or parts[0] == PLACEHOLDER_OWNER


def _drop_launchers_while_placeholder(app, config) -> None:
    options = config.html_theme_options
    if not is_placeholder(options.get("repository_url")):
        return
    buttons = dict(options.get("launch_buttons") or {})
    for key in LAUNCHERS:
        buttons.pop(key, None)
    options["launch_buttons"] = buttons


def setup(app) -> dict[str, Any]:
    app.connect("config-inited", _drop_launchers_while_placeholder)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
