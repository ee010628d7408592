# Conda environment for pandalab (Linux, x86-64):
#   conda env create -f environment.yml && conda activate pandalab
#   jupyter lab book              # or use the Makefile with this environment
#   make test VENV=$CONDA_PREFIX  # (it first installs the full lock into it)
#
# The pip section lists pandalab's direct dependencies (pyproject.toml: runtime
# plus the book, test and franka extras) at the versions pinned in requirements.txt;
# pip resolves the rest. tests/test_packaging.py keeps the three files in step.
# torch: from PyPI alone, torch==2.13.0 on Linux is the multi-GB CUDA build; the
# extra index below is PyTorch's CPU wheel index, where the same pin matches the
# CPU build (2.13.0+cpu), which pip prefers. Binder builds this file too.
name: pandalab
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - nodejs  # npm, used once by 'make book' to fetch MathJax for offline math
  - pip:
      - --extra-index-url https://download.pytorch.org/whl/cpu
      # runtime
      - numpy==2.4.6
      - scipy==1.17.1
      - sympy==1.14.0
      - torch==2.13.0
      - pybullet==3.2.7
      - pin==4.1.0
      - filterpy==2.0.0
      - matplotlib==3.11.2
      - meshcat==0.3.2
      - tqdm==4.70.1
      # book
      - jupyter-book==1.0.4.post1
      - jupyterlab==4.6.7
      - ipykernel==7.4.0
      # test
      - pytest==9.2.0
      - pytest-xdist==3.9.0
      - hypothesis==6.173.2
      - nbmake==1.5.5
      - nbstripout==0.9.2
      - ruff==0.17.7
      - pyyaml==6.0.4
      - packaging==26.4
      - websocket-client==1.9.2
      - pillow==13.0.0
      # franka (the real-arm backend)
      - pylibfranka==0.21.3
      # the library itself, editable (paths are relative to this file)
      - -e .
