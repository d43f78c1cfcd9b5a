"""Package layout that pyproject.toml cannot state alone: studies/ installed as workbench.studies."""

from __future__ import annotations

from setuptools import find_packages, setup

STUDIES = {"workbench.studies": "studies", "workbench.studies.gains": "studies/gains"}

setup(
    packages=find_packages(include=["workbench", "workbench.*"]) + list(STUDIES),
    package_dir=STUDIES,
)
