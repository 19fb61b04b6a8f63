"""Sphinx configuration of the manual (``make docs``; docs/index.md, "How this manual is built").

Built offline with warnings as errors: no intersphinx (this project's machines reach only the
package index), the Markdown pages through myst-parser, the API reference from the numpydoc
docstrings through autodoc.
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

project = "wsn-ugv"
author = "the wsn-ugv authors"
copyright = "the wsn-ugv authors, MIT licence"

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "numpydoc",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
# docs/tune/ holds a tuner's raw output (tune.md, pareto.csv, limit-*.md) that results.md
# cites as files; they are data, not pages.
exclude_patterns = ["tune/*.md", "_build"]

# Links to a heading of another page (`design.md#threat-model`) are checked: a missing
# anchor is a warning, and so an error in make docs.
myst_heading_anchors = 3

autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the numpydoc Parameters sections give the types
autodoc_default_options = {"members": True, "show-inheritance": True}
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

html_theme = "alabaster"
html_title = "wsn-ugv"
html_static_path: list[str] = []
