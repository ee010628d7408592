# Jupyter Book 1.x configuration (jupyter-book>=1.0.4.post1,<2: 2.x cannot build offline).
# Reference: https://jupyterbook.org/en/stable/customize/config.html

title: "pandalab: the Franka Emika Panda, from model to adaptive pick and place"
author: the pandalab authors
copyright: "the pandalab authors"
logo: ""
only_build_toc_files: false
# (also applied to the files copied from _extra: keep its git bookkeeping off the site)
exclude_patterns: [_build, _extra, "**/.ipynb_checkpoints", .gitignore, "**/.gitkeep"]

# Execution. Every notebook is stored without outputs and executed at build time.
# `make book` uses the cache (a notebook re-runs when its code cells change;
# `make book EXECUTE=force` re-runs them all, e.g. after editing pandalab/).
# `make test` executes every notebook with nbmake and then builds the HTML from
# those executed copies with execution off and -W (see the Makefile).
execute:
  execute_notebooks: cache
  timeout: 600            # seconds per cell
  allow_errors: false     # a raising cell stops the notebook...
  raise_on_error: true    # ...and fails the build
  run_in_temp: false      # cwd is the notebook's folder (replays go to ../_extra/replays)
  stderr_output: show

parse:
  myst_enable_extensions:
    - amsmath
    - colon_fence
    - deflist
    - dollarmath
    - linkify
    - substitution

bibtex_bibfiles:
  - references.bib

html:
  home_page_in_navbar: true
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  extra_footer: ""

# Launch buttons (Binder, Colab, Thebe) are off until the book is hosted.
launch_buttons:
  notebook_interface: jupyterlab
  binderhub_url: ""
  jupyterhub_url: ""
  colab_url: ""
  thebe: false

# Placeholder until the repository is published; no button links to it yet.
repository:
  url: https://github.com/OWNER/pandalab  # placeholder
  path_to_book: book
  branch: main

sphinx:
  extra_extensions:
    - sphinx.ext.autodoc
    - sphinx.ext.napoleon
    - sphinx.ext.viewcode
  config:
    # A notebook that raises fails the build (default: only a warning).
    nb_execution_raise_on_error: true
    # Copied as is to the site root: meshcat replays (replays/) written by the
    # notebooks, and MathJax 3 (mathjax/) that `make book` copies from npm.
    # Not _static/: Sphinx would inject every .js file there as a script tag.
    html_extra_path: ["_extra"]
    # Sphinx joins a relative mathjax_path to _static/, and writes it relative
    # to each page: _static/../mathjax/ is <site root>/mathjax/ from every page.
    mathjax_path: ../mathjax/tex-chtml.js
    autodoc_member_order: bysource
    autodoc_typehints: description
    napoleon_google_docstring: false
    napoleon_numpy_docstring: true
    myst_heading_anchors: 3
