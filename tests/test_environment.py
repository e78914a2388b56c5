"""environment.yml (conda) must name the same dependencies as pyproject.toml."""

import tomllib
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def test_environment_yml_agrees_with_pyproject():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = set(project["dependencies"]) | set(project["optional-dependencies"]["dev"])
    env = yaml.safe_load((ROOT / "environment.yml").read_text())
    assert "python=3.11" in env["dependencies"]
    pip = next(d["pip"] for d in env["dependencies"] if isinstance(d, dict) and "pip" in d)
    assert "-e .[dev]" in pip  # the package itself, editable
    assert set(pip) - {"-e .[dev]"} == wanted


def test_python_versions_agree():
    """requires-python, the conda environment and what the tests themselves need (tomllib: 3.11) agree."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    env = yaml.safe_load((ROOT / "environment.yml").read_text())
    conda_python = next(d for d in env["dependencies"] if isinstance(d, str) and d.startswith("python="))
    assert project["requires-python"] == ">=3.11" and conda_python == "python=3.11"


def test_ci_runs_make_test():
    assert (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1] == "make test"
