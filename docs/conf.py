"""Sphinx configuration of the documentation site (`make docs` -> docs/_build/html/index.html).

The site's source folder is the repository root, not docs/: `sphinx-build -c docs . docs/_build/html`.
That way every relative link in README.md and docs/*.md (`../results/tables.md`, `../lego/experiments/plan.py`,
`results/figures/query_count.png`) is the same path on GitHub and in the built site, and the executed tutorials
(results/tutorials/0*.ipynb) are pages of the site without being copied. `include_patterns` names the pages;
every other file a page links to (a .py, the Snakefile, a figure) is copied into the site by Sphinx.

The notebooks are rendered with the outputs they were committed with (myst-nb, `nb_execution_mode = "off"`):
building the site never runs a notebook.

The site reads offline: MathJax 3 is served from the build (`sphinx-mathjax-offline` copies it into
`_static/mathjax/`), and myst-nb adds no widget scripts from a CDN (`nb_ipywidgets_js = {}`; the executed
tutorials' widgets need a live kernel anyway). tests/test_docs_site.py checks that no built page loads a remote
script.
"""

project = "lego"
author = "the lego authors"
copyright = "the lego authors (MIT licence)"

extensions = ["myst_nb", "sphinx-mathjax-offline"]  # the second sets mathjax_path to its copy
root_doc = "docs/index"

# the pages of the site: everything else under the repository root is not a page
include_patterns = [
    "README.md",
    "docs/*.md",
    "results/tutorials/0*.ipynb",
    "results/tables.md",
    "results/confirmation.md",
    "results/decoding_patches.md",
    "results/RUN_RECORD.md",
    "results/TUNING.md",
    "data/README.md",
    "benchmarks/README.md",
    "scripts/slurm-local.md",
    "lego/experiments/paper_tables/README.md",
]
# folders Sphinx need not walk (large, generated, or with no page in them)
exclude_patterns = [
    ".*", "**/.*", "docs/_build", "data/*/**", "runs", "build", "benchmarks/.venv-*", "notebooks",
    "tests", "workflow", "results/*/*/**",
]

nb_execution_mode = "off"  # render the stored outputs; never execute a notebook while building
nb_merge_streams = True  # a cell's stdout as one block, not one block per write
myst_heading_anchors = 3  # `page.md#a-heading` links, slugged as GitHub does
myst_enable_extensions = ["dollarmath"]
nb_ipywidgets_js = {}  # no require.js / widget manager from a CDN: the site loads no remote script

html_theme = "pydata_sphinx_theme"
html_title = "lego: LegoFormer, reproduced"
html_extra_path = ["_extra"]  # index.html at the site's root, which forwards to docs/index.html
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "header_links_before_dropdown": 8,
}
html_sidebars = {"**": []}  # no section sidebar: the top bar and the page's own contents are the navigation
html_show_sourcelink = False
html_copy_source = False  # the sources are in the repository; the site need not hold a second copy
