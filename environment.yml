# Conda environment for `lego` (Python 3.11). The dependencies are exactly those of pyproject.toml
# (the one source of truth; tests/test_environment.py checks that the two agree).
#   conda env create -f environment.yml && conda activate lego
name: lego
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - "torch>=2.3"
      - "torchvision>=0.18"
      - "pytorch-lightning>=2.2"
      - "torchmetrics>=1.0"
      - "numpy>=1.24"
      - "scipy>=1.10"
      - "pillow>=10.0"
      - "einops>=0.7"
      - "tqdm>=4.66"
      - "PyMCubes>=0.1.4"
      - "trimesh>=4.0"
      - "matplotlib>=3.7"
      - "pandas>=2.0"
      - "meshcat>=0.3.2"
      - "papermill>=2.5"
      - "nbformat>=5.9"
      - "ipykernel>=6.25"
      - "ipywidgets>=8.0"
      - "jupyterlab>=4.0"
      - "psutil>=5.9"
      - "pyyaml>=6.0"
      - "jsonschema>=4.18"
      - "snakemake>=9,<10"
      - "snakemake-executor-plugin-slurm>=1.0"
      - "pytest>=8.0"
      - "nbval>=0.11"
      - "pytest-timeout>=2.2"
      - "pytest-xdist>=3.5"
      - "selenium>=4.20"
      - "psutil>=5.9"
      - "sphinx>=7.2"
      - "myst-nb>=1.0"
      - "pydata-sphinx-theme>=0.15"
      - "sphinx-mathjax-offline>=0.0.2"
      - "ruff>=0.6"
      - "-e .[dev]"
