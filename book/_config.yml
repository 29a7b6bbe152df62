# Jupyter Book 1 configuration of the SSPE-ours companion.
# Build with `make book` (or `python scripts/build_book.py`); both run
# `jupyter-book build book -W -n --keep-going --all`, so a failing cell or any warning fails the build.
# The book is built and read offline: nothing below may make a page load a resource from another host
# (scripts/build_book.py checks every built page and fails the build if one does).
title: "SSPE-ours: end-to-end 6DoF pose with local and global constraints"
author: The SSPE-ours companion authors
copyright: "2026"
# Pages not listed in _toc.yml (conf_notes.md, drafts) are not built.
only_build_toc_files: true

execute:
  # Every chapter is executed at every build; nothing is read from a cache of earlier runs.
  execute_notebooks: force
  # Seconds per cell. Chapters that train read result files instead (see conf_notes.md).
  timeout: 1800
  allow_errors: false
  run_in_temp: false

sphinx:
  config:
    # The extension list replaces Jupyter Book's default list, which also loads sphinx_thebe (its
    # inline script names an outside host) and intersphinx (downloads inventories). sphinx_comments
    # stays (Jupyter Book always sets its config) but loads nothing while html.comments is off.
    # sphinx-mathjax-offline (its module name has dashes) bundles MathJax 3.
    extensions:
      - sphinx_togglebutton
      - sphinx_copybutton
      - myst_nb
      - jupyter_book
      - sphinx_comments
      - sphinx_external_toc
      - sphinx_design
      - sphinx_book_theme
      - sphinx-mathjax-offline
      # book/_ext/sspe_notebooks.py: each chapter as an .ipynb to download (local_extensions below).
      - sspe_notebooks
      # The API reference (api.md): autodoc reads the docstrings, autosummary writes each module's
      # table of names, napoleon reads their Google-style sections (Args:, Returns:, Raises:), and
      # book/_ext/sspe_api.py drives them from each module's __all__. No intersphinx: nothing is fetched.
      - sphinx.ext.autodoc
      - sphinx.ext.autosummary
      - sphinx.ext.napoleon
      - sspe_api
      # Citations: {cite}`key` roles and the {bibliography} of references.md, from references.bib;
      # book/_ext/sspe_citations.py: "(Peng et al., 2019)" in round brackets.
      - sphinxcontrib.bibtex
      - sspe_citations
    # Signatures show parameter names and defaults but no annotations: the docstrings say what each
    # argument is (shapes, units), and annotations would name outside types (torch.Tensor,
    # numpy.ndarray) that, without intersphinx, nitpicky mode (-n) cannot resolve.
    autodoc_typehints: none
    autodoc_member_order: bysource
    # autosummary writes no stub pages into the source tree (the tables link to this page's entries).
    autosummary_generate: false
    # Napoleon renders types as text, not as cross-references (they name outside types too), and a
    # class's "Attributes:" as fields, not as entries that would duplicate autodoc's.
    napoleon_google_docstring: true
    napoleon_numpy_docstring: false
    napoleon_use_param: false
    napoleon_use_rtype: false
    napoleon_use_ivar: true
    # References to outside libraries in docstrings (:class:`torch.Tensor`) stay unlinked.
    nitpick_ignore_regex:
      - ["py:.*", "(torch|numpy|np|scipy|PIL|cv2|trimesh|moderngl|pathlib|collections|typing)(\\..*)?"]
    bibtex_reference_style: author_year_round
    # No require.js / widget manager from CDNs, even if an output carries widget state.
    nb_ipywidgets_js: {}
    # The traceback of a failing cell goes into the build log, not only into reports/*.err.log.
    nb_execution_show_tb: true
    html_show_copyright: false
    # No Python module index page (py-modindex.html, from the API page's autodoc): its collapse
    # icons have no alt text, and the API page lists the modules itself.
    html_domain_indices: false
    suppress_warnings: ["mystnb.unknown_mime_type"]

  local_extensions:
    sspe_notebooks: _ext
    sspe_api: _ext
    sspe_citations: _ext

# The works the book cites ({cite} roles; the list in references.md).
bibtex_bibfiles:
  - references.bib

html:
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  use_multitoc_numbering: true
  analytics: {}

launch_buttons:
  notebook_interface: classic
  binderhub_url: ""
  jupyterhub_url: ""
  colab_url: ""
  deepnote_url: ""
  thebe: false

parse:
  myst_enable_extensions:
    - dollarmath
    - amsmath
    - colon_fence
