"""Sphinx configuration of the sb3-diffrep documentation (``python -m sphinx -W -b html docs docs/_build/html``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, os.path.abspath(".."))  # autodoc imports this checkout's sb3_diffrep

project = "sb3-diffrep"
author = "sb3-diffrep contributors"
copyright = "2026, sb3-diffrep contributors"
# The package's one version (the wheel's too, by [tool.setuptools.dynamic] in pyproject.toml); sphinx-rtd-theme 3 shows
# no version in the sidebar, so the site shows it in every page's title (html_title) and on the front page (|release|).
release = version = (Path(__file__).resolve().parents[1] / "sb3_diffrep" / "version.txt").read_text().strip()

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
# The benchmark results (docs/results/<campaign>/: CSV, JSON, the generated summaries and figures) are data, not
# pages: the results pages (docs/results/*.md) include their generated tables and show their figures.
exclude_patterns = ["_build", "results/*/**"]

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-diffrep {release}"
html_static_path = ["_static"]
html_css_files = ["custom.css"]  # wrapped table cells and a wider content area (the results pages)

autodoc_member_order = "bysource"
autodoc_typehints = "description"
# Each object is documented in the module that defines it (not again where a package re-exports it).
autodoc_default_options = {"members": True, "show-inheritance": True, "ignore-module-all": True}
autosummary_generate = True
autosummary_imported_members = False

# The projects our API builds on; their names in signatures and docstrings link to their documentation. Offline
# builds (CI here reaches PyPI only; the tests build with SB3_DIFFREP_DOCS_OFFLINE=1) leave the inventories out.
intersphinx_mapping = (
    {}
    if os.environ.get("SB3_DIFFREP_DOCS_OFFLINE")
    else {
        "python": ("https://docs.python.org/3", None),
        "stable_baselines3": ("https://stable-baselines3.readthedocs.io/en/master/", None),
        "sb3_contrib": ("https://sb3-contrib.readthedocs.io/en/master/", None),
        "gymnasium": ("https://gymnasium.farama.org/", None),
        "torch": ("https://docs.pytorch.org/docs/stable/", None),
    }
)
intersphinx_timeout = 5
# Links of the markdown pages to files outside the site (the results' CSVs, scripts) are not cross-references.
suppress_warnings = ["myst.xref_missing", "myst.header"]

myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3
