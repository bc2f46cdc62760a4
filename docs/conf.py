"""Sphinx configuration of the fenicsfiber manual (`make docs`).

Sphinx, not MkDocs: the API reference is generated from the package's docstrings
(autodoc), whose ``literal`` markup is reStructuredText already; code-object references
are checked (nitpicky), and the scene reference and the demo tables are produced by a
small extension (``_ext/fenicsfiber_docs.py``) from the schema and from real runs.
Markdown pages through MyST.  The build treats every warning as an error.
"""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))

project = "fenicsfiber"
author = "the fenicsfiber developers"
extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.mathjax", "fenicsfiber_docs"]
source_suffix = {".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "_ext"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
nitpicky = True
# numpy's and the standard library's types in signatures: no inventories offline
autodoc_typehints = "none"
# dataclass fields keep their annotations: numpy's arrays have no inventory offline
nitpick_ignore = [("py:class", "numpy.ndarray"), ("py:class", "np.ndarray")]
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "undoc-members": False}
html_theme = "alabaster"
html_title = "fenicsfiber"
