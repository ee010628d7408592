# Jupyter Book 1.x configuration (jupyter-book>=1.0.4.post1,<2: 2.x cannot build offline).
# Reference: https://jupyterbook.org/en/stable/customize/config.html

title: "pandalab: the Franka Emika Panda, from model to adaptive pick and place"
author: the pandalab authors
copyright: "the pandalab authors"
logo: ""
only_build_toc_files: false
# (also applied to the files copied from _extra: keep its git bookkeeping off the site)
exclude_patterns: [_build, _extra, _ext, "**/.ipynb_checkpoints", .gitignore, "**/.gitkeep"]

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

# Launch buttons on every notebook page: Binder builds environment.yml (at the
# repository root, CPU build of torch), Colab opens the notebook from the
# repository, whose first cell installs pandalab there. While repository.url
# below is the placeholder, book/_ext/launch_links.py leaves both buttons out. Thebe stays off: book/_ext/offline_pages.py
# then removes its CDN script from the pages.
launch_buttons:
  notebook_interface: jupyterlab
  binderhub_url: https://mybinder.org
  colab_url: https://colab.research.google.com
  jupyterhub_url: ""
  thebe: false

# PLACEHOLDER: the one place that names the repository. Binder and Colab
# links are built from it, and shown once OWNER is replaced by the real owner.
repository:
  url: https://github.com/OWNER/pandalab  # PLACEHOLDER
  path_to_book: book
  branch: main

sphinx:
  # Merge `config` below into Jupyter Book's Sphinx settings (the theme options
  # that it derives from this file stay) instead of replacing them key by key.
  recursive_update: true
  local_extensions:
    offline_pages: _ext   # no CDN script, no console error (see the file)
    launch_links: _ext    # no Binder/Colab button while repository.url is the placeholder
    reading_time: _ext    # "Reading time: about N min" under every chapter's title
    diagram_pages: _ext   # {pandalab-diagram}: pandalab.diagrams drawn into a page
    provenance_pages: _ext   # each notebook's provenance block, tabled in the appendix
    math_nowrap: _ext     # no line starts with the comma or bracket after a formula
  extra_extensions:
    - sphinx.ext.autodoc
    - sphinx.ext.napoleon
    - sphinx.ext.viewcode
  config:
    # A notebook that raises fails the build (default: only a warning).
    nb_execution_raise_on_error: true
    # A cell's printed lines in one output box (each print that reaches the kernel
    # as its own message would otherwise be a box of its own).
    nb_merge_streams: true
    # Markdown outputs (viz.table) are MyST, like the pages: tables and math render.
    nb_render_markdown_format: myst
    # Copied as is to the site root: meshcat replays (replays/) written by the
    # notebooks, and MathJax 3 (mathjax/) that `make book` copies from npm.
    # Not _static/: Sphinx would inject every .js file there as a script tag.
    html_extra_path: ["_extra"]
    # Sphinx joins a relative mathjax_path to _static/, and writes it relative
    # to each page: _static/../mathjax/ is <site root>/mathjax/ from every page.
    mathjax_path: ../mathjax/tex-chtml.js
    # The benchmarks' recorded figures (benchmarks/_record.py) that the appendix
    # tables, relative to this folder (make book-test passes an absolute path).
    pandalab_benchmark_results: ../benchmarks/results
    autodoc_member_order: bysource
    # A reference to a name the API pages do not document fails the -W build; the
    # types of numpy-style parameter lists ("array_like, shape (7,)") are not names.
    nitpicky: true
    nitpick_ignore_regex:
      - [py:class, .*]
    autodoc_typehints: description
    # Types beside the parameters a docstring documents: with "all", a dataclass's
    # fields came twice, as bare constructor parameters above their Attributes.
    autodoc_typehints_description_target: documented_params
    napoleon_google_docstring: false
    napoleon_numpy_docstring: true
    # "Attributes" sections as fields of their class, not as entries of their own:
    # a documented property (AdaptiveController.m_average) would be described twice.
    napoleon_use_ivar: true
    myst_heading_anchors: 3
    html_theme_options:
      # A download button on every page (.ipynb for the notebooks, and print to PDF).
      use_download_button: true
    html_context:
      # Without it the theme logs "Got invalid theme mode" as a console error.
      default_mode: auto
